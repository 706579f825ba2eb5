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

#: Exit codes (README): 0 done; 1 done, but a test failed or a check found problems; 2 bad
#: input or a caller's mistake (one line on stderr); 130 interrupted (Ctrl-C); 143 terminated.
EXIT_OK, EXIT_FAILED, EXIT_INPUT, EXIT_INTERRUPTED, EXIT_TERMINATED = 0, 1, 2, 130, 143


class _Terminated(BaseException):
    """SIGTERM (kill, timeout, CI), unwound like Ctrl-C so temporary folders are removed."""


_TERMINATING = []


def _on_sigterm(signum, frame):
    _TERMINATING.append(signum)
    raise _Terminated()


def _quiet_libraries() -> None:
    """Keep other programs' messages off the user's terminal: FFmpeg and OpenCV log only
    errors they cannot recover from... not even those (our own line says what failed), and a
    Python warning prints as one of our lines, not in Python's raw format."""
    import os
    import warnings

    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    os.environ.setdefault("OPENCV_LOG_LEVEL", "OFF")
    os.environ.setdefault("OPENCV_VIDEOIO_DEBUG", "0")

    def show(message, category, filename, lineno, file=None, line=None):
        print(f"pipeline: warning: {message}", file=sys.stderr)

    warnings.showwarning = show


