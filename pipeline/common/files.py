"""Reading the project's data files: bounded regular files, TOML tables with file and field
in every error.

A path named by a data file (a sidecar's ``layout = ...``) is data from whoever sent the test
folder: it is followed only to a regular file of bounded size, never to a directory, device or
FIFO, and nothing read is executed.
"""

from __future__ import annotations

import math
import os
import stat
import tomllib
from pathlib import Path

import numpy as np

from pipeline.errors import InputError

__all__ = ["MAX_TEXT_BYTES", "TomlTable", "checked_file", "read_toml"]

#: Largest text data file (TOML, CSV sidecar) read, bytes.
MAX_TEXT_BYTES = 64 * 1024 * 1024


def checked_file(path: str | Path, *, max_bytes: int | None = MAX_TEXT_BYTES, what: str = "file",
                 field: str = "") -> Path:
    """``path`` if it is a regular file of at most ``max_bytes``; else InputError naming it."""
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise InputError(path, field, "file not found") from None
    except PermissionError:
        raise InputError(path, field, "permission denied") from None
    except OSError as exc:
        raise InputError(path, field, f"cannot read ({exc.strerror or exc})") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(path, field, f"expected a {what}, got a directory")
    if not stat.S_ISREG(st.st_mode):
        raise InputError(path, field, f"expected a regular {what}, got a device, FIFO or socket")
    if max_bytes is not None and st.st_size > max_bytes:
        raise InputError(path, field, f"{st.st_size} bytes is larger than the {max_bytes} a {what} may have")
    return path


def read_toml(path: str | Path, field: str = "") -> dict:
    """A TOML data file as a dict; InputError (file, reason) if it is missing, not a bounded
    regular file, or not valid TOML."""
    path = checked_file(path, what="TOML file", field=field)
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except PermissionError:
        raise InputError(path, field, "permission denied") from None
    except UnicodeDecodeError:
        raise InputError(path, field, "not a text file (expected TOML)") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(path, field, f"not valid TOML ({exc})") from None


class TomlTable:
    """A TOML table with the path of its file and its place in it, for error messages."""

    def __init__(self, path: Path, where: str, data):
        if not isinstance(data, dict):
            raise InputError(path, where, "expected a table")
        self.path, self.where, self.data = path, where, data

    def name(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def check_keys(self, required: set[str], optional: set[str] = frozenset()) -> None:
        """Refuse unknown keys (suggesting the unit a near-miss should carry) and missing ones."""
        missing = sorted(required - self.data.keys())
        unknown = sorted(self.data.keys() - required - optional)
        if unknown:
            stem = unknown[0].split("_")[0]
            same = [k for k in sorted(required | optional) if k.split("_")[0] == stem and k not in self.data]
            if same:
                raise InputError(self.path, self.name(unknown[0]),
                                 f"unknown key: wrong unit? expected {same[0]}")
            allowed = ", ".join(sorted(required | optional))
            raise InputError(self.path, self.name(unknown[0]),
                             f"unknown key (expected one of: {allowed}; units go in the name)")
        if missing:
            raise InputError(self.path, self.name(missing[0]), "missing key")

    def number(self, key: str, *, positive: bool = False, nonnegative: bool = False) -> float:
        value = self.data[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise InputError(self.path, self.name(key), f"expected a number, got {value!r}")
        if positive and value <= 0:
            raise InputError(self.path, self.name(key), f"expected a positive number, got {value}")
        if nonnegative and value < 0:
            raise InputError(self.path, self.name(key), f"expected a number >= 0, got {value}")
        return float(value)

    def integer(self, key: str, *, minimum: int | None = None) -> int:
        value = self.data[key]
        if isinstance(value, bool) or not isinstance(value, int) or (minimum is not None and value < minimum):
            expected = "a whole number" + (f" >= {minimum}" if minimum is not None else "")
            raise InputError(self.path, self.name(key), f"expected {expected}, got {value!r}")
        return int(value)

    def vector(self, key: str, n: int | None = None) -> np.ndarray:
        value = self.data[key]
        if (not isinstance(value, list) or (n is not None and len(value) != n)
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                           for v in value)):
            count = f"{n} " if n is not None else ""
            raise InputError(self.path, self.name(key), f"expected a list of {count}numbers, got {value!r}")
        return np.array(value, dtype=float)

    def string(self, key: str) -> str:
        value = self.data[key]
        if not isinstance(value, str):
            raise InputError(self.path, self.name(key), f"expected a string, got {value!r}")
        return value

    def get(self, key: str, default=None):
        return self.data.get(key, default)

    def sub(self, key: str) -> "TomlTable":
        return TomlTable(self.path, self.name(key), self.data[key])

    def tables(self, key: str) -> list["TomlTable"]:
        value = self.data[key]
        if not isinstance(value, list) or not value:
            raise InputError(self.path, self.name(key), "expected a non-empty array of tables")
        return [TomlTable(self.path, f"{self.name(key)}[{i}]", v) for i, v in enumerate(value)]
