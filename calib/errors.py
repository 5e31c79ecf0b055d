"""The one error type that calib raises at its boundaries (files, boards, camera input)."""

from __future__ import annotations


class CalibrationError(ValueError):
    """A camera file, a calibration input or a camera model is unusable.

    The message says what is wrong and what to do; ``key`` names the file key or the
    argument at fault where there is one (e.g. ``"camera_matrix"``), so a caller can show it.
    """

    def __init__(self, message: str, *, key: str | None = None) -> None:
        super().__init__(message)
        self.key = key