def _say(line: str) -> None:
    """``line`` on stderr, on a line of its own: a progress bar that a stop left open (Ctrl-C,
    SIGTERM, an error inside a stage) is closed first, which clears it."""
    tqdm = sys.modules.get("tqdm")  # only if a stage imported it
    for bar in list(getattr(getattr(tqdm, "tqdm", None), "_instances", ())):
        bar.close()
    print(line, file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    import signal

    parser = _parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help()
        return EXIT_INPUT
    _quiet_libraries()
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return args.func(args) or EXIT_OK
    except PipelineError as exc:
        _say(f"pipeline {args.command}: error: {exc}")
        return exc.exit_code
    except KeyboardInterrupt:
        _say(f"pipeline {args.command}: interrupted; nothing half-written was left")
        return EXIT_INTERRUPTED
    except _Terminated:
        _say(f"pipeline {args.command}: terminated; nothing half-written was left")
        return EXIT_TERMINATED
    except BrokenPipeError:  # output piped into a pager or head that closed early
        sys.stderr.close()
        return EXIT_OK
    except OSError as exc:  # the operating system refused: name the path and the cause
        if _TERMINATING:
            _say(f"pipeline {args.command}: terminated; nothing half-written was left")
            return EXIT_TERMINATED
        where = exc.filename or "a file"
        _say(f"pipeline {args.command}: error: {where}: {exc.strerror or exc}")
        return EXIT_INPUT
    except Exception:
        # a termination that landed inside a library (Dask starting its cluster, say) can
        # surface as that library's own error: it is still the termination the user asked for
        if _TERMINATING:
            _say(f"pipeline {args.command}: terminated; nothing half-written was left")
            return EXIT_TERMINATED
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pipeline", description="High-speed footage of a manipulator ejection test -> a validated test record.")
    sub = p.add_subparsers(dest="command")

    m = sub.add_parser("model", help="theory and simulation predictions at one attitude")
    _model_args(m)
    m.add_argument("--B", type=float, default=None, metavar="VALUE",
                   help="joint damping B (N m s/rad) instead of the model file's")
    m.add_argument("--json", action="store_true", help="print the JSON contract instead of a table")
    m.add_argument("--urdf", type=Path, default=None, metavar="FILE", help="also write the arm as URDF")
    m.add_argument("--state", choices=["plane", "space"], default="plane",
                   help="plane: the air-table test (default); space: the flight arm in orbit "
                        "(model/flight.toml: supports removed, all joints free, any attitude)")
    m.add_argument("--uncertainty", action="store_true",
                   help="propagate model/uncertainty.toml by Monte Carlo (theory and simulation, on Dask)")
    m.add_argument("--samples", type=int, default=None, metavar="N",
                   help="with --uncertainty: N samples (default: adaptive, JCGM 101 7.9)")
    m.add_argument("--seed", type=int, default=0, metavar="N", help="with --uncertainty: sampling seed")
    m.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="with --uncertainty: a running Dask scheduler (default: a local cluster)")
    m.add_argument("--workers", type=int, default=None, metavar="N",
                   help="with --uncertainty: local worker processes (default: every core)")
    m.set_defaults(func=_cmd_model)

    de = sub.add_parser("design", help="search the joint space for ejection attitudes (Pareto front)")
    de.add_argument("--design", type=Path, default=None, metavar="FILE",
                    help="design file (default: model/design.toml)")
    de.add_argument("--out", type=Path, default=Path("reports") / "design", metavar="DIR",
                    help="output folder (default: reports/design)")
    de.add_argument("--workers", type=int, default=None, metavar="N", help="simulation processes")
    de.add_argument("--json", action="store_true", help="print design.json instead of a table")
    de.set_defaults(func=_cmd_design)

    t = sub.add_parser("track", help="footage -> marker tracks, body poses, measured characteristics")
    t.add_argument("video", type=Path, metavar="VIDEO_OR_IMAGE_FOLDER")
    t.add_argument("--sidecar", type=Path, default=None, metavar="FILE", help="default: VIDEO's .toml beside it")
    t.add_argument("--fps", type=float, default=None, metavar="F", help="capture rate (1/s) if there is no sidecar")
    t.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default: reports/<video stem>.track in the working directory)")
    t.add_argument("--force", action="store_true", help="replace an existing track record (and overlay)")
    t.add_argument("--overlay", type=Path, default=None, metavar="FILE.mp4",
                   help="also write the footage with the detected markers, body frames, chain and event times")
    t.add_argument("--model", type=Path, default=None, metavar="FILE", help="model file instead of the sidecar's")
    t.set_defaults(func=_cmd_track)

    ru = sub.add_parser("run", help="the main job: footage -> test report (track, model, compare)")
    ru.add_argument("videos", nargs="+", type=Path, metavar="VIDEO")
    ru.add_argument("--out", type=Path, default=None, metavar="DIR", help="parent of the report folders (default reports/)")
    ru.add_argument("--force", action="store_true", help="replace existing report folders")
    ru.add_argument("--fps", type=float, default=None, metavar="F", help="capture rate (1/s) for videos without a sidecar")
    ru.add_argument("--model", type=Path, default=None, metavar="FILE", help="model file instead of the sidecar's")
    ru.add_argument("--skip-existing", action="store_true",
                    help="leave tests that already have a report as they are (resume a campaign)")
    ru.add_argument("--samples", type=int, default=None, metavar="N",
                    help="Monte Carlo samples of the input uncertainty (default: adaptive, until the standard "
                         "uncertainties are stable to 2 significant digits)")
    ru.add_argument("--seed", type=int, default=0, metavar="N", help="Monte Carlo seed (default 0)")
    ru.add_argument("--uncertainty-file", type=Path, default=None, metavar="FILE",
                    help="parameter uncertainties (default model/uncertainty.toml)")
    ru.add_argument("--scheduler", default=None, metavar="ADDRESS", help="a Dask scheduler (default: a local cluster)")
    ru.add_argument("--workers", type=int, default=None, metavar="N", help="local Dask workers (default: every core)")
    ru.add_argument("--no-uncertainty", action="store_true",
                    help="skip the input-uncertainty study (the report then says the verdict rests on a stand-in)")
    ru.set_defaults(func=_cmd_run)

    ca = sub.add_parser("calibrate", help="least-squares joint damping B over a campaign")
    ca.add_argument("videos", nargs="+", type=Path, metavar="VIDEO")
    ca.add_argument("--B0", type=float, default=4.8, help="first grid value (N m s/rad), default 4.8")
    ca.add_argument("--dB", type=float, default=0.2, help="grid step (N m s/rad), default 0.2")
    ca.add_argument("--steps", type=int, default=20, help="grid steps, default 20")
    ca.add_argument("--out", type=Path, default=None, metavar="DIR", help="parent of the report folders (default reports/)")
    ca.add_argument("--fps", type=float, default=None, metavar="F")
    ca.add_argument("--model", type=Path, default=None, metavar="FILE")
    ca.add_argument("--json", action="store_true", help="print the result as JSON")
    ca.add_argument("--samples", type=int, default=None, metavar="N",
                    help="regenerate the reports with the input uncertainty (N Monte Carlo samples, the calibrated "
                         "B with its uncertainty); default: reports without it, said so")
    ca.set_defaults(func=_cmd_calibrate)

    r = sub.add_parser("render", help="synthetic test footage with exact ground truth")
    _model_args(r)
    r.add_argument("--fps", type=float, default=1000.0, help="capture rate (1/s), default 1000")
    r.add_argument("--duration", type=float, default=None, metavar="S", help="clip length (s)")
    r.add_argument("--seed", type=int, default=0, metavar="N", help="random seed (noise, texture)")
    r.add_argument("--true-B", type=float, default=None, metavar="VALUE",
                   help="joint damping (N m s/rad) to simulate with instead of the model file's")
    r.add_argument("--layout", type=Path, default=None, metavar="FILE", help="marker layout file")
    r.add_argument("--camera", type=Path, default=None, metavar="FILE", help="camera file")
    r.add_argument("--images", action="store_true", help="write a folder of PNG frames, not a video")
    r.add_argument("--noise", type=float, default=None, metavar="SIGMA", help="sensor noise (grey levels)")
    r.add_argument("--occlude", action="append", default=[], metavar="ID:T0:T1",
                   help="hide marker ID between T0 and T1 (s from the push); repeatable")
    r.add_argument("--shake", type=float, default=0.0, metavar="PX", help="camera vibration amplitude (px)")
    r.add_argument("--drop-frames", type=int, default=0, metavar="N",
                   help="frames the recorder drops or repeats (a random mix of --lost and --replaced)")
    r.add_argument("--writer", default="mp4v", choices=["mp4v", "h264", "mpeg4", "ffv1", "png", "tiff", "cine", "mraw"],
                   help="how the footage is written (video codecs, numbered frames, high-speed formats); default mp4v")
    r.add_argument("--keyframe-interval", type=int, default=None, metavar="N", help="frames between keyframes")
    r.add_argument("--quality", type=float, default=None, metavar="Q",
                   help="h264 crf (0-51) or mpeg4 qscale (1-31); default the encoder's")
    r.add_argument("--bframes", type=int, default=0, metavar="N",
                   help="B-frames between reference frames (h264, mpeg4); default 0")
    r.add_argument("--frame-times", action="store_true", help="also write NAME.frame_times.csv, named in the sidecar")
    r.add_argument("--lost", type=int, default=0, metavar="N", help="captures the recorder loses after the push")
    r.add_argument("--replaced", type=int, default=0, metavar="N",
                   help="repeated pictures in place of a capture after the push")
    r.add_argument("--inserted", type=int, default=0, metavar="N",
                   help="repeated pictures inserted as extra frames after the push")
    r.add_argument("--flicker", default="", metavar="HZ[,HZ]", help="mains-light flicker, e.g. 100 or 100,120")
    r.add_argument("--vignetting", action="store_true", help="corner light loss")
    r.add_argument("--defocus", action="store_true", help="slight defocus blur")
    r.add_argument("--glint", type=int, default=None, metavar="ID", help="a specular glint crossing marker ID")
    r.add_argument("--references", default=None, metavar="ID[,ID...]", help="draw only these reference markers")
    r.add_argument("--out", type=Path, required=True, metavar="PATH.mp4")
    r.set_defaults(func=_cmd_render)

    cam = sub.add_parser("camera", help="camera calibration from a ChArUco board, camera pose")
    csub = cam.add_subparsers(dest="camera_command", required=True)
    cc = csub.add_parser("calibrate", help="intrinsics and distortion from a board clip")
    cc.add_argument("source", type=Path, metavar="BOARD_VIDEO_OR_IMAGE_FOLDER")
    cc.add_argument("--board", type=Path, required=True, metavar="FILE", help="board file (markers/<board>.toml)")
    cc.add_argument("--out", type=Path, required=True, metavar="FILE", help="camera file to write")
    cc.add_argument("--max-views", type=int, default=32, metavar="N", help="views kept for the fit")
    cc.set_defaults(func=_cmd_camera_calibrate)
    cl = csub.add_parser("locate", help="world pose from the reference markers of a test clip")
    cl.add_argument("video", type=Path, metavar="VIDEO")
    cl.add_argument("--layout", type=Path, required=True, metavar="FILE")
    cl.add_argument("--camera", type=Path, required=True, metavar="FILE")
    cl.add_argument("--out", type=Path, default=None, metavar="FILE", help="default: update --camera")
    cl.set_defaults(func=_cmd_camera_locate)

    lay = sub.add_parser("layout", help="check a marker layout against footage")
    lsub = lay.add_subparsers(dest="layout_command", required=True)
    lc = lsub.add_parser("check", help="predicted vs detected markers on the first frame")
    lc.add_argument("video", type=Path, metavar="VIDEO")
    lc.add_argument("--layout", type=Path, required=True, metavar="FILE")
    lc.add_argument("--camera", type=Path, required=True, metavar="FILE")
    lc.add_argument("--out", type=Path, required=True, metavar="PNG", help="picture to write")
    lc.set_defaults(func=_cmd_layout_check)

    b = sub.add_parser("bench", help="benchmarks that print measured figures")
    from pipeline.bench import BENCHES  # names only: the benches' modules load when run

    b.add_argument("stage", choices=list(BENCHES))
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
    from pipeline.model.data import attitude_from_joints_deg
    from pipeline.model.data import resolve_attitude as resolve

    if joints is not None:
        return attitude_from_joints_deg(joints, arm)
    return resolve(name, None, arm, "--attitude")


