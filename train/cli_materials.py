"""``nutsedge materials``: build a material library (paper III-A.1, A.2).

nutsedge materials procedural --out LIB [--templates 40] [--backgrounds 12] [--seed 0]
nutsedge materials import-labelme FILE_OR_DIR... --out LIB
nutsedge materials import-masks --images DIR --masks DIR --class 2 --out LIB
nutsedge materials sample DIR [--fraction 0.05] [--strata 4] [--seed 0]
nutsedge materials show LIB
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from train.materials.library import (
    LibraryError,
    brightness,
    library_sigma_px,
    load_library,
    read_rgb,
    save_library,
)


def _procedural(a: argparse.Namespace) -> int:
    from train.materials.procedural import procedural_materials

    templates, backgrounds = procedural_materials(
        n_templates=a.templates, n_backgrounds=a.backgrounds, seed=a.seed, patch_px=a.patch_px
    )
    sigma = library_sigma_px(templates) if templates else None
    save_library(a.out, templates, backgrounds, sigma_px=sigma, meta={"kind": "procedural", "seed": a.seed})
    print(
        f"wrote {len(templates)} templates and {len(backgrounds)} backgrounds to {a.out} (σ fit = {sigma} px)"
    )
    return 0


def _import_labelme(a: argparse.Namespace) -> int:
    from train.materials.labelme import import_labelme, labelme_paths

    paths = labelme_paths(a.inputs)
    if a.split:
        keep = set(_only(a) or [])
        paths = [p for p in paths if p.stem in keep or p.name in keep or f"{p.stem}.jpg" in keep]
        if not paths:
            raise LibraryError(f"{a.split}: none of its {a.part!r} photos has a labelme file in {a.inputs}")
    imp = import_labelme(
        paths,
        label=a.label,
        refine=not a.no_refine,
        patches_per_image=a.patches_per_image,
        patch_px=a.patch_px,
        seed=a.seed,
    )
    templates = imp.templates
    backgrounds = [read_rgb(p) for p in a.backgrounds] if a.backgrounds else []
    bg_ids = [f"given{i:03d}" for i in range(len(backgrounds))] + imp.background_ids
    backgrounds += imp.backgrounds
    sigma = library_sigma_px(templates) if templates else None
    save_library(
        a.out,
        templates,
        backgrounds,
        background_ids=bg_ids,
        sigma_px=sigma,
        meta={
            "kind": "labelme",
            "files": [str(p) for p in paths],
            "label": a.label,
            "labels_seen": dict(imp.labels_seen),
            "refinement": imp.refinements,
        },
    )
    loose = sum(len(f.loose_boxes) for f in imp.files)
    derived = sum(t.skeleton_source == "derived" for t in templates)
    skipped = {k: v for k, v in imp.labels_seen.items() if a.label is not None and k != a.label}
    if skipped:
        print("skipped polygons labelled " + ", ".join(f"{k!r} ×{v}" for k, v in sorted(skipped.items())))
    if imp.refinements:
        refined = [r for r in imp.refinements.values() if r["method"] == "exg-otsu"]
        kept = sorted(float(r["kept_fraction"]) for r in refined)
        median = f"{kept[len(kept) // 2]:.0%}" if kept else "-"
        print(
            f"refined {len(refined)} of {len(imp.refinements)} polygons to their plant (median {median} of the "
            "polygon kept; the rest kept the polygon, reasons in manifest.json meta.refinement)"
        )
    print(
        f"wrote {len(templates)} templates ({derived} with derived skeletons) and {len(backgrounds)} backgrounds "
        f"from {len(imp.files)} files to {a.out}; {loose} box-only labels; σ fit = {sigma} px"
    )
    return 0


def _import_masks(a: argparse.Namespace) -> int:
    from train.materials.masks import import_mask_folder

    templates, backgrounds, bg_ids = import_mask_folder(
        Path(a.images),
        Path(a.masks),
        class_id=a.class_id,
        background_class=tuple(int(c) for c in str(a.background_class).split(",")),
        patch_px=a.patch_px,
        patches_per_image=a.patches_per_image,
        min_area_px=a.min_area_px,
        seed=a.seed,
        only=_only(a),
    )
    sigma = library_sigma_px(templates) if templates else None
    save_library(
        a.out,
        templates,
        backgrounds,
        background_ids=bg_ids,
        sigma_px=sigma,
        meta={"kind": "masks", "images": a.images, "class": a.class_id},
    )
    print(
        f"wrote {len(templates)} templates (derived skeletons) and {len(backgrounds)} backgrounds to {a.out}; σ fit = {sigma} px"
    )
    return 0


def _only(a: argparse.Namespace) -> list[str] | None:
    """The photos to import: ``--only`` stems, or one part of a ``nutsedge data split`` file."""
    if a.split:
        from train.cli_data import split_part

        return split_part(a.split, a.part)
    return a.only.split(",") if a.only else None


def _sample(a: argparse.Namespace) -> int:
    from train.materials.sampling import stratified_sample

    photos = sorted(p for p in Path(a.dir).iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
    values = [brightness(read_rgb(p)[::8, ::8]) for p in photos]
    chosen = stratified_sample(values, fraction=a.fraction, n_strata=a.strata, seed=a.seed)
    for i in chosen:
        print(f"{photos[i]}\tbrightness={values[i]:.1f}")
    return 0


def _show(a: argparse.Namespace) -> int:
    lib = load_library(a.lib)
    sources: dict[str, int] = {}
    for t in lib.templates:
        sources[t.skeleton_source] = sources.get(t.skeleton_source, 0) + 1
    print(
        json.dumps(
            {
                "templates": len(lib.templates),
                "backgrounds": len(lib.backgrounds),
                "sigma_px": lib.sigma_px,
                "skeleton_sources": sources,
                "meta": lib.meta,
            },
            indent=1,
        )
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="nutsedge materials", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("procedural", help="render a procedural library (turf patches, nutsedge plants)")
    s.add_argument("--out", required=True)
    s.add_argument("--templates", type=int, default=40)
    s.add_argument("--backgrounds", type=int, default=12)
    s.add_argument("--patch-px", type=int, default=320)
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(fn=_procedural)
    s = sub.add_parser(
        "import-labelme", help="templates from labelme JSON (polygon, line/linestrip, rectangle)"
    )
    s.add_argument("inputs", nargs="+", help="labelme .json files or folders of them")
    s.add_argument("--out", required=True)
    s.add_argument("--backgrounds", nargs="*", help="nutsedge-free turf patch images")
    s.add_argument("--label", help="import the polygons of this label only (required when files use several)")
    s.add_argument(
        "--no-refine", action="store_true", help="keep each polygon as drawn (no ExG/Otsu refinement)"
    )
    s.add_argument(
        "--patches-per-image",
        type=int,
        default=2,
        help="background patches cut from each photo outside its plants",
    )
    s.add_argument("--patch-px", type=int, default=160)
    s.add_argument("--split", help="import only one part of this `nutsedge data split` file")
    s.add_argument("--part", default="train")
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(fn=_import_labelme)
    s = sub.add_parser("import-masks", help="templates from class-mask images (e.g. carrot-weed)")
    s.add_argument("--images", required=True)
    s.add_argument("--masks", required=True)
    s.add_argument(
        "--class",
        dest="class_id",
        type=int,
        required=True,
        help="class value whose components become templates",
    )
    s.add_argument(
        "--background-class",
        default="0",
        help="class value(s) a background patch may hold, comma-separated (e.g. 0,1: soil and crop)",
    )
    s.add_argument("--patch-px", type=int, default=160)
    s.add_argument("--patches-per-image", type=int, default=2)
    s.add_argument("--min-area-px", type=int, default=400)
    s.add_argument("--only", help="comma-separated photo stems to import (e.g. a training split)")
    s.add_argument("--split", help="import only one part of this `nutsedge data split` file")
    s.add_argument("--part", default="train", help="the part of --split (default train)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", required=True)
    s.set_defaults(fn=_import_masks)
    s = sub.add_parser("sample", help="stratified random sample of raw photos by lighting (III-A.1)")
    s.add_argument("dir")
    s.add_argument("--fraction", type=float, default=0.05)
    s.add_argument("--strata", type=int, default=4)
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(fn=_sample)
    s = sub.add_parser("show", help="summarise a library")
    s.add_argument("lib")
    s.set_defaults(fn=_show)
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.fn(args))
    except (LibraryError, ValueError, OSError) as exc:
        print(f"nutsedge materials {args.cmd}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
