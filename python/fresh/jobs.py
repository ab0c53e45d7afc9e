"""Jobs over many sequences: synthesis, runs and evaluation as tasks on an executor.

A job is a set of tasks with dependencies, run by :func:`run_tasks` on an executor:
:class:`LocalExecutor` (this process, or a pool of processes on this machine) or
:class:`RayExecutor` (a Ray cluster: one started on this machine, or an existing one at
an address; ``pip install 'fresh[ray]'``). Tasks are module-level functions of plain
arguments (paths, options, model folders) that write their results into files under
the job's output folder, which every worker must see at the same path (one machine, or
a shared file system on a cluster), and return small summaries.

A run of one sequence (:class:`RunJob`) is three kinds of task, which split exactly
along :class:`fresh.pipeline.Pipeline`'s own stages:

1. ``detect``: detection and Alg. 1's temporal box gate over the whole sequence, frame
   after frame (the gate depends on the frames before): ``.parts-<job>/detections.jsonl``;
2. ``estimate`` per frame range (``range_frames``; one range for short sequences):
   landmarks, MC sampling and the per-frame methods' fusion, which depend only on the
   frame and its box (MC masks are seeded per frame): ``.parts-<job>/records-A-B.jsonl``;
3. ``finish``: the tracked methods over the ranges' records in frame order (the
   tracker depends on the frames before), the optional smoother, then
   ``predictions.jsonl`` and ``manifest.json``; the parts folder is removed.

Every intermediate file is written under a temporary name and renamed when complete,
so a rerun of the same job (``manifest.json``'s ``job`` digest, :func:`fresh.runner.
run_fingerprint`) skips what is done: finished runs, and the detections and ranges of an
interrupted one. The records are those of :func:`fresh.runner.run_sequence` on the same
inputs, whatever the executor, worker count or range size (tested), but for the
measured times (``times_s``, ``wall_time_s``).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fresh.exceptions import FreshError, FreshValueError

__all__ = [
    "DEFAULT_RANGE_FRAMES",
    "Executor",
    "JobError",
    "LocalExecutor",
    "RayExecutor",
    "RunJob",
    "SynthJob",
    "Task",
    "adapted_models",
    "check_job_models",
    "check_models",
    "detect_task",
    "estimate_task",
    "eval_task",
    "finish_task",
    "make_executor",
    "plan_eval",
    "plan_run",
    "plan_synth",
    "run_tasks",
    "synth_task",
    "targets_with_models",
]

DEFAULT_RANGE_FRAMES = 1000
"""Frames per ``estimate`` task: a sequence of up to this many frames is one task."""


class JobError(FreshError):
    """Some tasks of a job failed; ``failures`` maps each failed sequence (or group) to
    its error. The others' results are written."""

    def __init__(self, failures: dict[str, str], done: int, total: int) -> None:
        lines = "\n".join(f"  {k}: {v}" for k, v in failures.items())
        super().__init__(
            f"{len(failures)} of {total} sequences failed ({done} done, kept):\n{lines}"
        )
        self.failures = failures


# --------------------------------------------------------------------------- executors


