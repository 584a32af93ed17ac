"""rp.model.train under DistributedDataParallel: two CPU processes, gloo backend, the env
variables torchrun sets (RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR/PORT). ~15 s."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp
from roadside_perception.model.data import AugmentConfig
from roadside_perception.model.train import (
    TrainConfig,
    build_model,
    load_training_checkpoint,
    seed_everything,
    train,
)
from test_train_data import write_fake_dataset


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _worker(rank: int, world: int, port: int, data: str, out: str, dump: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank),
                      WORLD_SIZE=str(world), LOCAL_RANK=str(rank), OMP_NUM_THREADS="1")
    torch.set_num_threads(1)
    cfg = TrainConfig(data=Path(data), out=Path(out), weights="scratch", arch="n", epochs=1,
                      batch=4, nominal_batch=4, imgsz=64, warmup_epochs=0,
                      augment=AugmentConfig(), workers=0, device="cpu", log_every=1000)
    result = train(cfg)
    params = {k: v.detach().clone() for k, v in result.model.named_parameters()}
    torch.save({"params": params, "history": list(result.history)},
               Path(dump) / f"rank{rank}.pt")


@pytest.mark.slow  # ~13 s: two processes
def test_two_rank_gloo_training(tmp_path: Path) -> None:
    data = write_fake_dataset(tmp_path / "ds", n_train=8, n_val=2)
    out = tmp_path / "run"
    mp.spawn(_worker, args=(2, _free_port(), str(data), str(out), str(tmp_path)), nprocs=2,
             join=True)
    r0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    r1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    assert r0["params"].keys() == r1["params"].keys()
    # gradients are all-reduced, so the parameters stay identical on both ranks
    for k, v in r0["params"].items():
        torch.testing.assert_close(v, r1["params"][k], rtol=0, atol=1e-6, msg=k)
    # and they moved away from the (common, seeded) initialisation
    seed_everything(0)
    init = dict(build_model(TrainConfig(data=data, weights="scratch", arch="n"), 20.0)[0]
                .named_parameters())
    assert not torch.equal(init["model.24.m.0.weight"], r0["params"]["model.24.m.0.weight"])
    ckpt = load_training_checkpoint(out / "last.pt")
    assert ckpt["epoch"] == 1 and ckpt["train_config"]["batch"] == 4
    assert (out / "results.csv").read_text().count("\n") == 2  # header + 1 epoch, rank 0 only
    # both ranks report the same (all-reduced) training losses
    assert r0["history"][0]["train_box"] == pytest.approx(r1["history"][0]["train_box"])
    assert r0["history"][0]["val_box"] is not None
