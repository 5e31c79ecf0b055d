"""Calibration boards: a chessboard (inner-corner count, square size) or a ChArUco board.

``detect`` finds the board in a grey image and returns matched board points (metres, board
frame, z = 0) and sub-pixel image points, or None when the board is not seen.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from calib.errors import CalibrationError

FloatArray = NDArray[np.float64]
GrayImage = NDArray[np.uint8]

_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)


@dataclass(frozen=True, kw_only=True, eq=False)
class BoardDetection:
    """Matched points of one view: ``object_points_m`` [N, 3] (board frame) and ``image_points_px`` [N, 2]."""

    object_points_m: FloatArray
    image_points_px: FloatArray

    @property
    def count(self) -> int:
        return int(self.image_points_px.shape[0])


@dataclass(frozen=True, kw_only=True)
class ChessboardSpec:
    """A chessboard with ``inner_corners_wh`` inner corners (e.g. 9x6) of ``square_m`` squares."""

    inner_corners_wh: tuple[int, int]
    square_m: float

    def __post_init__(self) -> None:
        cols, rows = self.inner_corners_wh
        if cols < 2 or rows < 2:
            raise CalibrationError(
                f"chessboard: need at least 2x2 inner corners, got {cols}x{rows}", key="chessboard"
            )
        if not self.square_m > 0:
            raise CalibrationError(f"square size: must be > 0 m, got {self.square_m}", key="square_m")

    @property
    def min_points(self) -> int:
        return self.inner_corners_wh[0] * self.inner_corners_wh[1]

    def object_points_m(self) -> FloatArray:
        """All inner corners [cols * rows, 3], row by row, origin at the first corner."""
        cols, rows = self.inner_corners_wh
        grid = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2).astype(np.float64) * self.square_m
        return np.column_stack([grid, np.zeros(len(grid))])

    def detect(self, gray: GrayImage) -> BoardDetection | None:
        """Find all inner corners, refined to sub-pixel with ``cv2.cornerSubPix``."""
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        found, corners = cv2.findChessboardCorners(gray, self.inner_corners_wh, flags=flags)
        if not found or corners is None:
            # The sector-based detector copes with blur and low contrast and is already sub-pixel.
            found, corners = cv2.findChessboardCornersSB(
                gray, self.inner_corners_wh, flags=cv2.CALIB_CB_EXHAUSTIVE
            )
            if not found or corners is None:
                return None
            return BoardDetection(
                object_points_m=self.object_points_m(),
                image_points_px=corners.reshape(-1, 2).astype(np.float64),
            )
        pts = corners.reshape(-1, 2)
        # A search window no larger than ~0.4 of the corner spacing, so it never reaches the next corner.
        cols = self.inner_corners_wh[0]
        spacing = float(np.median(np.linalg.norm(np.diff(pts.reshape(-1, cols, 2), axis=1), axis=2)))
        half = int(np.clip(0.4 * spacing, 2, 11))
        refined = cv2.cornerSubPix(gray, corners.astype(np.float32), (half, half), (-1, -1), _SUBPIX_CRITERIA)
        return BoardDetection(
            object_points_m=self.object_points_m(), image_points_px=refined.reshape(-1, 2).astype(np.float64)
        )


@dataclass(frozen=True, kw_only=True)
class CharucoSpec:
    """A ChArUco board: ``squares_wh`` squares of ``square_m``, markers of ``marker_m``.

    ``dictionary`` names an OpenCV predefined dictionary (e.g. ``DICT_5X5_100``);
    ``legacy_pattern`` matches boards printed by OpenCV < 4.6 or calib.io with an even row count.
    """

    squares_wh: tuple[int, int]
    square_m: float
    marker_m: float
    dictionary: str = "DICT_5X5_100"
    legacy_pattern: bool = False
    min_corners: int = 6

    def __post_init__(self) -> None:
        if self.squares_wh[0] < 3 or self.squares_wh[1] < 3:
            raise CalibrationError(
                f"charuco: need at least 3x3 squares, got {self.squares_wh}", key="charuco"
            )
        if not 0 < self.marker_m < self.square_m:
            raise CalibrationError(
                f"charuco: need 0 < marker size < square size, got {self.marker_m} and {self.square_m}",
                key="marker_m",
            )
        if not hasattr(cv2.aruco, self.dictionary):
            raise CalibrationError(f"charuco: unknown dictionary {self.dictionary!r}", key="dictionary")

    @property
    def min_points(self) -> int:
        return self.min_corners

    def board(self) -> cv2.aruco.CharucoBoard:
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        board = cv2.aruco.CharucoBoard(self.squares_wh, self.square_m, self.marker_m, dictionary)
        board.setLegacyPattern(self.legacy_pattern)
        return board

    def detect(self, gray: GrayImage) -> BoardDetection | None:
        """Detect markers, interpolate the chessboard corners (``cv2.aruco.CharucoDetector``)."""
        board = self.board()
        params = cv2.aruco.CharucoParameters()
        detector_params = cv2.aruco.DetectorParameters()
        detector_params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        detector = cv2.aruco.CharucoDetector(board, params, detector_params)
        corners, ids, _, _ = detector.detectBoard(gray)
        if corners is None or ids is None or len(ids) < self.min_corners:
            return None
        # The stub types the generic Board's signature; a CharucoBoard takes the corner array itself.
        obj, img = board.matchImagePoints(corners, ids)  # type: ignore[call-overload]
        if obj is None or len(obj) < self.min_corners:
            return None
        return BoardDetection(
            object_points_m=obj.reshape(-1, 3).astype(np.float64),
            image_points_px=img.reshape(-1, 2).astype(np.float64),
        )


BoardSpec = ChessboardSpec | CharucoSpec


def parse_wh(text: str, what: str) -> tuple[int, int]:
    """'9x6' -> (9, 6), with a clear error."""
    try:
        a, b = text.lower().split("x")
        return int(a), int(b)
    except ValueError as exc:
        raise CalibrationError(f"{what}: expected COLSxROWS like 9x6, got {text!r}", key=what) from exc
