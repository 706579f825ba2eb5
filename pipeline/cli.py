"""The ``pipeline`` command: parse, call the stage, turn PipelineError into a message.

Thin on purpose: every subcommand calls one library function. Errors a user can cause are
:class:`pipeline.errors.PipelineError`; they print one line on stderr and exit non-zero.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pipeline.errors import PipelineError


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help()
        return 2
    try:
        return args.func(args) or 0
    except PipelineError as exc:
        print(f"pipeline {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"pipeline {args.command}: interrupted", file=sys.stderr)
        return 130


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pipeline", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command")

    m = sub.add_parser("model", help="theory and simulation predictions at one attitude")
    _model_args(m)
    m.add_argument("--B", type=float, default=None, metavar="VALUE",
                   help="joint damping B (N m s/rad) instead of the model file's")
    m.add_argument("--json", action="store_true", help="print the JSON contract instead of a table")
    m.add_argument("--urdf", type=Path, default=None, metavar="FILE", help="also write the arm as URDF")
    m.set_defaults(func=_cmd_model)

    b = sub.add_parser("bench", help="benchmarks that print measured figures")
    b.add_argument("stage", choices=["model", "render", "track"])
    b.set_defaults(func=_cmd_bench)
    return p


def _model_args(p: argparse.ArgumentParser) -> None:
    from pipeline.model.data import DEFAULT_MODEL

    p.add_argument("--model", type=Path, default=DEFAULT_MODEL, metavar="FILE",
                   help="manipulator data file (default: model/manipulator.toml)")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--attitude", metavar="NAME", help="a named attitude of model/attitudes.toml")
    g.add_argument("--joints", metavar="Q1,...,Qn", help="joint variables q_i in degrees")


def resolve_attitude(arm, name: str | None, joints: str | None):
    """The Attitude a command line names (``--attitude`` or ``--joints``)."""
    from pipeline.errors import InputError
    from pipeline.model.data import DEFAULT_ATTITUDES, attitude_from_joints_deg, load_attitudes

    if joints is not None:
        return attitude_from_joints_deg(joints, arm)
    attitudes = load_attitudes(DEFAULT_ATTITUDES, arm)
    if name not in attitudes:
        raise InputError(DEFAULT_ATTITUDES, "--attitude",
                         f"unknown attitude {name!r}; expected one of {', '.join(attitudes)}")
    return attitudes[name]


def _cmd_model(args) -> int:
    from pipeline.model import dynamics
    from pipeline.model.data import load_manipulator

    arm = load_manipulator(args.model)
    if args.B is not None:
        arm = arm.with_damping(args.B)
    attitude = resolve_attitude(arm, args.attitude, args.joints)
    am = dynamics.build(arm)
    if args.urdf is not None:
        args.urdf.write_text(dynamics.to_urdf(arm))
    from pipeline import summary
    from pipeline.model.predict import predict

    prediction = predict(am, attitude)
    if args.json:
        print(json.dumps(prediction.to_json(), indent=2))
    else:
        print(summary.prediction_table(prediction.to_json()))
    return 0


def _cmd_bench(args) -> int:
    from pipeline import bench

    getattr(bench, f"bench_{args.stage}")()
    return 0


if __name__ == "__main__":
    sys.exit(main())