class Executor:
    """Runs task functions: ``submit`` returns a handle, ``wait`` blocks until at least
    one of the handles is done and returns the done ones, ``result`` gives a done
    handle's value (or raises its task's exception)."""

    name = "executor"
    workers = 1

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        raise NotImplementedError

    def wait(self, handles: Sequence[Any]) -> list[Any]:
        raise NotImplementedError

    def result(self, handle: Any) -> Any:
        raise NotImplementedError

    def close(self) -> None:
        """Releases the workers (a cluster started by this executor is stopped)."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Done:
    """The handle of a task run inline."""

    def __init__(self, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
        self.value: Any = None
        self.error: BaseException | None = None
        try:
            self.value = fn(*args)
        except Exception as e:  # kept for result(), as a pool would
            self.error = e


class LocalExecutor(Executor):
    """This machine: ``workers`` = 1 runs each task in this process when it is
    submitted; more start a pool of that many processes (spawned, so no thread state of
    this process is inherited), each task in one of them."""

    name = "local"

    def __init__(self, workers: int = 1) -> None:
        if workers < 1:
            raise FreshValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers
        self._pool: Any = None
        if workers > 1:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(
                workers, mp_context=multiprocessing.get_context("spawn")
            )

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        if self._pool is None:
            return _Done(fn, args)
        return self._pool.submit(fn, *args)

    def wait(self, handles: Sequence[Any]) -> list[Any]:
        if self._pool is None:
            return list(handles)
        from concurrent.futures import FIRST_COMPLETED
        from concurrent.futures import wait as fwait

        done, _ = fwait(handles, return_when=FIRST_COMPLETED)
        return list(done)

    def result(self, handle: Any) -> Any:
        if isinstance(handle, _Done):
            if handle.error is not None:
                raise handle.error
            return handle.value
        return handle.result()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


class RayExecutor(Executor):
    """A Ray cluster: ``address`` an existing one (``"auto"``, ``"ray://host:10001"``,
    ``"host:6379"``; default: ``RAY_ADDRESS``, else a cluster of ``workers`` CPUs
    started for this job on this machine and stopped at :meth:`close`). Each task asks
    for one CPU; fresh must be installed on every node, and the job's folders must be
    at the same paths on all of them."""

    name = "ray"

    def __init__(self, address: str | None = None, workers: int | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise FreshValueError(
                "the ray executor needs Ray: pip install 'fresh[ray]' (or pip install ray)"
            ) from None
        self._ray = ray
        address = address or os.environ.get("RAY_ADDRESS") or None
        self._connected = False  # by this executor (a caller's own ray.init is left alone)
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"log_to_driver": False}
            if address is None:
                kwargs.update(num_cpus=workers, include_dashboard=False)
            try:
                ray.init(address=address, **kwargs)
            except Exception as e:  # ConnectionError, ValueError, RuntimeError: Ray's own
                raise FreshValueError(f"cannot start or reach the Ray cluster: {e}") from e
            self._connected = True
        self.workers = int(ray.cluster_resources().get("CPU", 1))
        self._remote: dict[Callable[..., Any], Any] = {}

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        remote = self._remote.get(fn)
        if remote is None:
            remote = self._remote[fn] = self._ray.remote(num_cpus=1, max_retries=0)(fn)
        return remote.remote(*args)

    def wait(self, handles: Sequence[Any]) -> list[Any]:
        done, _ = self._ray.wait(list(handles), num_returns=1)
        return list(done)

    def result(self, handle: Any) -> Any:
        try:
            return self._ray.get(handle)
        except self._ray.exceptions.RayTaskError as e:
            cause = getattr(e, "cause", None)
            if isinstance(cause, BaseException):
                raise cause from None
            raise

    def close(self) -> None:
        """Disconnects; a cluster this executor started is stopped, an existing one goes
        on."""
        if self._connected and self._ray.is_initialized():
            self._ray.shutdown()
        self._connected = False


def make_executor(name: str, *, workers: int | None = None, address: str | None = None) -> Executor:
    """The executor of a command line's ``--executor local|ray``, ``--workers`` and
    ``--address``."""
    if name == "local":
        if address is not None:
            raise FreshValueError("--address is for --executor ray")
        return LocalExecutor(workers or 1)
    if name == "ray":
        return RayExecutor(address, workers)
    raise FreshValueError(f"unknown executor {name!r}; expected local or ray")


# --------------------------------------------------------------------------- scheduler


@dataclass
class Task:
    """One unit of work: ``fn(*args)`` once the tasks named in ``deps`` are done.
    ``group`` is what a failure is reported under (the sequence); ``frames`` the
    progress it is worth; ``last`` marks the group's final task."""

    key: str
    group: str
    fn: Callable[..., Any]
    args: tuple[Any, ...]
    deps: tuple[str, ...] = ()
    frames: int = 0
    last: bool = False
    then: Callable[[], list[Task]] | None = None
    """Planned in the caller once this task is done: the tasks that follow it (a
    benchmark's run of a sequence once it is made)."""


