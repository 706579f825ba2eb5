"""The workflow layer: composes track, model and report for each test.

``job`` (one :class:`~pipeline.workflow.job.Test` resolved per footage), ``stages`` (the track
stage, the model and the orbit prediction for a Test), ``document`` (one test's report and a
campaign's), ``run`` (``pipeline run`` and ``pipeline track``), ``damping`` (``pipeline calibrate``), ``provenance`` (what a
record says about its inputs), ``atomic`` (output folders that are complete or absent).
"""
