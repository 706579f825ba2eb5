"""Benchmarks that print measured figures: ``pipeline bench STAGE``, one module per bench,
each with a ``bench()`` that prints a table and returns its figures.

Tolerances asserted in tests are justified by the figures printed here; timing is printed,
never asserted.
"""

from __future__ import annotations

import importlib

__all__ = ["BENCHES", "run"]

#: command-line name -> module of pipeline.bench
BENCHES = {"model": "model", "render": "render", "track": "track", "geometry": "geometry",
           "calibrate": "calibrate", "uncertainty": "uncertainty", "design": "design", "theory-gap": "theory_gap",
           "tension": "tension"}


def run(name: str) -> dict | None:
    """Run the bench ``name`` (a key of BENCHES)."""
    return importlib.import_module(f"pipeline.bench.{BENCHES[name]}").bench()