def run_tasks(
    executor: Executor,
    tasks: Sequence[Task],
    *,
    progress: bool = True,
    desc: str = "job",
    groups: Iterable[str] = (),
) -> dict[str, Any]:
    """Runs ``tasks`` on ``executor``, each once its dependencies are done (a dependency
    on a task not in ``tasks`` counts as done: the work of an earlier run); returns
    each task's result by key. A failed task stops its group's later tasks, not the
    others'; at the end :class:`JobError` names every failed group. ``groups`` are the
    job's groups whose work was all done before (counted in the progress)."""
    keys = {t.key for t in tasks}
    if len(keys) != len(tasks):
        raise FreshValueError("run_tasks: task keys must be unique")
    before = list(groups)
    all_groups = list(dict.fromkeys([*before, *(t.group for t in tasks)]))
    done_groups = len(before)
    waiting = list(tasks)
    running: dict[Any, Task] = {}
    finished: set[str] = set()
    results: dict[str, Any] = {}
    failures: dict[str, str] = {}
    bar: Any = None
    total_frames = sum(t.frames for t in tasks)
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total_frames, desc=desc, unit="frame", dynamic_ncols=True)
        bar.set_postfix_str(f"{done_groups}/{len(all_groups)} sequences")

    def fail(group: str, what: str, e: Exception) -> None:
        failures[group] = f"{what}: {type(e).__name__}: {e}"
        if bar is not None:
            bar.write(f"failed: {group}: {failures[group]}")

    try:
        while waiting or running:
            ready = [t for t in waiting if all(d in finished or d not in keys for d in t.deps)]
            for t in ready:
                waiting.remove(t)
                running[executor.submit(t.fn, *t.args)] = t
            if not running:  # what waits depends on failed tasks
                break
            for handle in executor.wait(list(running)):
                t = running.pop(handle)
                try:
                    results[t.key] = executor.result(handle)
                except Exception as e:
                    fail(t.group, t.key.split("/", 1)[-1], e)
                    waiting = [w for w in waiting if w.group != t.group]
                    continue
                finished.add(t.key)
                if t.then is not None:
                    try:
                        more = t.then()
                    except Exception as e:
                        fail(t.group, "planning", e)
                        continue
                    if {m.key for m in more} & keys:
                        raise FreshValueError("run_tasks: task keys must be unique")
                    keys |= {m.key for m in more}
                    waiting += more
                    if bar is not None:
                        bar.total += sum(m.frames for m in more)
                    if not more:
                        done_groups += 1
                elif t.last:
                    done_groups += 1
                if bar is not None:
                    bar.update(t.frames)
                    bar.set_postfix_str(f"{done_groups}/{len(all_groups)} sequences")
    finally:
        if bar is not None:
            bar.close()
    if failures:
        raise JobError(failures, done_groups, len(all_groups))
    return results


# --------------------------------------------------------------------------- runs


@dataclass(frozen=True)
class RunJob:
    """One sequence's run, as :func:`fresh.runner.run_sequence` takes it, with the
    models named by folder (``None``: the shipped ones) so any worker can load them."""

    sequence: Path
    out: Path
    target: str
    methods: tuple[str, ...]
    options: Any  # fresh.pipeline.PipelineOptions
    models_dir: Path | None = None
    labels_override: Path | None = None
    labels_unit: str = "auto"
    max_frames: int | None = None
    check_landmarks: bool = True
    smooth: bool = False
    mc_dropout: str = "head"
    """Which MC twins (:data:`fresh.models.MC_DROPOUT_CHOICES`)."""
    adapted_dir: Path | None = None
    """The folder of adapted landmark models (``rgb-uda``, ``event-zeta``), if any."""


