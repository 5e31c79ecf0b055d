"""The field format (DESIGN.md "Field"): a long strip of synthetic turf and every plant in it.

``FIELD.json`` (written by ``nutsedge synth field``, read by the simulated camera and the
scoring sprayer)::

    {"format": "nutsedge-field", "version": 1, "image": "field.jpg", "px_per_m": 2000,
     "length_m": 20.0, "width_m": 0.6, "seed": 0, "density_per_m2": 4.0,
     "plants": [{"id": 0, "center_m": [x, y], "radius_m": r, "skeleton_m": [[x1, y1, x2, y2], ...],
                 "polygon_m": [[x, y], ...], "template_id": "p0003"}, ...]}

Field frame: x along the strip (the cart drives towards +x), y across it to the right, both in
metres, origin at the start of the strip on its centre line; z down. This is the cart frame
(FRD) of a cart whose reference point is at field x = cart position, y = 0, heading +x.
The image: row r, column c (pixel centres at +0.5) ↔ x = (r + 0.5) / px_per_m,
y = (c + 0.5) / px_per_m - width_m / 2.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

DEFAULT_FIELD = Path(__file__).resolve().parent / "assets" / "demo_field" / "field.json"
"""The bundled demo field (``sim:default``); edge/assets/demo_field/README.md says how it is made."""
FORMAT = "nutsedge-field"
VERSION = 1


class FieldError(ValueError):
    """A field file is missing, malformed or does not match its image."""


@dataclass(frozen=True)
class FieldPlant:
    plant_id: int
    center_m: tuple[float, float]
    radius_m: float
    skeleton_m: npt.NDArray[np.float32]
    polygon_m: npt.NDArray[np.float32]
    template_id: str = ""


@dataclass(frozen=True)
class Field:
    path: Path
    image_path: Path
    px_per_m: float
    length_m: float
    width_m: float
    plants: tuple[FieldPlant, ...]
    meta: dict[str, Any]

    def field_to_image_px(self, xy_field_m: npt.NDArray[np.floating]) -> npt.NDArray[np.float64]:
        """[N, 2] field (x, y) m → [N, 2] image (column u, row v), continuous pixels."""
        xy = np.asarray(xy_field_m, np.float64).reshape(-1, 2)
        u = (xy[:, 1] + self.width_m / 2) * self.px_per_m
        v = xy[:, 0] * self.px_per_m
        return np.stack([u, v], axis=1)

    def image_px_to_field(self, uv_px: npt.NDArray[np.floating]) -> npt.NDArray[np.float64]:
        """Inverse of :meth:`field_to_image_px`."""
        uv = np.asarray(uv_px, np.float64).reshape(-1, 2)
        return np.stack([uv[:, 1] / self.px_per_m, uv[:, 0] / self.px_per_m - self.width_m / 2], axis=1)

    def load_image(self) -> npt.NDArray[np.uint8]:
        """The strip as RGB uint8 [rows = length, cols = width, 3]."""
        img = cv2.imread(str(self.image_path), cv2.IMREAD_COLOR)
        if img is None:
            raise FieldError(f"{self.image_path}: the field image is missing or not an image")
        expected = (round(self.length_m * self.px_per_m), round(self.width_m * self.px_per_m))
        if abs(img.shape[0] - expected[0]) > 1 or abs(img.shape[1] - expected[1]) > 1:
            raise FieldError(
                f"{self.image_path}: image is {img.shape[1]}x{img.shape[0]} px but {self.path.name} says "
                f"{self.width_m} m x {self.length_m} m at {self.px_per_m} px/m ({expected[1]}x{expected[0]})"
            )
        return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), dtype=np.uint8)


def load_field(path: str | Path) -> Field:
    """Read a field JSON; every problem names the file and the key."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise FieldError(
            f"{path}: no such field file; make one with `nutsedge synth field --out DIR`"
        ) from exc
    except json.JSONDecodeError as exc:
        raise FieldError(f"{path}: not JSON ({exc})") from exc
    if doc.get("format") != FORMAT or doc.get("version") != VERSION:
        raise FieldError(
            f"{path}: format {doc.get('format')!r} v{doc.get('version')!r}, expected {FORMAT!r} v{VERSION}"
        )
    try:
        px_per_m = float(doc["px_per_m"])
        length_m = float(doc["length_m"])
        width_m = float(doc["width_m"])
        image = path.parent / str(doc["image"])
    except (KeyError, TypeError, ValueError) as exc:
        raise FieldError(f"{path}: needs image, px_per_m, length_m, width_m ({exc!r})") from exc
    for key, v in (("px_per_m", px_per_m), ("length_m", length_m), ("width_m", width_m)):
        if not v > 0:
            raise FieldError(f"{path}: {key} must be > 0, got {v}")
    plants = []
    for i, p in enumerate(doc.get("plants", [])):
        try:
            plants.append(
                FieldPlant(
                    plant_id=int(p["id"]),
                    center_m=(float(p["center_m"][0]), float(p["center_m"][1])),
                    radius_m=float(p["radius_m"]),
                    skeleton_m=np.asarray(p.get("skeleton_m", []), np.float32).reshape(-1, 4),
                    polygon_m=np.asarray(p.get("polygon_m", []), np.float32).reshape(-1, 2),
                    template_id=str(p.get("template_id", "")),
                )
            )
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise FieldError(f"{path}: plants[{i}]: needs id, center_m [x, y], radius_m ({exc!r})") from exc
    known = {"format", "version", "image", "px_per_m", "length_m", "width_m", "plants"}
    return Field(
        path=path,
        image_path=image,
        px_per_m=px_per_m,
        length_m=length_m,
        width_m=width_m,
        plants=tuple(plants),
        meta={k: v for k, v in doc.items() if k not in known},
    )