def _check_damping(value: float | None) -> None:
    """``--B`` must be a damping a model can have: the command line's mistake, not the file's."""
    import math

    from pipeline.errors import InputError

    if value is not None and not (math.isfinite(value) and value >= 0):
        raise InputError("--B", "", f"expected a joint damping >= 0 (N m s/rad), got {value:g}")


def _cmd_model(args) -> int:
    from pipeline.model import dynamics
    from pipeline.model.data import load_manipulator

    _check_damping(args.B)
    if args.state == "space":
        if args.uncertainty:
            raise PipelineError("--uncertainty: only for the plane state (the air-table test)")
        return _cmd_model_space(args)
    arm = load_manipulator(args.model)
    if args.B is not None:
        arm = arm.with_damping(args.B)
    attitude = resolve_attitude(arm, args.attitude, args.joints)
    am = dynamics.build(arm)
    if args.urdf is not None:
        args.urdf.write_text(dynamics.to_urdf(arm))
    if args.uncertainty:
        return _cmd_model_uncertainty(args, arm, attitude)
    from pipeline.common import console as summary
    from pipeline.model.predict import predict

    prediction = predict(am, attitude)
    if args.json:
        print(json.dumps(prediction.to_json(), indent=2))
    else:
        print(summary.prediction_table(prediction.to_json(), prediction.effective_mass_friction))
    return 0