_MODELS: dict[tuple[Any, ...], Any] = {}


def _setup(job: RunJob) -> tuple[Any, Any, Any]:
    """The sequence, models and pipeline of ``job`` in this worker (models loaded once
    per worker, one ONNX Runtime thread each)."""
    from fresh.dataset import Sequence as FreshSequence
    from fresh.pipeline import Pipeline, PipelineModels
    from fresh.runner import target_symmetries

    seq = FreshSequence(
        job.sequence,
        labels_override=job.labels_override,
        labels_unit=job.labels_unit,  # type: ignore[arg-type]
    )
    mkey = (job.models_dir, job.target, job.mc_dropout, job.adapted_dir)
    models = _MODELS.get(mkey)
    if models is None:
        models = PipelineModels.load(
            job.models_dir,
            job.target,
            threads=1,
            mc_dropout=job.mc_dropout,
            adapted=job.adapted_dir,
        )
        _MODELS.clear()  # one target's models at a time per worker
        _MODELS[mkey] = models
    pipe = Pipeline(
        models,
        seq.labels.landmarks_3d,
        seq.labels.K,
        options=job.options,
        methods=job.methods,
        check_landmarks=job.check_landmarks,
        symmetries=target_symmetries(job.target),
        keep_track_log=job.smooth,
    )
    return seq, models, pipe


def _manifest(job: RunJob, seq: Any, models: Any, frames: int) -> dict[str, Any]:
    from fresh.runner import run_manifest

    return run_manifest(
        job.sequence,
        target=job.target,
        frames=frames,
        methods=job.methods,
        options=job.options,
        models=models,
        labels_override=job.labels_override,
        labels_unit=job.labels_unit,
        check_landmarks=job.check_landmarks,
        smooth=job.smooth,
    )


def _write_lines(path: Path, lines: Iterable[dict[str, Any]]) -> None:
    tmp = path.with_name(path.name + ".partial")
    with tmp.open("w") as f:
        for line in lines:
            f.write(json.dumps(line) + "\n")
    tmp.replace(path)


def _read_lines(path: Path) -> list[dict[str, Any]]:
    with path.open() as f:
        return [json.loads(line) for line in f if line.strip()]


def _detection_json(index: int, d: Any) -> dict[str, Any]:
    def det(x: Any) -> dict[str, Any] | None:
        return None if x is None else {"boxes": x.boxes.tolist(), "scores": x.scores.tolist()}

    g = d.gated
    return {
        "frame": index,
        "event": det(d.event),
        "rgb": det(d.rgb),
        "gated": {"bbox": [float(v) for v in g.bbox], "score": float(g.score), "source": g.source},
        "times_s": d.times_s,
    }


def _detection_from_json(line: dict[str, Any]) -> Any:
    import numpy as np

    from fresh.geometry import GatedBox
    from fresh.models import Detection as Found
    from fresh.pipeline import Detection

    def det(x: dict[str, Any] | None) -> Any:
        if x is None:
            return None
        boxes = np.asarray(x["boxes"], dtype=np.float64).reshape(-1, 4)
        return Found(boxes, np.asarray(x["scores"], dtype=np.float64))

    g = line["gated"]
    gated = GatedBox(np.asarray(g["bbox"], dtype=np.float64), float(g["score"]), g["source"])
    return Detection(det(line["event"]), det(line["rgb"]), gated, dict(line["times_s"]))


def _seconds(path: Path) -> float:
    """A stage's time, written beside its file (0 when a stop came between the two)."""
    try:
        return float(path.read_text())
    except (OSError, ValueError):
        return 0.0


def _parts(job: RunJob, key: str) -> Path:
    return job.out / f".parts-{key}"


