"""Two CPU processes with gloo (DistributedDataParallel) agree with the single-process gradient."""

from __future__ import annotations

import os
import socket
import tomllib
from pathlib import Path
from typing import Any

import torch
import torch.multiprocessing as mp

from train.model.builders import build_model
from train.training.config import PARTS, RunConfig, config_from_dict, parse_config
from train.training.data import epoch_order
from train.training.loop import forward_losses, seed_everything, train_run
from train.training.stage import stage_datasets
from train.training.toy_dataset import write_toy_coco

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
LR = 1.0  # plain SGD, one step: the parameter change is exactly -grad


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _worker(rank: int, world: int, port: int, cfg_dict: dict[str, Any], run_dir: str) -> None:
    os.environ.update(
        {
            "MASTER_ADDR": "127.0.0.1",
            "MASTER_PORT": str(port),
            "RANK": str(rank),
            "WORLD_SIZE": str(world),
            "LOCAL_RANK": str(rank),
        }
    )
    torch.set_num_threads(1)
    from train.training.distributed import init_distributed, shutdown

    ctx = init_distributed(prefer_cuda=False)
    try:
        train_run(config_from_dict(cfg_dict), Path(run_dir), ctx=ctx, progress=False)
    finally:
        shutdown(ctx)


def _config(tmp_path: Path) -> RunConfig:
    doc = tomllib.loads((CONFIGS / "tiny_test.toml").read_text())
    skel = write_toy_coco(
        tmp_path / "skel", n_images=2, width_px=128, height_px=128, level="skeleton", seed=5
    )
    doc["train"].update({"batch_size": 1, "grad_clip_norm": 0.0, "num_threads": 1})
    doc["stages"] = [
        {
            "name": "one",
            "train_json": str(skel),
            "epochs": 1,
            "lr": LR,
            "optimizer": "sgd",
            "momentum": 0.0,
            "weight_decay": 0.0,
        }
    ]
    return parse_config(doc, base_dir=tmp_path)


def test_two_gloo_processes_match_the_single_process_mean_gradient(tmp_path: Path) -> None:
    cfg = _config(tmp_path)
    run_dir = tmp_path / "ddp"
    mp.start_processes(
        _worker,
        args=(2, _free_port(), cfg.to_dict(), str(run_dir)),
        nprocs=2,
        join=True,
        start_method="spawn",
    )
    after = torch.load(run_dir / "model_final.pt", weights_only=False)["model"]

    # Reference: what each rank computes alone (its seed, rank 0's weights, its image), averaged.
    torch.set_num_threads(1)
    seed_everything(cfg.seed)
    start = build_model(cfg.model).state_dict()
    train_ds, _ = stage_datasets(cfg, cfg.stages[0])
    order = epoch_order(len(train_ds), seed=cfg.seed, epoch=0)
    grads: dict[str, torch.Tensor] = {}
    for rank in (0, 1):
        seed_everything(cfg.seed + rank)
        model = build_model(cfg.model)
        model.load_state_dict(start)
        image, target = train_ds[(0, order[rank])]
        total, _ = forward_losses(model, [image], [target], parts=PARTS, device="cpu", amp_dtype=None)
        total.backward()
        for name, p in model.named_parameters():
            assert p.grad is not None, name
            grads[name] = grads.get(name, torch.zeros_like(p)) + p.grad / 2
    assert len(grads) > 50
    for name, g in grads.items():
        step = start[name] - after[name]
        assert torch.allclose(step, LR * g, rtol=1e-3, atol=1e-6), (name, float((step - LR * g).abs().max()))
    assert any(float(g.abs().max()) > 1e-4 for g in grads.values())  # the comparison is not vacuous