def _cmd_model_uncertainty(args, arm, attitude) -> int:
    from pipeline.executor import Executor, ExecutorConfig
    from pipeline.model import uncertainty as unc

    settings = unc.MCSettings(seed=args.seed, samples=args.samples)
    config = ExecutorConfig(scheduler=args.scheduler, workers=args.workers)
    inputs = unc.load_uncertainties(arm, attitude.q)          # bad input fails before a cluster starts
    with Executor(config) as ex:
        study = unc.propagate(inputs, ex, settings)
    print(json.dumps(unc.study_json(study), indent=2) if args.json else unc.study_text(study))
    return 0


def _cmd_model_space(args) -> int:
    from pipeline.model import space
    from pipeline.model.flight import load_flight

    flight = load_flight(arm_path=args.model)
    attitude = resolve_attitude(flight.plane, args.attitude, args.joints)
    if args.urdf is not None:
        from pipeline.model import dynamics

        args.urdf.write_text(dynamics.to_urdf(flight.space))
    prediction = space.predict_orbit(attitude, flight, damping=args.B)
    print(json.dumps(prediction.to_json(), indent=2) if args.json else space.space_table(prediction.to_json()))
    return 0


def _cmd_design(args) -> int:
    from pipeline import design
    from pipeline.common.console import table

    spec, flight = design.load_design(args.design or design.DEFAULT_DESIGN)
    result = design.run_design(spec, flight, workers=args.workers,
                               progress=None if args.json else lambda m: print(m, file=sys.stderr))
    folder = design.write_outputs(result, args.out)
    if args.json:
        print((folder / "design.json").read_text(), end="")
    else:
        print(table(design.HEADERS, design.ranked_rows(result, 10),
                    title=f"{len(result.screened.Q)} attitudes screened, {len(result.candidates)} simulated, "
                          f"{len(result.front)} on the Pareto front; ranked table, Pareto plot, pictures "
                          f"and air-table test plan in {folder}"))
    return 0


def _cmd_track(args) -> int:
    from pipeline.common.console import fmt, table
    from pipeline.workflow import run

    folder, result = run.track_record(args.video, out=args.out, sidecar=args.sidecar, fps=args.fps,
                                      model=args.model, force=args.force, overlay=args.overlay)
    m = result.measured
    rows = [["ejection time (s)", fmt(m["ejection_time_s"], 5), fmt(m["ejection_time_s_unc"], 5)],
            ["ejection velocity (mm/s)", fmt(m["ejection_velocity_mm_s"], 1), fmt(m["ejection_velocity_mm_s_unc"], 1)]]
    for j, v in m["joint_change_at_separation_deg"].items():
        rows.append([f"joint {j} change at separation (deg)", fmt(v, 3),
                     fmt(m["joint_change_at_separation_deg_unc"][j], 3)])
    rows.append(["angular velocity (deg/s)", fmt(m["angular_velocity_deg_s"], 2), fmt(m["angular_velocity_deg_s_unc"], 2)])
    print(table(["measured", "value", "std. uncertainty"], rows, title=f"tracked {args.video} -> {folder}"))
    for f in result.findings:
        print(f"[{f.severity}] {f.message}")
    return 0