def detect_task(job: RunJob, key: str, frames: int) -> dict[str, Any]:
    """Stage 1 of a run: detection and the box gate over ``frames`` frames, in order."""
    from fresh.pipeline import FrameInputs

    t0 = time.perf_counter()
    seq, _, pipe = _setup(job)
    parts = _parts(job, key)
    parts.mkdir(parents=True, exist_ok=True)
    lines = (
        _detection_json(i, pipe.detect(FrameInputs(seq.rgb(i), seq.event(i), index=i)))
        for i in range(frames)
    )
    _write_lines(parts / "detections.jsonl", lines)
    seconds = time.perf_counter() - t0
    (parts / "detections.seconds").write_text(f"{seconds}\n")
    return {"frames": frames, "seconds": seconds}


def estimate_task(job: RunJob, key: str, start: int, stop: int) -> dict[str, Any]:
    """Stage 2 of a run: the per-frame methods on frames ``start`` … ``stop - 1``."""
    from fresh.pipeline import FrameInputs

    t0 = time.perf_counter()
    seq, _, pipe = _setup(job)
    parts = _parts(job, key)
    dets = _read_lines(parts / "detections.jsonl")[start:stop]

    def lines() -> Iterable[dict[str, Any]]:
        for d in dets:
            i = int(d["frame"])
            recs = pipe.estimate(
                FrameInputs(seq.rgb(i), seq.event(i), index=i), _detection_from_json(d)
            )
            yield {"frame": i, "records": [r.to_json() for r in recs.values()]}

    path = parts / f"records-{start:08d}-{stop:08d}.jsonl"
    _write_lines(path, lines())
    seconds = time.perf_counter() - t0
    path.with_suffix(".seconds").write_text(f"{seconds}\n")
    return {"frames": stop - start, "seconds": seconds}


def finish_task(
    job: RunJob, key: str, frames: int, ranges: Sequence[tuple[int, int]], executor: str
) -> dict[str, Any]:
    """Stage 3 of a run: the tracked methods in frame order, then ``predictions.jsonl``
    and ``manifest.json``; the parts folder goes."""
    from fresh.pipeline import FrameRecord
    from fresh.runner import write_manifest, write_predictions

    t0 = time.perf_counter()
    seq, models, pipe = _setup(job)
    parts = _parts(job, key)
    seconds = [_seconds(parts / "detections.seconds")]

    def results() -> Iterable[dict[str, Any]]:
        for a, b in ranges:
            path = parts / f"records-{a:08d}-{b:08d}.jsonl"
            seconds.append(_seconds(path.with_suffix(".seconds")))
            for line in _read_lines(path):
                recs = {r["method"]: FrameRecord(**r) for r in line["records"]}
                yield pipe.track(recs)

    write_predictions(job.out, pipe, results(), smooth=job.smooth)
    manifest = _manifest(job, seq, models, frames)
    if manifest["job"] != key:
        raise FreshValueError(
            f"{job.sequence}: its labels or models changed while the job ran; run it again"
        )
    manifest.update(
        executor=executor,
        workers=1,
        ranges=[list(r) for r in ranges],
        wall_time_s=sum(seconds) + time.perf_counter() - t0,
    )
    write_manifest(job.out, manifest)
    shutil.rmtree(parts, ignore_errors=True)
    return {"frames": frames, "out": str(job.out)}


