"""The project's one exception base, turned into a message and an exit code by the CLI."""

from __future__ import annotations

from pathlib import Path

__all__ = ["InputError", "PipelineError"]


class PipelineError(Exception):
    """A caller's mistake or bad input: printed as one line, exit code 2, no traceback."""

    exit_code = 2


class InputError(PipelineError):
    """A data file holds something it should not: names the file, the field, what was expected."""

    def __init__(self, path: str | Path | None, field: str, problem: str):
        self.path = str(path) if path is not None else "<input>"
        self.field = field
        self.problem = problem
        where = f"{self.path}: {field}" if field else self.path
        super().__init__(f"{where}: {problem}")
