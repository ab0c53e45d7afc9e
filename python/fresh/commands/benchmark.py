"""``fresh benchmark``: the paper's benchmark in one command.

Makes (or reads) the test sequences of each target (trajectories 1–4 at the close and
far distances: 8 per target, the paper's 24 for Satty, Cassini and SOHO), runs every
method on each and writes Tables 1 and 2 with a row per sequence and the averages, and
one figure per sequence. Every step is a task of one job (:mod:`fresh.jobs`): a
sequence's run starts as soon as it is made, the job runs on this machine's processes
or on a Ray cluster (``--executor ray``), and a rerun keeps what is done.

``OUT/data/<target>-<trajectory>-<distance>``  the sequences (``--data`` elsewhere)
``OUT/runs/<sequence>``                        the run directories of ``fresh run``
``OUT/report``                                 the tables and figures of ``fresh eval``
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fresh.commands import add_executor_arguments
from fresh.commands.run import add_adapted_argument, add_method_arguments

NAME = "benchmark"
HELP = "the paper's benchmark: make the test sequences, run every method, write Tables 1 and 2"


def _list(text: str) -> list[str]:
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise argparse.ArgumentTypeError(f"expected a comma-separated list, got {text!r}")
    return items


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, help="benchmark folder to write")
    parser.add_argument(
        "--targets",
        type=_list,
        help="comma-separated targets (names or target folders; default: every target "
        "with models, shipped or in --models)",
    )
    parser.add_argument(
        "--trajectories", type=_list, default=["1", "2", "3", "4"], help="default 1,2,3,4"
    )
    parser.add_argument(
        "--distances", type=_list, default=["close", "far"], help="default close,far"
    )
    parser.add_argument("--frames", type=int, default=60, help="frames per sequence (default 60)")
    parser.add_argument("--data-seed", type=int, default=0, help="seed of the sequences")
    parser.add_argument(
        "--data", type=Path, help="folder of the sequences (default OUT/data), made there"
    )
    parser.add_argument("--models", type=Path, help="folder of models with an index.json")
    add_adapted_argument(parser)
    add_method_arguments(parser)
    parser.add_argument(
        "--range-frames", type=int, default=None, metavar="N", help="frames per run task"
    )
    parser.add_argument("--force", action="store_true", help="make and run everything again")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_executor_arguments(parser, default_workers=None)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from fresh import jobs
    from fresh.commands.run import mc_dropout_from_args, methods_from_args, options_from_args
    from fresh.evaluation import write_report
    from fresh.exceptions import FreshValueError
    from fresh.runner import default_workers

    for t in args.trajectories:
        if t not in ("1", "2", "3", "4"):
            raise FreshValueError(f"--trajectories: {t!r} is not a trajectory (1, 2, 3 or 4)")
    for d in args.distances:
        if d not in ("close", "far"):
            raise FreshValueError(f"--distances: {d!r} is not close or far")
    if args.frames < 1:
        raise FreshValueError(f"--frames must be >= 1, got {args.frames}")
    targets = args.targets or jobs.targets_with_models(args.models)
    if not targets:
        raise FreshValueError(f"{args.models or 'the shipped models'}: no target has models")
    methods = {t: methods_from_args(args, t) for t in targets}
    options = options_from_args(args)
    data = args.data or args.out / "data"
    range_frames = args.range_frames or jobs.DEFAULT_RANGE_FRAMES
    workers = args.workers or (default_workers() if args.executor == "local" else None)

    def run_job(name: str, target: str) -> jobs.RunJob:
        return jobs.RunJob(
            sequence=data / name,
            out=args.out / "runs" / name,
            target=target,
            methods=methods[target],
            options=options,
            models_dir=args.models,
            smooth=args.smooth,
            mc_dropout=mc_dropout_from_args(args),
            adapted_dir=args.models_adapted,
        )

    synth_jobs = []
    for target in targets:
        # before any work: every target has models (the adapted methods' included)
        jobs.check_job_models(run_job(str(target), target))
        for d in args.distances:
            for t in args.trajectories:
                spec = {"trajectory": int(t), "distance": d, "frames": args.frames}
                spec["seed"] = args.data_seed
                synth_jobs.append(jobs.SynthJob(data, target, "test", spec))

    synth_tasks, kept = jobs.plan_synth(synth_jobs, force=args.force)
    by_name = {t.group: t for t in synth_tasks}
    tasks: list[jobs.Task] = []
    done: list[str] = []
    run_dirs = []
    for sj in synth_jobs:
        name = sj.spec().name
        rj = run_job(name, sj.target)
        run_dirs.append(rj.out)

        def plan(rj: jobs.RunJob = rj) -> list[jobs.Task]:
            return jobs.plan_run(
                rj, range_frames=range_frames, executor=args.executor, force=args.force
            )

        if name in by_name:
            st = by_name[name]
            st.last, st.then = False, plan
            tasks.append(st)
        else:
            planned = plan()
            tasks += planned
            if not planned:
                done.append(name)
    with jobs.make_executor(args.executor, workers=workers, address=args.address) as ex:
        if tasks:
            jobs.run_tasks(ex, tasks, progress=not args.quiet, desc="fresh benchmark", groups=done)
        ev = jobs.plan_eval(run_dirs, rho=10.0, sigma_deg=10.0)
        scored = jobs.run_tasks(ex, ev, progress=False)
    every = list(dict.fromkeys(m for t in targets for m in methods[t]))
    paths = write_report([scored[t.key] for t in ev], args.out / "report", every)
    print(paths["table2.md"].read_text())
    print(paths["table1.md"].read_text())
    print(
        f"fresh benchmark: {len(run_dirs)} sequences of {', '.join(map(str, targets))}; "
        f"{len(kept)} made before, {len(done)} run before; report in {args.out / 'report'}"
    )
    return 0