def plan_run(
    job: RunJob,
    *,
    range_frames: int = DEFAULT_RANGE_FRAMES,
    executor: str = "local",
    force: bool = False,
) -> list[Task]:
    """The tasks of one sequence's run, less what an earlier run of the same job left
    done (none when its run directory is complete; ``force`` redoes everything). An
    empty list: the run is done. Raises what the sequence's files or the models are
    missing, before any work."""
    from fresh.dataset import Sequence as FreshSequence
    from fresh.runner import checked_frames

    if range_frames < 1:
        raise FreshValueError(f"range_frames must be >= 1, got {range_frames}")
    group = job.sequence.name
    seq = FreshSequence(
        job.sequence,
        labels_override=job.labels_override,
        labels_unit=job.labels_unit,  # type: ignore[arg-type]
    )
    n = checked_frames(seq, job.max_frames)
    key = _manifest(job, seq, _model_paths(job), n)["job"]
    if not force and _finished(job.out) == key:
        return []
    ranges = [(a, min(a + range_frames, n)) for a in range(0, n, range_frames)]
    parts = _parts(job, key)
    if force:
        shutil.rmtree(parts, ignore_errors=True)
    for stale in job.out.glob(".parts-*") if job.out.is_dir() else ():
        if stale != parts:  # left by a run of other inputs or options
            shutil.rmtree(stale, ignore_errors=True)
    tasks = []
    det = f"{group}/detect"
    if not (parts / "detections.jsonl").is_file():
        tasks.append(Task(det, group, detect_task, (job, key, n)))
    est = []
    for a, b in ranges:
        k = f"{group}/estimate {a}-{b}"
        est.append(k)
        if not (parts / f"records-{a:08d}-{b:08d}.jsonl").is_file():
            tasks.append(Task(k, group, estimate_task, (job, key, a, b), (det,), frames=b - a))
    fin = (job, key, n, ranges, executor)
    tasks.append(Task(f"{group}/finish", group, finish_task, fin, tuple(est), last=True))
    return tasks


class _ModelPaths:
    """Stands in for :class:`fresh.pipeline.PipelineModels` in a manifest: the files of
    a job's models, without loading them."""

    def __init__(self, paths: dict[str, str | None]) -> None:
        self._paths = paths

    def describe(self) -> dict[str, str | None]:
        return dict(self._paths)


def _model_infos(models_dir: Path | None) -> list[Any]:
    from fresh import models as fm

    return fm.list_models(Path(models_dir)) if models_dir is not None else fm.list_default()


def check_models(
    models_dir: Path | None, target: str, mc_dropout: str = "head"
) -> dict[str, str | None]:
    """The model files of ``target`` in ``models_dir`` (``None``: the shipped ones) by
    role, as :class:`fresh.pipeline.PipelineModels` picks them
    (:func:`fresh.models.model_roles`), without loading them; raises naming the folder,
    the target and the roles it lacks."""
    from fresh.models import MODEL_ROLES, model_roles

    where = str(models_dir) if models_dir is not None else "the shipped models"
    roles = model_roles(_model_infos(models_dir), target, mc_dropout, where=where)
    return {r: (str(roles[r].path) if r in roles else None) for r in MODEL_ROLES}


def adapted_models(adapted_dir: Path, target: str) -> dict[str, str]:
    """The adapted landmark model files of ``target`` in ``adapted_dir`` by role
    (:data:`fresh.models.ADAPTED_ROLES`), as :meth:`fresh.pipeline.PipelineModels.
    with_adapted` picks them, without loading them; raises naming the folder and what
    it has when it has none for ``target``."""
    from fresh.models import adapted_roles, list_models

    roles = adapted_roles(list_models(Path(adapted_dir)), target, where=str(adapted_dir))
    return {r: str(info.path) for r, info in roles.items()}


def targets_with_models(models_dir: Path | None) -> list[str]:
    """The targets that ``models_dir`` (``None``: the shipped models) has an event
    detector and both landmark models for."""
    roles: dict[str, set[str]] = {}
    for info in _model_infos(models_dir):
        if info.path is None or (info.kind == "landmarks" and info.mc_dropout):
            continue
        if "adaptation" in info.extra:  # serves its adapted method only
            continue
        roles.setdefault(info.target, set()).add(f"{info.kind}_{info.channel}")
    want = {"detector_event", "landmarks_rgb", "landmarks_event"}
    return sorted(t for t, r in roles.items() if want <= r)


