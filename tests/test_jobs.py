"""Jobs over many sequences (fresh.jobs): the same records as the serial run on every
executor, resumable, a failure kept to its sequence; Ray through a local cluster."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from fresh import jobs, synth
from fresh.cli import main
from fresh.exceptions import FreshValueError
from fresh.pipeline import DEFAULT_METHODS, PipelineModels, PipelineOptions
from fresh.runner import run_sequence

FRAMES = 10
TARGET = "proc-satty"

#: CI installs Ray and sets this, so a missing Ray fails there instead of skipping.
REQUIRE_RAY = bool(os.environ.get("FRESH_REQUIRE_RAY"))


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("jobs-data")
    for traj, dist in ((2, "close"), (1, "far")):
        spec = synth.plan_test(TARGET, traj, dist, frames=FRAMES, seed=11)
        synth.make_sequence(root, spec, progress=False)
        synth.mark_made(root, spec)
    return root


@pytest.fixture(scope="module")
def serial(data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The serial runs (fresh.runner.run_sequence, one thread): the reference."""
    out = tmp_path_factory.mktemp("jobs-serial")
    models = PipelineModels.default(TARGET, threads=1)
    for seq in sorted(data.iterdir()):
        run_sequence(seq, out / seq.name, models=models, target=TARGET, progress=False)
    return out


def records(run: Path) -> list[dict[str, Any]]:
    """A run's records without the measured times."""
    out = []
    for line in (run / "predictions.jsonl").read_text().splitlines():
        rec = json.loads(line)
        rec.pop("times_s")
        out.append(rec)
    return out


def same_runs(a: Path, b: Path, names: list[str]) -> None:
    for name in names:
        ra, rb = records(a / name), records(b / name)
        assert len(ra) == FRAMES * len(DEFAULT_METHODS)
        assert ra == rb, name
        ma = json.loads((a / name / "manifest.json").read_text())
        mb = json.loads((b / name / "manifest.json").read_text())
        assert ma["job"] == mb["job"]


def run_job(data: Path, out: Path, executor: jobs.Executor, range_frames: int) -> list[jobs.Task]:
    tasks = []
    for seq in sorted(data.iterdir()):
        job = jobs.RunJob(seq, out / seq.name, TARGET, DEFAULT_METHODS, PipelineOptions())
        tasks += jobs.plan_run(job, range_frames=range_frames, executor=executor.name)
    jobs.run_tasks(executor, tasks, progress=False)
    return tasks


