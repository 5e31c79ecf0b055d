"""``nutsedge data``: real labelled photos as datasets (the paper's D_r and D_t), split by photo.

nutsedge data import-masks --images DIR --masks DIR --class 2 --label weed --out DS/all.json [--level mask|box]
nutsedge data import-labelme DIR_OR_FILES... --label nutsedge --out DS/all.json [--level mask|box]
nutsedge data split DS/all.json --test 12 --seed 0 --out DS      # DS/train.json, DS/test.json, DS/split.json
nutsedge data split DS/all.json --test 12 --val 6 --seed 0 --out DS  # ... and DS/val.json (the threshold's photos)
nutsedge data check DS/all.json                                 # counts, sizes, suspicious boxes

Skeletons and centres of real photos are derived from their masks and marked so
(``skeleton_source = "derived"``). The split is by photo and stratified by lighting, so no photo
is both a template source (``materials import-masks --split DS/split.json --part train``) and a
test image.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from train.coco import DatasetError, load_coco
from train.progress import Progress


def _progress(label: str) -> Callable[[int, int, str], None]:
    """A callback (done, total, name) drawing one progress line; closed at the last item."""
    bars: list[Progress] = []

    def update(done: int, total: int, name: str) -> None:
        if not bars:
            bars.append(Progress(total, label))
        bars[0].update(1, photo=name)
        if done == total:
            bars[0].__exit__()

    return update


def _write(doc: dict[str, Any], out: Path, level: str) -> None:
    from train.photoset import write_json

    write_json(doc, out)
    n_img = len(doc["images"])
    n_ann = len(doc["annotations"])
    empty = sum(1 for img in doc["images"] if not any(a["image_id"] == img["id"] for a in doc["annotations"]))
    derived = (
        "; skeletons and centres are derived from the masks (marked 'derived')" if level == "mask" else ""
    )
    print(
        f"wrote {out}: {n_img} photos, {n_ann} instances ({level} level), {empty} photos with none{derived}"
    )


def _import_masks(a: argparse.Namespace) -> int:
    from train.photoset import coco_document, labels_from_mask_folder

    only = split_part(a.split, a.part) if a.split else None
    photos = labels_from_mask_folder(
        Path(a.images),
        Path(a.masks),
        class_id=a.class_id,
        min_area_px=a.min_area_px,
        merge_px=a.merge_px,
        only=only,
        progress=_progress("import"),
    )
    out = Path(a.out)
    doc = coco_document(photos, json_dir=out.parent, category=a.label, level=a.level, source=str(a.images))
    _write(doc, out, a.level)
    return 0


def _import_labelme(a: argparse.Namespace) -> int:
    from train.materials.labelme import labelme_paths
    from train.materials.library import LibraryError
    from train.photoset import coco_document, labels_from_labelme

    try:
        paths = labelme_paths(a.inputs)
    except LibraryError as exc:
        raise DatasetError(str(exc)) from exc
    scan = labels_from_labelme(paths, label=a.label, progress=_progress("import"))
    skipped = {k: v for k, v in scan.labels_seen.items() if k != a.label}
    if skipped:
        print(
            f"labels skipped (not {a.label!r}): "
            + ", ".join(f"{k!r} ×{v}" for k, v in sorted(skipped.items())),
            file=sys.stderr,
        )
    out = Path(a.out)
    doc = coco_document(scan.photos, json_dir=out.parent, category=a.label, level=a.level, source="labelme")
    _write(doc, out, a.level)
    return 0


def split_part(split_json: str, part: str) -> list[str]:
    try:
        doc = json.loads(Path(split_json).read_text())
    except FileNotFoundError as exc:
        raise DatasetError(f"{split_json}: no such split file (make one with `nutsedge data split`)") from exc
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{split_json}: not JSON ({exc})") from exc
    if part not in doc or not isinstance(doc[part], list):
        raise DatasetError(
            f"{split_json}: has no list {part!r} (parts: {sorted(k for k in doc if isinstance(doc[k], list))})"
        )
    return [str(x) for x in doc[part]]


def _split(a: argparse.Namespace) -> int:
    from train.photoset import stratified_split, subset_document, write_json

    src = Path(a.dataset)
    load_coco(src, decode_masks=False)  # validate first: every error names the entry
    doc = json.loads(src.read_text())
    names = [Path(img["file_name"]).name for img in doc["images"]]
    if len(set(names)) != len(names):
        raise DatasetError(f"{src}: two images share a file name; a split by photo needs unique names")
    lighting = [float(img.get("lighting", 0.0)) for img in doc["images"]]
    train, test = stratified_split(names, lighting, n_test=a.test, seed=a.seed)
    val: list[str] = []
    if a.val:
        # From the photos left after the test draw, so the test part is the one --val 0 gives.
        light_of = dict(zip(names, lighting, strict=True))
        if a.val < 0 or a.val >= len(train):
            raise DatasetError(
                f"split: --val must be between 0 and {len(train) - 1} photos ({len(train)} left after "
                f"--test {a.test}), got {a.val}"
            )
        train, val = stratified_split(train, [light_of[n] for n in train], n_test=a.val, seed=a.seed + 1)
    out = Path(a.out)
    parts = {"train": train, "test": test, **({"val": val} if val else {})}
    for part, keep in parts.items():
        write_json(subset_document(doc, set(keep), src_dir=src.parent, dst_dir=out), out / f"{part}.json")
    write_json(
        {
            "dataset": str(src),
            "seed": a.seed,
            "strategy": "by photo, one test (then one validation) photo per lighting stratum (III-A.1)",
            **parts,
        },
        out / "split.json",
    )
    print(
        f"split {len(names)} photos: "
        + ", ".join(f"{len(v)} {k}" for k, v in parts.items())
        + f" -> {out}/{{{','.join(parts)},split}}.json"
    )
    return 0


def _check(a: argparse.Namespace) -> int:
    import numpy as np

    recs = load_coco(a.dataset, decode_masks=False)
    sides = []
    huge = []
    for r in recs:
        for inst in r.instances:
            _, _, w, h = inst.box_xywh_px
            sides.append(max(w, h))
            if w * h > 0.25 * r.width * r.height:
                huge.append(f"{r.path.name} annotation {inst.annotation_id} ({w:.0f}x{h:.0f} px)")
    n = len(sides)
    print(f"{a.dataset}: {len(recs)} images, {n} instances")
    if n:
        s = np.asarray(sides)
        print(
            f"box longest side px: p5 {np.percentile(s, 5):.0f}, p50 {np.median(s):.0f}, p95 {np.percentile(s, 95):.0f}"
        )
    if huge:
        print(
            f"{len(huge)} box(es) cover over a quarter of their image (merged plants?): "
            + "; ".join(huge[:10])
        )
    return 0


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(
        prog="nutsedge data", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    m = sub.add_parser("import-masks", help="photos + class-mask PNGs -> COCO dataset")
    m.add_argument("--images", required=True)
    m.add_argument("--masks", required=True)
    m.add_argument("--class", dest="class_id", type=int, required=True, help="the mask class to detect")
    m.add_argument("--label", default="nutsedge", help="category name written into the dataset")
    m.add_argument("--min-area-px", type=int, default=400)
    m.add_argument("--merge-px", type=int, default=5, help="closing radius that joins one plant's leaves")
    m.add_argument("--level", choices=("mask", "box"), default="mask")
    m.add_argument("--split", help="only the photos of one part of this split.json")
    m.add_argument("--part", default="train")
    m.add_argument("--out", required=True, help="the dataset JSON to write")
    m.set_defaults(fn=_import_masks)
    lm = sub.add_parser("import-labelme", help="labelme JSON files -> COCO dataset")
    lm.add_argument("inputs", nargs="+")
    lm.add_argument("--label", required=True, help="the labelme label of the plants to detect")
    lm.add_argument("--level", choices=("mask", "box"), default="mask")
    lm.add_argument("--out", required=True)
    lm.set_defaults(fn=_import_labelme)
    s = sub.add_parser("split", help="split a photo dataset by photo, stratified by lighting")
    s.add_argument("dataset")
    s.add_argument("--test", type=int, required=True, help="number of test photos")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument(
        "--val",
        type=int,
        default=0,
        help="also hold out this many of the remaining photos as a validation part (val.json), "
        "stratified the same way: the photos a score threshold is chosen on (default 0: none)",
    )
    s.add_argument("--out", required=True, help="folder for train.json, test.json, split.json (and val.json)")
    s.set_defaults(fn=_split)
    c = sub.add_parser("check", help="counts, box sizes and suspicious boxes of a dataset")
    c.add_argument("dataset")
    c.set_defaults(fn=_check)
    a = p.parse_args(argv)
    try:
        return int(a.fn(a))
    except (DatasetError, OSError) as exc:
        print(f"nutsedge data: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
