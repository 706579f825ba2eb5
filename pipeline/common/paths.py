"""Where the project's own data files live (the project tree, beside the package)."""

from __future__ import annotations

from pathlib import Path

__all__ = ["PROJECT_ROOT"]

#: The project folder (holding ``model/``, ``markers/``, ``videos/``).
PROJECT_ROOT = Path(__file__).resolve().parents[2]
