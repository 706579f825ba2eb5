"""Rig set-up: camera calibration from a ChArUco board (``calibrate``), the camera's pose over
the table from the reference markers (``calibrate.locate``), and the layout check
(``layoutcheck``)."""
