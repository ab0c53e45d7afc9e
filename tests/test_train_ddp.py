"""Data-parallel training (``fresh train --nproc N``) on the CPU with gloo, on the tiny
fixture of test_train.py: two processes with batch 2 against one with batch 4,
checkpoints that load and export, resume, and errors.

Skipped where torch is not installed (CI installs no torch)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fresh.cli import main
from fresh.exceptions import FreshValueError
from test_train import _config, fixture_data  # noqa: F401  (the fixture)

# Per-step losses of 2 processes × batch 2 against 1 × batch 4 (no dropout): the same
# samples, augmentations and averaged gradients, but BatchNorm normalises by each
# process's own batch statistics (2 samples instead of 4). Measured on these 5 steps:
# 1.7e-4 relative at the first step (the same weights; only the statistics differ),
# at most 5e-3 after. Both deterministic, so a margin of 2; a wrong split of the batch
# (both ranks on rank 0's samples) measured 3.3 % off at the second step.
LOSS_RTOL = 0.01


def _losses(run: Path) -> list[float]:
    log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    return [e["loss"] for e in log if "loss" in e]


def _cfg(train_dir: Path, val: Path, out: Path, **kw: Any) -> Any:
    return replace(_config(train_dir, val, out, "landmarks"), dropout=0.0, **kw)


def test_two_processes_follow_one_with_the_doubled_batch_and_resume(
    fixture_data: tuple[Path, Path],  # noqa: F811
    tmp_path: Path,
) -> None:
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnx")
    torch.set_num_threads(1)
    import fresh.models as fm
    from fresh.train.export import export_checkpoint
    from fresh.train.trainer import train

    train_dir, val = fixture_data
    one = train(_cfg(train_dir, val, tmp_path / "one", batch=4))
    two = train(_cfg(train_dir, val, tmp_path / "two", batch=2, nproc=2))
    a, b = _losses(tmp_path / "one"), _losses(tmp_path / "two")
    assert len(a) == len(b) == 5
    np.testing.assert_allclose(b, a, rtol=LOSS_RTOL)
    # checkpoints as a one-process run's: the model's own names, every rank's generator
    ck1, ck2 = torch.load(one, weights_only=False), torch.load(two, weights_only=False)
    assert ck2["model"].keys() == ck1["model"].keys() and ck2["step"] == 5
    assert len(ck2["torch_rng_ranks"]) == 2 and ck2["config"]["nproc"] == 2
    assert not torch.equal(*ck2["torch_rng_ranks"])  # each rank its own dropout masks
    log = [json.loads(line) for line in (tmp_path / "two" / "log.jsonl").read_text().splitlines()]
    assert log[0]["processes"] == 2 and log[0]["batch_total"] == 4
    assert any("val_median_px" in e for e in log) and (tmp_path / "two" / "best.pt").is_file()
    assert (tmp_path / "two" / "stage0.pt").is_file()
    assert (tmp_path / "two" / "curves.csv").is_file()
    export_checkpoint(two, tmp_path / "lm.onnx")
    m = fm.LandmarkRegressor(tmp_path / "lm.onnx", threads=1)
    assert m.info.input_size == (64, 64) and m.info.num_landmarks == 8
    # stopped by the time limit (rank 0's clock stops every rank at the same step), then
    # resumed: the same weights and losses as the uninterrupted run
    part = _cfg(train_dir, val, tmp_path / "part", batch=2, nproc=2)
    assert torch.load(train(part, max_minutes=0.0), weights_only=False)["step"] == 1
    ck3 = torch.load(train(part, resume=True), weights_only=False)
    assert ck3["step"] == 5
    for k in ck2["model"]:
        assert torch.equal(ck2["model"][k], ck3["model"][k]), k
    assert _losses(tmp_path / "part") == b


def _fail_on_rank_1(world: Any, store: str) -> None:
    import torch
    import torch.distributed as dist

    from fresh.train.distributed import process_group

    with process_group(world, torch.device("cpu"), store):
        if world.rank == 1:
            raise FreshValueError("rank 1 cannot go on")
        dist.barrier()  # rank 0 waits for rank 1, which never comes


def test_a_failing_process_fails_the_run_with_its_error() -> None:
    pytest.importorskip("torch")
    from fresh.train.distributed import spawn

    with pytest.raises(FreshValueError, match="rank 1 cannot go on"):
        spawn(_fail_on_rank_1, 2, ())


def test_process_counts_and_torchrun_environment(
    fixture_data: tuple[Path, Path],  # noqa: F811
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    pytest.importorskip("torch")
    from fresh.train.distributed import World, torchrun_world
    from fresh.train.trainer import train

    train_dir, val = fixture_data
    code = main(
        [
            "train",
            "landmarks",
            "--data",
            str(train_dir),
            "--target",
            "cube",
            "--channel",
            "rgb",
            "--out",
            str(tmp_path / "x"),
            "--nproc",
            "0",
        ]
    )
    assert code == 1 and "at least 1" in capsys.readouterr().err
    assert torchrun_world() is None
    for k, v in {"RANK": "1", "WORLD_SIZE": "4", "LOCAL_RANK": "1", "MASTER_ADDR": "h"}.items():
        monkeypatch.setenv(k, v)
    assert torchrun_world() == World(1, 4, 1)
    with pytest.raises(FreshValueError, match="torchrun started 4"):
        train(_cfg(train_dir, val, tmp_path / "y", nproc=2))
