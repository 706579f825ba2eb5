"""The ChArUco calibration board's description file (``markers/board.toml``).

``markers/board.toml`` describes the printed board (dictionary, squares across and down,
square and marker side in mm). A synthetic clip of it is drawn by :mod:`pipeline.render.board`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from pipeline.common import MM, PROJECT_ROOT, TomlTable, read_toml
from pipeline.errors import InputError
from pipeline.rig.layout import aruco_dictionary

__all__ = ["Board", "DEFAULT_BOARD", "load_board"]

DEFAULT_BOARD = PROJECT_ROOT / "markers" / "board.toml"



@dataclass(frozen=True)
class Board:
    """A ChArUco board: ArUco dictionary name, squares (across, down), square side (m),
    marker side (m)."""

    dictionary: str
    squares: tuple[int, int]
    square: float
    marker: float
    source: str = ""

    def cv(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV board, in metres."""
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(self.squares, self.square, self.marker, d)

    def corners(self) -> np.ndarray:
        """Chessboard (ChArUco) corners in the board frame, (N, 3) m, in OpenCV's id order."""
        return np.asarray(self.cv().getChessboardCorners(), float).reshape(-1, 3)

    @property
    def extent(self) -> tuple[float, float]:
        """Board width and height (m)."""
        return self.squares[0] * self.square, self.squares[1] * self.square


def load_board(path: str | Path = DEFAULT_BOARD) -> Board:
    """Read a board file (see markers/board.toml for the format)."""
    path = Path(path)
    top = TomlTable(path, "", read_toml(path))
    top.check_keys({"dictionary", "squares_x", "squares_y", "square_mm", "marker_mm"}, {"units", "note"})
    name = aruco_dictionary(top)
    squares = []
    for key in ("squares_x", "squares_y"):
        v = top.data[key]
        if not isinstance(v, int) or isinstance(v, bool) or v < 3:
            raise InputError(path, key, f"expected a whole number of squares >= 3, got {v!r}")
        squares.append(v)
    square = top.number("square_mm", positive=True) * MM
    marker = top.number("marker_mm", positive=True) * MM
    if marker >= square:
        raise InputError(path, "marker_mm", f"the marker ({marker / MM} mm) must be smaller than the square "
                                            f"({square / MM} mm)")
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    n_markers = squares[0] * squares[1] // 2
    if n_markers > d.bytesList.shape[0]:
        raise InputError(path, "dictionary", f"{name} holds {d.bytesList.shape[0]} markers; the board needs "
                                             f"{n_markers}: use a larger dictionary")
    return Board(name, (squares[0], squares[1]), square, marker, str(path))
