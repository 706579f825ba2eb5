"""The test rig as data: marker layout, camera, calibration board and the footage sidecar.

These are the files a lab edits for its own rig (``markers/*.toml``, ``videos/*.toml``); the
render stage draws from them and the track stage measures with them. Each file has one reader
and one writer here.
"""

from pipeline.rig.board import DEFAULT_BOARD, Board, load_board
from pipeline.rig.camera import DEFAULT_CAMERA, Camera, load_camera, write_camera
from pipeline.rig.layout import (DEFAULT_LAYOUT, BodyMarker, Layout, ReferenceMarker, aruco_dictionary,
                                 load_layout, planar_to_world, square_corners)
from pipeline.rig.sidecar import SIDECAR_UNITS, Sidecar, load_sidecar, sidecar_path, write_sidecar

__all__ = ["Board", "BodyMarker", "Camera", "DEFAULT_BOARD", "DEFAULT_CAMERA", "DEFAULT_LAYOUT", "Layout",
           "ReferenceMarker", "SIDECAR_UNITS", "Sidecar", "aruco_dictionary", "load_board", "load_camera",
           "load_layout", "load_sidecar", "planar_to_world", "sidecar_path", "square_corners", "write_camera",
           "write_sidecar"]
