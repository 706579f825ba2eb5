"""What a record says about where it came from: input hashes (paths relative to the sidecar's
folder, so a report folder can be shared), the command line, software versions, every model
parameter used."""

from __future__ import annotations

import hashlib
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from pipeline.common import PROJECT_ROOT

__all__ = ["model_parameters", "provenance", "sha256", "software_versions"]


def sha256(path: Path) -> str:
    """SHA-256 of a file, or of every file under a folder in sorted order."""
    h = hashlib.sha256()
    path = Path(path)
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for f in files:
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


def software_versions() -> dict:
    from importlib import metadata

    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("pipeline", "numpy", "scipy", "pandas", "pin", "opencv-python-headless", "matplotlib",
                "jinja2", "weasyprint", "tqdm"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    try:
        import subprocess

        out["pipeline_git_commit"] = subprocess.run(["git", "-C", str(PROJECT_ROOT), "rev-parse", "HEAD"],
                                                    capture_output=True, text=True, timeout=5).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        out["pipeline_git_commit"] = None
    return out


def model_parameters(arm, attitude, base: Path | None = None) -> dict:
    """Every model parameter used, SI (names carry the units); the arm file's path relative to
    ``base`` (the sidecar's folder; the working directory where there is none)."""
    def arr(a):
        return np.asarray(a).tolist()

    return {
        "name": arm.name, "source": _shared(Path(arm.source), base), "products_of_inertia": arm.products_of_inertia,
        "joints": [{"name": j.name, "alpha_prev_rad": j.alpha_prev, "a_prev_m": j.a_prev, "d_m": j.d,
                    "offset_rad": j.offset, "lower_rad": j.lower, "upper_rad": j.upper} for j in arm.joints],
        "bodies": [{"name": b.name, "mass_kg": b.mass, "centroid_m": arr(b.centroid), "inertia_kg_m2": arr(b.inertia)}
                   for b in arm.bodies],
        "esd": {"springs": arm.esd.springs, "stiffness_per_spring_N_m": arm.esd.stiffness,
                "compression_m": arm.esd.compression},
        "friction": {"static_Nm": arm.friction.static, "coulomb_Nm": arm.friction.coulomb,
                     "damping_Nms_rad": arm.friction.damping,
                     "damping_before_calibration_Nms_rad": arm.friction.damping_initial},
        "joint_sets": {k: list(v) for k, v in arm.joint_sets.items()},
        "attitude": {"name": attitude.name, "q_rad": list(attitude.q)},
    }


def _shared(path: Path, base: Path | None = None) -> str:
    """``path`` relative to ``base`` (the sidecar's folder) or the working directory, POSIX."""
    base = Path(base) if base is not None else Path.cwd()
    try:
        return Path(os.path.relpath(Path(path).resolve(), base.resolve())).as_posix()
    except ValueError:  # another drive
        return Path(path).name


def provenance(files: dict[str, Path], base: Path | None, arm, attitude, argv, extra: dict | None = None) -> dict:
    """The provenance record: ``files`` (role -> path) hashed, with paths relative to ``base``
    (the sidecar's folder; the working directory where there is none)."""
    return {
        "generated_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "command_line": [Path(a).name if os.path.isabs(a) else a for a in (argv if argv is not None else sys.argv)],
        "paths_relative_to": "the sidecar's folder" if base is not None else "the working directory",
        "inputs": {k: {"path": _shared(p, base), "sha256": sha256(p)} for k, p in files.items() if p is not None},
        "software": software_versions(),
        "model_parameters": model_parameters(arm, attitude, base),
        **(extra or {}),
    }
