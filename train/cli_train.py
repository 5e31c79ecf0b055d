"""``nutsedge train``: train a detector from a TOML config (single or two-stage, III-B.3).

    nutsedge train --config configs/edge_kl_mbv3.toml --run-dir runs/edge1
    nutsedge train --resume runs/edge1            # continue from its latest checkpoint
    torchrun --nproc-per-node 2 -m train.cli_train --config ... --run-dir ...   # one process per device

Returns 0 when training finished or was interrupted cleanly (SIGINT/SIGTERM: a checkpoint is
written first), 2 for a bad config / dataset / checkpoint, 1 for a failure during training.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
from pathlib import Path

TORCH_MISSING = (
    "torch is not installed here (an `edge` install has none); training needs the `train` extra: "
    "pip install 'nutsedge[train]' (in a checkout: pip install -e '.[train]' or `make setup`)"
)


def torch_installed() -> bool:
    """Whether torch can be imported, without importing it (which takes seconds)."""
    try:
        return importlib.util.find_spec("torch") is not None
    except (ImportError, ValueError):  # a broken or blocked install
        return False


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="nutsedge train",
        description=__doc__.split("\n\n")[0],
        epilog=None if torch_installed() else f"NOTE: {TORCH_MISSING}",
    )
    p.add_argument("--config", type=Path, help="training TOML (see configs/)")
    p.add_argument("--run-dir", type=Path, help="output folder (default: runs/<config name>)")
    p.add_argument("--resume", type=Path, metavar="RUN_DIR", help="continue the run in RUN_DIR")
    p.add_argument("--max-steps", type=int, default=0, help="stop (with a checkpoint) after this many steps")
    p.add_argument("--no-progress", action="store_true", help="no progress line on stderr")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    # OpenMP's spin-waiting threads made torch up to 30x slower on a shared 2-core machine
    # (measured here); it only takes effect if set before torch loads its OpenMP runtime.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    try:
        import torch  # noqa: F401  # checked here so a cart without the extra gets a clear message
    except ImportError:
        print(f"nutsedge train: {TORCH_MISSING}", file=sys.stderr)
        return 2
    from train.coco import DatasetError
    from train.model.config import ConfigError
    from train.model.weights import InitWeightsError
    from train.training.checkpoint import CheckpointError
    from train.training.config import config_from_dict, load_config
    from train.training.distributed import init_distributed, shutdown
    from train.training.loop import TrainingError, train_run

    try:
        if args.resume is not None:
            run_dir = args.resume
            if args.config is not None:
                cfg = load_config(args.config)
            else:
                saved = run_dir / "config.json"
                if not saved.is_file():
                    raise ConfigError(f"{saved}: not found; is {run_dir} a run folder? (or pass --config)")
                cfg = config_from_dict(json.loads(saved.read_text())["config"])
        elif args.config is not None:
            cfg = load_config(args.config)
            run_dir = args.run_dir or Path("runs") / args.config.stem
        else:
            print("nutsedge train: give --config FILE.toml or --resume RUN_DIR", file=sys.stderr)
            return 2
    except (ConfigError, OSError, ValueError) as exc:
        print(f"nutsedge train: {exc}", file=sys.stderr)
        return 2
    ctx = init_distributed()
    try:
        result = train_run(
            cfg,
            run_dir,
            ctx=ctx,
            resume=args.resume is not None,
            stop_after_steps=args.max_steps,
            progress=not args.no_progress,
        )
    except (ConfigError, DatasetError, InitWeightsError, CheckpointError) as exc:
        print(f"nutsedge train: {exc}", file=sys.stderr)
        return 2
    except TrainingError as exc:
        print(f"nutsedge train: {exc}", file=sys.stderr)
        return 1
    finally:
        shutdown(ctx)
    if ctx.is_main:
        state = "interrupted" if result.interrupted else "finished"
        print(
            f"nutsedge train: {state} at step {result.position.global_step}; run folder {run_dir}",
            file=sys.stderr,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
