"""``fresh bench``: the per-stage and per-method timings on the demo data, as JSON."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fresh.cli import main
from fresh.pipeline import DEFAULT_METHODS


@pytest.mark.parametrize("mc_dropout", ["head", "trained"])
def test_bench_times_every_stage_and_method(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, mc_dropout: str
) -> None:
    monkeypatch.setenv("FRESH_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "bench.json"
    argv = ["bench", "--frames", "4", "--max-frames", "3", "--threads", "1"]
    assert main([*argv, "--mc-dropout", mc_dropout, "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    (run,) = result["runs"]
    # the head twins are the deterministic nets with a mask input: one pass per channel
    assert run["one_pass"] == {"rgb": mc_dropout == "head", "event": mc_dropout == "head"}
    assert run["frames"] == 3
    for stage in ("detection", "landmarks", "mc_sampling"):
        assert run["stages"][stage]["mean_ms"] > 0, stage
    assert set(run["methods"]) == set(DEFAULT_METHODS)
    assert all(v["ms_per_frame"] > 0 for v in run["methods"].values())
    assert result["cpu"] and result["mc_dropout"] == mc_dropout