def _cmd_run(args) -> int:
    from pipeline.workflow import run
    from pipeline.workflow.stages import UncertaintyOptions

    options = None if args.no_uncertainty else UncertaintyOptions(
        samples=args.samples, seed=args.seed, scheduler=args.scheduler, workers=args.workers, file=args.uncertainty_file)
    outcome = run.run(args.videos, out=args.out, force=args.force, fps=args.fps, model=args.model,
                      argv=["pipeline", *sys.argv[1:]], skip_existing=args.skip_existing, uncertainty=options)
    return EXIT_OK if outcome.ok else EXIT_FAILED


def _cmd_calibrate(args) -> int:
    from pipeline.workflow import damping as calibrate
    from pipeline.workflow.stages import UncertaintyOptions

    options = None if args.samples is None else UncertaintyOptions(samples=args.samples)
    result = calibrate.calibrate(args.videos, B0=args.B0, dB=args.dB, steps=args.steps, out=args.out,
                                 fps=args.fps, model=args.model, progress=not args.json,
                                 argv=["pipeline", *sys.argv[1:]], uncertainty=options)
    print(json.dumps(result.to_json(), indent=2) if args.json else calibrate.summary(result))
    return 0


def _cmd_render(args) -> int:
    from pipeline import render, rig
    from pipeline.common.console import table
    from pipeline.model.data import load_manipulator

    attitude = resolve_attitude(load_manipulator(args.model), args.attitude, args.joints)
    result = render.render(attitude, args.model, args.out, fps=args.fps, duration=args.duration,
                           seed=args.seed, true_B=args.true_B,
                           layout_path=args.layout or rig.DEFAULT_LAYOUT,
                           camera_path=args.camera or rig.DEFAULT_CAMERA, images=args.images,
                           noise=args.noise, occlusions=args.occlude, shake_px=args.shake,
                           drop_frames=args.drop_frames, writer=args.writer, keyframe_interval=args.keyframe_interval,
                           quality=args.quality, frame_times=args.frame_times, bframes=args.bframes, lost=args.lost,
                           replaced=args.replaced, inserted=args.inserted, realism=_realism(args))
    print(table(["output", "path"], [["footage", result.video], ["sidecar", result.sidecar],
                                     ["truth per frame", result.truth_csv], ["truth values", result.truth_json]],
                title=f"rendered {result.frames} frames in {result.seconds:.1f} s ({result.fps:.1f} frames/s)"))
    return 0


def _realism(args):
    """The render stage's Realism from the command line (one line naming the option if bad)."""
    from pipeline.errors import InputError
    from pipeline.render.clip import Realism

    def ids(text, option, kind=int):
        try:
            return tuple(kind(v) for v in text.split(",") if v.strip())
        except ValueError:
            raise InputError(option, "", f"expected comma-separated numbers, got {text!r}") from None

    return Realism(references=None if args.references is None else ids(args.references, "--references"),
                   flicker_hz=ids(args.flicker, "--flicker", float), vignetting=args.vignetting,
                   defocus=args.defocus, glint=args.glint)


def _cmd_camera_calibrate(args) -> int:
    from pipeline.camera.calibrate import calibrate_camera

    report = calibrate_camera(args.source, args.board, args.out, max_views=args.max_views)
    print("\n".join(report.lines()))
    return 0


def _cmd_camera_locate(args) -> int:
    from pipeline.camera.calibrate import locate_camera

    out = args.out or args.camera
    print(locate_camera(args.video, args.layout, args.camera, out).summary())
    print(f"camera pose written to {out}")
    return 0


def _cmd_layout_check(args) -> int:
    from pipeline.camera.layoutcheck import check_layout

    check = check_layout(args.video, args.layout, args.camera, args.out)
    print("\n".join(check.lines()))
    return EXIT_OK if check.ok else EXIT_FAILED


def _cmd_bench(args) -> int:
    from pipeline import bench

    bench.run(args.stage)
    return 0


if __name__ == "__main__":
    sys.exit(main())
