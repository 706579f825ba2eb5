"""Atomic output folders: a record is complete or absent, never half-written or silently
replaced.

A folder is written as a hidden temporary sibling ``.<name>.tmp-*`` and renamed into place
when complete; an existing target is replaced only with ``force``. Temporary siblings left by a
killed run (SIGKILL, power loss) are removed by the next run into the same parent folder.
"""

from __future__ import annotations

import errno
import os
import shutil
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

from pipeline.errors import InputError, PipelineError

__all__ = ["atomic_folder", "check_writable", "remove_stale"]

#: A temporary folder older than this (s) is a killed run's, not a running one's.
STALE_AFTER_S = 60.0


def remove_stale(parent: Path, now: float | None = None) -> list[Path]:
    """Remove ``.<name>.tmp-*`` / ``.<name>.old-*`` folders in ``parent`` older than
    STALE_AFTER_S (left by a killed run); returns those removed."""
    parent, now = Path(parent), time.time() if now is None else now
    removed = []
    if not parent.is_dir():
        return removed
    for p in parent.iterdir():
        if p.name.startswith(".") and (".tmp-" in p.name or ".old-" in p.name) and p.is_dir():
            try:
                if now - p.stat().st_mtime > STALE_AFTER_S:
                    shutil.rmtree(p, ignore_errors=True)
                    removed.append(p)
            except OSError:
                pass
    return removed


def check_writable(target: Path, force: bool, what: str = "report folder") -> None:
    """Before any work: ``target``'s parent can be made and written, and ``target`` is free (or
    ``force`` and a folder). One-line InputError naming the path and the cause otherwise."""
    target = Path(target)
    if target.exists() and not target.is_dir():
        raise InputError(target, "", f"exists and is a file, not a {what}; remove it or pass --out DIR")
    if target.exists() and not force:
        raise InputError(target, "", f"{what} exists; pass --force to replace it (or --skip-existing, or "
                         "--out DIR for a new one)")
    # probe the nearest folder that exists (nothing is created where the target would go: a run
    # refused later, e.g. by an unreachable scheduler, leaves no empty folder behind)
    existing = next((p for p in [target.parent, *target.parent.parents] if p.exists()), Path("/"))
    if not existing.is_dir():
        raise InputError(existing, "", "is a file, not a folder: cannot write the output under it")
    try:
        probe = Path(tempfile.mkdtemp(prefix=f".{target.name}.probe-", dir=existing))
        probe.rmdir()
    except OSError as exc:
        raise InputError(existing, "", f"cannot write here ({exc.strerror or exc})") from None


@contextmanager
def atomic_folder(target: Path, force: bool):
    """Yield a temporary folder beside ``target``; on success rename it to ``target`` (an
    existing ``target`` only with ``force``); on any failure or interrupt remove it."""
    target = Path(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        remove_stale(target.parent)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
    except OSError as exc:
        raise InputError(target.parent, "", f"cannot write here ({exc.strerror or exc})") from None
    try:
        yield tmp
        if target.exists() or target.is_symlink():
            if not force:
                raise InputError(target, "", "exists; pass --force to replace it or --out DIR for a new one")
            if not target.is_dir():
                raise InputError(target, "", "exists and is a file, not a folder; remove it or pass --out DIR")
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
            old.rmdir()
            target.rename(old)
            tmp.rename(target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(target)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(target, 0o777 & ~umask)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if exc.errno == errno.ENOSPC:
            raise PipelineError(f"{target.parent}: no space left on the device; nothing was written") from None
        raise InputError(target, "", f"cannot write ({exc.strerror or exc}); nothing was written") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