def check_job_models(job: RunJob) -> dict[str, str | None]:
    """The model files of ``job`` by role, as its pipeline loads them
    (:func:`check_models`, and :func:`adapted_models` of its ``adapted_dir``), without
    loading them; raises what is missing, an adapted method's model included."""
    from fresh.pipeline import check_adapted_models

    paths = check_models(job.models_dir, job.target, job.mc_dropout)
    if job.adapted_dir is not None:
        paths.update(adapted_models(job.adapted_dir, job.target))
    check_adapted_models(job.methods, paths)
    return paths


def _model_paths(job: RunJob) -> Any:
    return _ModelPaths(check_job_models(job))


def _finished(out: Path) -> str | None:
    """The ``job`` digest of a complete run directory, else ``None``."""
    m = out / "manifest.json"
    if not m.is_file() or not (out / "predictions.jsonl").is_file():
        return None
    try:
        return json.loads(m.read_text()).get("job")
    except (OSError, json.JSONDecodeError):
        return None


def eval_task(run_dir: Path, rho: float, sigma_deg: float) -> Any:
    """Scores one run directory (:func:`fresh.evaluation.evaluate_run`)."""
    from fresh.evaluation import evaluate_run, load_run

    manifest, records = load_run(run_dir)
    return evaluate_run(manifest, records, rho=rho, sigma_deg=sigma_deg)


def plan_eval(runs: Sequence[Path], *, rho: float, sigma_deg: float) -> list[Task]:
    """One scoring task per run directory (keys ``<run>/eval``, in order)."""
    return [
        Task(f"{r}/eval", Path(r).name, eval_task, (Path(r), rho, sigma_deg), last=True)
        for r in runs
    ]


# --------------------------------------------------------------------------- synthesis


@dataclass(frozen=True)
class SynthJob:
    """One ``fresh synth`` sequence: the target (a name or a target folder), the plan
    (:func:`fresh.synth.plan_test` or :func:`fresh.synth.plan_train` arguments) and the
    output root. Planned in the worker, so only these plain values travel."""

    out: Path
    target: str
    kind: str  # "test" or "train"
    plan: dict[str, Any] = field(default_factory=dict)
    mesh: dict[str, Any] | None = None
    """A user mesh instead of ``target``: :func:`fresh.synth.load_target`'s arguments."""

    def spec(self) -> Any:
        from fresh import synth

        target: Any = self.target
        if self.mesh is not None:
            target = synth.load_target(**self.mesh)
        if self.kind == "train":
            return synth.plan_train(target, **self.plan)
        return synth.plan_test(target, **self.plan)


def synth_task(job: SynthJob, progress: bool = False) -> dict[str, Any]:
    """Renders one sequence (unless it is made already) and stamps it as complete."""
    from fresh import synth

    spec = job.spec()
    if synth.is_made(job.out, spec):
        return {"name": spec.name, "kept": True}
    res = synth.make_sequence(job.out, spec, progress=progress)
    synth.mark_made(job.out, spec)
    p = res.periods
    return {
        "name": spec.name,
        "kept": False,
        "frames": spec.frames,
        "events": len(res.events),
        "harsh_lighting": p.harsh_lighting,
        "low_motion": p.low_motion,
    }


def plan_synth(jobs: Sequence[SynthJob], *, force: bool = False) -> tuple[list[Task], list[str]]:
    """The synthesis tasks of ``jobs`` that are not made yet (all with ``force``), and
    the names of the sequences kept from before."""
    from fresh import synth

    tasks: list[Task] = []
    kept: list[str] = []
    names: set[str] = set()
    for job in jobs:
        spec = job.spec()
        if (job.out, spec.name) in names:
            raise FreshValueError(f"two sequences of the job are both named {spec.name!r}")
        names.add((job.out, spec.name))  # type: ignore[arg-type]
        if not force and synth.is_made(job.out, spec):
            kept.append(spec.name)
            continue
        if force:
            synth.unmark_made(job.out, spec)
        tasks.append(
            Task(f"{spec.name}/synth", spec.name, synth_task, (job,), frames=spec.frames, last=True)
        )
    return tasks, kept