@pytest.mark.parametrize(("workers", "range_frames"), [(1, 3), (2, 4)])
def test_a_job_gives_the_serial_records(
    data: Path, serial: Path, tmp_path: Path, workers: int, range_frames: int
) -> None:
    with jobs.LocalExecutor(workers) as ex:
        tasks = run_job(data, tmp_path, ex, range_frames)
    names = sorted(p.name for p in data.iterdir())
    # detect, ceil(10 / range) ranges, finish per sequence
    per_seq = 2 + -(-FRAMES // range_frames)
    assert len(tasks) == len(names) * per_seq
    same_runs(serial, tmp_path, names)
    assert not list(tmp_path.glob("*/.parts-*")), "the parts go once a run is finished"
    manifest = json.loads((tmp_path / names[0] / "manifest.json").read_text())
    assert manifest["ranges"][-1][1] == FRAMES


def test_a_rerun_keeps_what_is_done(data: Path, serial: Path, tmp_path: Path) -> None:
    seq = sorted(data.iterdir())[0]
    job = jobs.RunJob(seq, tmp_path / seq.name, TARGET, DEFAULT_METHODS, PipelineOptions())
    tasks = jobs.plan_run(job, range_frames=4)
    assert [t.key.split("/")[1] for t in tasks] == [
        "detect",
        "estimate 0-4",
        "estimate 4-8",
        "estimate 8-10",
        "finish",
    ]
    # interrupted after the detections and the first range
    with jobs.LocalExecutor(1) as ex:
        jobs.run_tasks(ex, tasks[:2], progress=False)
    again = jobs.plan_run(job, range_frames=4)
    assert [t.key.split("/")[1] for t in again] == ["estimate 4-8", "estimate 8-10", "finish"]
    with jobs.LocalExecutor(1) as ex:
        jobs.run_tasks(ex, again, progress=False)
    same_runs(serial, tmp_path, [seq.name])
    assert jobs.plan_run(job, range_frames=4) == []
    # other options are another job: planned again, the stale parts cleared
    other = jobs.RunJob(seq, job.out, TARGET, DEFAULT_METHODS, PipelineOptions(alpha=0.3))
    assert len(jobs.plan_run(other, range_frames=4)) == 5
    assert len(jobs.plan_run(job, range_frames=4, force=True)) == 5


def test_a_failed_sequence_is_named_and_the_others_are_kept(data: Path, tmp_path: Path) -> None:
    bad = tmp_path / "data"
    shutil.copytree(data, bad)
    broken = sorted(bad.iterdir())[0]
    (broken / "frames" / "00003_rgb.png").write_bytes(b"not a png")
    with jobs.LocalExecutor(1) as ex, pytest.raises(jobs.JobError) as err:
        run_job(bad, tmp_path / "runs", ex, 4)
    assert list(err.value.failures) == [broken.name]
    assert "detect" in err.value.failures[broken.name]
    assert "00003_rgb.png" in str(err.value)
    good = sorted(bad.iterdir())[1]
    assert (tmp_path / "runs" / good.name / "manifest.json").is_file()
    assert not (tmp_path / "runs" / broken.name / "manifest.json").exists()


def test_run_tasks_orders_by_dependencies_and_plans_followers() -> None:
    order: list[str] = []

    def note(name: str) -> str:
        order.append(name)
        return name

    def then() -> list[jobs.Task]:
        return [jobs.Task("s/c", "s", note, ("c",), ("s/b",), last=True)]

    tasks = [
        jobs.Task("s/b", "s", note, ("b",), ("s/a",), then=then),
        jobs.Task("s/a", "s", note, ("a",)),
    ]
    with jobs.LocalExecutor(1) as ex:
        out = jobs.run_tasks(ex, tasks, progress=False)
    assert order == ["a", "b", "c"]
    assert out == {"s/a": "a", "s/b": "b", "s/c": "c"}
    with pytest.raises(FreshValueError, match="unique"):
        jobs.run_tasks(jobs.LocalExecutor(1), [tasks[1], tasks[1]], progress=False)


def test_the_cli_runs_many_sequences_and_the_benchmark(
    data: Path, serial: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    seqs = [str(p) for p in sorted(data.iterdir())]
    out = tmp_path / "runs"
    argv = ["run", *seqs, "--out", str(out), "--workers", "2", "--range-frames", "6", "--quiet"]
    assert main(argv) == 0
    names = sorted(p.name for p in data.iterdir())
    same_runs(serial, out, names)
    assert main(argv) == 0
    assert capsys.readouterr().out.count("kept") == 2
    assert main(["eval", str(out / names[0]), "--out", str(tmp_path / "report")]) == 0
    bench = tmp_path / "bench"
    argv = ["benchmark", "--out", str(bench), "--frames", "6", "--trajectories", "1"]
    argv += ["--distances", "far", "--workers", "1", "--quiet"]
    assert main(argv) == 0
    table = (bench / "report" / "table2.csv").read_text()
    assert f"{TARGET}-1-far" in table and "average" in table
    assert synth.is_made(bench / "data", synth.plan_test(TARGET, 1, "far", frames=6))
    assert main(argv) == 0
    assert "1 made before, 1 run before" in capsys.readouterr().out


def test_a_target_without_models_is_refused_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["benchmark", "--out", str(tmp_path), "--targets", "cassini", "--frames", "4"]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "cassini" in err and TARGET in err
    assert not (tmp_path / "data").exists()


def test_the_ray_executor_says_what_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(FreshValueError, match=r"fresh\[ray\]"):
        jobs.make_executor("ray")
    with pytest.raises(FreshValueError, match="--address is for --executor ray"):
        jobs.make_executor("local", address="auto")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def ray_cluster(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """A local Ray cluster of two worker CPUs, started with ``ray start`` as a user
    would start a cluster's head node, and stopped after the tests."""
    if not REQUIRE_RAY:
        pytest.importorskip("ray")
    import ray  # noqa: F401 - fails here under FRESH_REQUIRE_RAY when Ray is missing

    ray_cli = Path(sys.executable).with_name("ray")
    port = _free_port()
    temp = tmp_path_factory.mktemp("ray")
    # Ray >= 2.61 authenticates every cluster by default: the head node and its clients
    # share a token (docs/jobs.md); older Ray ignores it
    token = secrets.token_hex(32)
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", RAY_AUTH_TOKEN=token)
    base = [str(ray_cli), "start", "--head", f"--port={port}", "--num-cpus=2"]
    base += ["--include-dashboard=false", f"--temp-dir={temp}", "--disable-usage-stats"]
    base += ["--object-store-memory=100000000"]
    started = subprocess.run(base, env=env, timeout=180, capture_output=True, text=True)
    if started.returncode != 0:
        pytest.fail(f"ray start failed ({started.returncode}):\n{started.stderr[-2000:]}")
    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setenv("RAY_AUTH_TOKEN", token)  # the client: this process
            yield f"127.0.0.1:{port}"
    finally:
        subprocess.run([str(ray_cli), "stop", "--force"], env=env, timeout=120, capture_output=True)


def test_a_ray_cluster_gives_the_serial_records(
    data: Path, serial: Path, tmp_path: Path, ray_cluster: str
) -> None:
    seqs = [str(p) for p in sorted(data.iterdir())]
    out = tmp_path / "runs"
    argv = ["run", *seqs, "--out", str(out), "--executor", "ray", "--address", ray_cluster]
    assert main([*argv, "--range-frames", "4", "--quiet"]) == 0
    same_runs(serial, out, sorted(p.name for p in data.iterdir()))
    manifest = json.loads((out / data.iterdir().__next__().name / "manifest.json").read_text())
    assert manifest["executor"] == "ray"
    # the benchmark through the cluster equals the local one
    for ex in ("local", "ray"):
        argv = ["benchmark", "--out", str(tmp_path / ex), "--frames", "5", "--trajectories"]
        argv += ["2", "--distances", "close", "--executor", ex, "--quiet"]
        argv += ["--address", ray_cluster] if ex == "ray" else ["--workers", "1"]
        assert main(argv) == 0
    for name in ("table1.csv", "table2.csv"):
        local = (tmp_path / "local" / "report" / name).read_text()
        assert local == (tmp_path / "ray" / "report" / name).read_text()
    same = f"{TARGET}-2-close"
    assert records(tmp_path / "local" / "runs" / same) == records(tmp_path / "ray" / "runs" / same)
