"""Step 3 of the decoder: thinning a ridge mask to one-pixel 8-connected lines (vectorised
Zhang-Suen over the on-pixels, a 256-entry look-up table) and removing staircase corners."""

from __future__ import annotations

import numpy as np

from edge.skeleton.params import BoolArray, IntArray


def _zhang_suen_luts() -> tuple[BoolArray, BoolArray]:
    """Deletion tables of the two Zhang-Suen sub-iterations over the 8-neighbour code.

    Bit i of the code is neighbour P(i+2) of Zhang & Suen (1984): P2 = north, then clockwise.
    A pixel needs B >= 3 on neighbours to go (Lü & Wang 1986), not Zhang-Suen's B >= 2: with
    B >= 2 a 2 px thick diagonal line, which NMS with 4 direction bins leaves where a ridge runs
    between two bins, loses its two end pixels every iteration until nothing is left of it.
    """
    lut1 = np.zeros(256, dtype=bool)
    lut2 = np.zeros(256, dtype=bool)
    for code in range(256):  # 256 table entries built once at import, not a per-pixel loop
        p = [(code >> i) & 1 for i in range(8)]  # p[0]=P2 ... p[7]=P9
        b = sum(p)
        a = sum(1 for i in range(8) if p[i] == 0 and p[(i + 1) % 8] == 1)
        if not (3 <= b <= 6 and a == 1):
            continue
        p2, _p3, p4, _p5, p6, _p7, p8, _p9 = p
        lut1[code] = p2 * p4 * p6 == 0 and p4 * p6 * p8 == 0
        lut2[code] = p2 * p4 * p8 == 0 and p2 * p6 * p8 == 0
    return lut1, lut2


_ZS_LUT1, _ZS_LUT2 = _zhang_suen_luts()
# (d_row, d_col) of P2..P9, the bit order of the tables.
_NEIGHBOURS = ((-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1))
_CODE_BITS = np.array([1 << bit for bit in range(len(_NEIGHBOURS))], dtype=np.intp)


class _SparseMask:
    """A bool mask held as a zero-padded uint8 image plus the flat indices of its on-pixels.

    The thinning and staircase passes touch only the on-pixels (a ridge is ~1-3 % of its map):
    the 8-neighbour code of each comes from one gather, not from a filter over the whole map.
    """

    def __init__(self, mask: BoolArray) -> None:
        self.padded = np.pad(np.asarray(mask, dtype=np.uint8), 1)
        self.flat = self.padded.reshape(-1)  # a view: writes go to ``padded``
        width = self.padded.shape[1]
        self.offsets = np.array([dr * width + dc for dr, dc in _NEIGHBOURS], dtype=np.intp)
        self.on = np.flatnonzero(self.flat)

    def codes(self) -> IntArray:
        """8-neighbour code (bit i set when neighbour P(i+2) is on) of every on-pixel, [N]."""
        result: IntArray = self.flat[self.on[:, None] + self.offsets[None, :]] @ _CODE_BITS
        return result

    def delete(self, where: BoolArray) -> bool:
        """Switch off the on-pixels selected by ``where`` (bool [N]) at once; True if any."""
        if not where.any():
            return False
        self.flat[self.on[where]] = 0
        self.on = self.on[~where]
        return True

    def mask(self) -> BoolArray:
        return self.padded[1:-1, 1:-1].astype(bool)


# Staircase corners left by Zhang-Suen: (bits that must be on, bits that must be off) per corner.
# E.g. N and E on with S, SW, W off: the pixel only joins N to E, which touch diagonally anyway.
_CORNERS = (
    (0b0000_0101, 0b0111_0000),  # N, E  | S, SW, W
    (0b0001_0100, 0b1100_0001),  # E, S  | W, NW, N
    (0b0101_0000, 0b0000_0111),  # S, W  | N, NE, E
    (0b0100_0001, 0b0001_1100),  # W, N  | E, SE, S
)
_CORNER_LUTS = tuple(
    np.array([(c & on) == on and (c & off) == 0 for c in range(256)], dtype=bool) for on, off in _CORNERS
)


def remove_staircases(mask: BoolArray) -> BoolArray:
    """Delete the corner pixels of 8-connected staircases (4 passes, one per corner), so that a
    line has one pixel per step, as cv2.line draws it; 8-connectivity and end points are kept."""
    sparse = _SparseMask(np.asarray(mask, dtype=bool))
    if sparse.on.size == 0:
        return sparse.mask()
    for lut in _CORNER_LUTS:
        sparse.delete(lut[sparse.codes()])
    return sparse.mask()


def thin(mask: BoolArray, *, max_iterations: int = 100) -> BoolArray:
    """Zhang-Suen thinning (B >= 3, see _zhang_suen_luts) of a bool [h, w] mask to 8-connected
    lines, vectorised: each sub-iteration deletes at once the on-pixels its table marks, from
    the codes of the state before it; only the on-pixels are visited.

    Lines are one pixel wide except a 2 px thick diagonal, which B >= 3 keeps whole (its corner
    pixels go in remove_staircases, applied to the decoder's final mask; removing them here
    instead moved the benchmark's clean-map centres by +0.1 px p50).
    """
    sparse = _SparseMask(np.asarray(mask, dtype=bool))
    for _ in range(max_iterations):
        if sparse.on.size == 0:
            break
        changed = sparse.delete(_ZS_LUT1[sparse.codes()])
        changed = sparse.delete(_ZS_LUT2[sparse.codes()]) or changed
        if not changed:
            break
    return sparse.mask()
