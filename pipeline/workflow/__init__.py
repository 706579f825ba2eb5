"""The workflow layer: composes track, model and report for each test.

``job`` (one :class:`~pipeline.workflow.job.Test` resolved per footage), ``run`` (``pipeline
run`` and ``pipeline track``), ``damping`` (``pipeline calibrate``), ``provenance`` (what a
record says about its inputs), ``atomic`` (output folders that are complete or absent).
"""
