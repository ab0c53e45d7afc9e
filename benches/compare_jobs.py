"""A multi-sequence ``fresh run`` job on 1 and 2 workers: serially, on this machine's
processes and on a Ray cluster, in the same run; and each executor's overhead per task.

Data: ``--sequences`` synthetic test sequences of the shipped models' target
(``--frames`` frames each, made once under ``--data``). Every configuration runs every
method on all of them into a fresh folder and is timed from the call to the last
``manifest.json``:

- ``serial``: :func:`fresh.runner.run_sequence` on each sequence, one after the other,
  one thread (the peer: no job at all);
- ``local N``: :mod:`fresh.jobs` on a :class:`LocalExecutor` of N processes;
- ``ray N``: the same on a Ray cluster of N CPUs started for the job on this machine
  (``ray.init(num_cpus=N)``; its start-up is timed apart).

Records are checked equal to the serial ones (times aside). The overhead per task is
the wall time of ``--tasks`` empty tasks through each executor, per task. Prints a table
with the CPU model and the load average; ``--json FILE`` writes the results. Run:
``python benches/compare_jobs.py [--sequences 4] [--frames 24] [--range-frames 12]``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import datetime
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from compare_events import cpu_model, load_average


def nothing(i: int) -> int:
    """An empty task (the overhead measurement)."""
    return i


def make_data(root: Path, n: int, frames: int, target: str) -> list[Path]:
    from fresh import synth

    out = []
    for k in range(n):
        spec = synth.plan_test(target, 1 + k % 4, ("close", "far")[(k // 4) % 2], frames=frames)
        out.append(synth.ensure_made(root, spec))
    return out


def records(run: Path) -> list[dict[str, Any]]:
    out = []
    for line in (run / "predictions.jsonl").read_text().splitlines():
        rec = json.loads(line)
        rec.pop("times_s")
        out.append(rec)
    return out


def run_serial(seqs: list[Path], out: Path, target: str) -> float:
    from fresh.pipeline import PipelineModels
    from fresh.runner import run_sequence

    t0 = time.perf_counter()
    models = PipelineModels.default(target, threads=1)
    for s in seqs:
        run_sequence(s, out / s.name, models=models, target=target, progress=False)
    return time.perf_counter() - t0


def run_job(ex: Any, seqs: list[Path], out: Path, target: str, range_frames: int) -> float:
    from fresh import jobs
    from fresh.pipeline import DEFAULT_METHODS, PipelineOptions

    t0 = time.perf_counter()
    tasks = []
    for s in seqs:
        job = jobs.RunJob(s, out / s.name, target, DEFAULT_METHODS, PipelineOptions())
        tasks += jobs.plan_run(job, range_frames=range_frames, executor=ex.name)
    jobs.run_tasks(ex, tasks, progress=False)
    return time.perf_counter() - t0


def overhead_ms(ex: Any, n: int) -> float:
    from fresh import jobs

    tasks = [jobs.Task(f"t{i}", f"t{i}", nothing, (i,), last=True) for i in range(n)]
    jobs.run_tasks(ex, tasks[: min(n, 8)], progress=False)  # workers up and warm
    t0 = time.perf_counter()
    jobs.run_tasks(ex, tasks, progress=False)
    return 1e3 * (time.perf_counter() - t0) / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sequences", type=int, default=4)
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--range-frames", type=int, default=12)
    ap.add_argument("--tasks", type=int, default=200, help="empty tasks for the overhead")
    ap.add_argument("--data", type=Path, help="where the sequences are made (kept)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()

    from fresh import jobs

    target = jobs.targets_with_models(None)[0]
    data = args.data or Path(tempfile.gettempdir()) / "fresh-bench-jobs"
    seqs = make_data(data, args.sequences, args.frames, target)
    frames = args.sequences * args.frames
    work = Path(tempfile.mkdtemp(prefix="fresh-bench-jobs-"))
    results: list[dict[str, Any]] = []
    try:
        t = run_serial(seqs, work / "serial", target)
        results.append({"config": "serial", "workers": 1, "seconds": t})
        ref = {s.name: records(work / "serial" / s.name) for s in seqs}
        configs: list[tuple[str, int]] = [("local", 1), ("local", 2)]
        try:
            import ray  # noqa: F401

            configs += [("ray", 1), ("ray", 2)]
        except ImportError:
            print("ray is not installed: its rows are skipped", file=sys.stderr)
        for name, workers in configs:
            t0 = time.perf_counter()
            ex = jobs.make_executor(name, workers=workers)
            start_s = time.perf_counter() - t0
            try:
                out = work / f"{name}-{workers}"
                t = run_job(ex, seqs, out, target, args.range_frames)
                for s in seqs:
                    if records(out / s.name) != ref[s.name]:
                        raise SystemExit(f"{name} {workers}: records differ on {s.name}")
                per_task = overhead_ms(ex, args.tasks)
            finally:
                ex.close()
            results.append(
                {
                    "config": name,
                    "workers": workers,
                    "seconds": t,
                    "startup_s": start_s,
                    "overhead_ms_per_task": per_task,
                }
            )
    finally:
        shutil.rmtree(work, ignore_errors=True)

    serial = results[0]["seconds"]
    print(f"CPU: {cpu_model()}; load average {load_average()}")
    print(
        f"{args.sequences} sequences × {args.frames} frames of {target}, every method, "
        f"{args.range_frames} frames per task"
    )
    print(
        f"{'config':10s} {'s':>8s} {'frames/s':>9s} {'× serial':>9s} {'start s':>8s} {'ms/task':>8s}"
    )
    for r in results:
        start = f"{r['startup_s']:8.2f}" if "startup_s" in r else f"{'–':>8s}"
        over = f"{r['overhead_ms_per_task']:8.2f}" if "overhead_ms_per_task" in r else f"{'–':>8s}"
        label = f"{r['config']} {r['workers']}" if r["config"] != "serial" else "serial"
        print(
            f"{label:10s} {r['seconds']:8.1f} {frames / r['seconds']:9.2f} "
            f"{serial / r['seconds']:9.2f} {start} {over}"
        )
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "date": datetime.date.today().isoformat(),
                    "cpu": cpu_model(),
                    "load_average": load_average(),
                    "sequences": args.sequences,
                    "frames": args.frames,
                    "range_frames": args.range_frames,
                    "results": results,
                },
                indent=2,
            )
            + "\n"
        )


if __name__ == "__main__":
    main()
