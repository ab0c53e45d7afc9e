"""``fresh synth``: synthetic FRESH-layout sequences with harsh lighting and low motion.

``fresh synth --out DIR [--target satty|cassini|soho|all|TARGET_DIR] [--kind test|train]
[--trajectory 1|2|3|4|all] [--distance close|far|all] [--lighting sun|routine]
[--events-see-lens] [--exposure-time-us US] [--event-step-px PX]
[--motion routine|tumble|random] [--frames N] [--substeps S] [--seed S] [--no-progress]``
writes one folder per sequence (see :mod:`fresh.synth`).
``--mesh FILE --landmarks FILE [--labels LABELS.json] [--name NAME] [--scale-to-mm S]
[--material M]`` renders a user mesh (STL, OBJ, PLY) instead of ``--target``; with
``--labels`` the label file's landmarks and CAD wireframe become the target's.
The defaults (one 60-frame Satty test sequence, trajectory 1, far) run in about a
minute.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fresh.commands import add_executor_arguments

# The choices, without importing fresh.synth (and the native module) at parse time.
MOTIONS = ("routine", "tumble", "random")

NAME = "synth"
HELP = "render synthetic FRESH sequences (RGB, events, labels, periods)"


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v


def register(parser: argparse.ArgumentParser) -> None:
    """Adds the ``fresh synth`` arguments to ``parser``."""
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    parser.add_argument(
        "--target",
        default="satty",
        metavar="NAME|DIR",
        help="satty, cassini, soho (the FRESH objects, default satty), all three, the "
        "procedural fixtures proc-satty|proc-cassini|proc-soho, or a target folder "
        "(target.json + mesh; docs/targets.md)",
    )
    parser.add_argument(
        "--kind",
        choices=["test", "train"],
        default="test",
        help="test trajectories or the training routine (default test)",
    )
    parser.add_argument(
        "--trajectory",
        choices=["1", "2", "3", "4", "all"],
        default="1",
        help="test trajectory (default 1; 2 overlaps glare and low motion)",
    )
    parser.add_argument(
        "--distance", choices=["close", "far", "all"], default="far", help="default far"
    )
    parser.add_argument(
        "--lighting",
        choices=["sun", "routine"],
        default=None,
        help="test: sun (default; glare, flare, bloom) or routine (the training routine's "
        "diffuse light, no camera effects: no harsh lighting)",
    )
    parser.add_argument(
        "--events-see-lens",
        action="store_true",
        help="test: the event camera sees the lens's glare veil and flare too (off by "
        "default: the shipped models were trained and measured without it)",
    )
    parser.add_argument(
        "--exposure-time-us",
        type=int,
        default=0,
        metavar="US",
        help="test: the RGB camera's exposure time, µs: frames average renders over it, "
        "centred on the frame (motion blur; default 0: an instant). --motion random draws "
        "one per training segment",
    )
    parser.add_argument(
        "--event-step-px",
        type=float,
        default=0.0,
        metavar="PX",
        help="adaptive renders for the event simulator: extra renders wherever the target "
        "moves more than PX pixels between planned steps (as ESIM samples; default 0: off)",
    )
    parser.add_argument(
        "--motion",
        choices=list(MOTIONS),
        default=None,
        help="train: routine (default; the paper's x-step, y-turn routine), tumble "
        "(2-s segments of random orientations, axes and speeds, sun-lit, no camera effects) "
        "or random (tumble plus domain randomisation: materials, light, exposure, "
        "distance over the class's range, the target anywhere in the image)",
    )
    parser.add_argument(
        "--frames",
        type=_positive,
        default=None,
        metavar="N",
        help="frames per sequence (default 60 for test, all 6480 for the routine, 3600 for tumble, "
        "1800 for random)",
    )
    parser.add_argument(
        "--substeps",
        type=_positive,
        default=2,
        metavar="S",
        help="renders per RGB frame for the event simulator (test; default 2)",
    )
    user = parser.add_argument_group("user target (instead of --target)")
    user.add_argument("--mesh", type=Path, metavar="FILE", help="target mesh: STL, OBJ or PLY")
    user.add_argument(
        "--landmarks",
        type=Path,
        metavar="FILE",
        help="landmarks (N >= 4, mesh units): .npy, .json or .csv (optional with --labels)",
    )
    user.add_argument(
        "--labels",
        type=Path,
        metavar="FILE",
        help="FRESH label file whose landmarks_3d and wireframe become the target's",
    )
    user.add_argument("--name", metavar="NAME", help="target name (default: the mesh's stem)")
    user.add_argument(
        "--scale-to-mm",
        type=float,
        default=1.0,
        metavar="S",
        help="millimetres per mesh unit (default 1; 1000 for metres)",
    )
    user.add_argument(
        "--material",
        choices=["plastic", "chrome", "solar_panel", "gold"],
        default=None,
        help="material of the whole mesh (default plastic)",
    )
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="RNG seed (default 0)")
    parser.add_argument(
        "--force",
        action="store_true",
        help="make every sequence again (default: a sequence made before from the same "
        "plan, target and generator is kept)",
    )
    add_executor_arguments(parser, default_workers=1)
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from fresh import jobs
    from fresh.exceptions import FreshValueError

    mesh = None
    target_names: list[str]
    if args.mesh is not None:
        if args.landmarks is None and args.labels is None:
            raise FreshValueError("--mesh needs --landmarks or --labels")
        mesh = {
            "mesh_path": args.mesh,
            "landmarks": args.landmarks,
            "name": args.name,
            "scale_to_mm": args.scale_to_mm,
            "labels": args.labels,
            "material": args.material,
        }
        target_names = [args.name or args.mesh.stem]
    elif args.landmarks is not None or args.labels is not None or args.name is not None:
        raise FreshValueError("--landmarks, --labels and --name need --mesh")
    else:
        from fresh.targets import BUILTIN

        target_names = list(BUILTIN) if args.target == "all" else [args.target]
    distances = ["close", "far"] if args.distance == "all" else [args.distance]
    trajectories = [1, 2, 3, 4] if args.trajectory == "all" else [int(args.trajectory)]
    if args.kind == "train" and args.lighting is not None:
        raise FreshValueError("--lighting is for --kind test (the training routine has its own)")
    if args.kind == "train" and args.events_see_lens:
        raise FreshValueError("--events-see-lens is for --kind test (training sets have no glare)")
    if args.kind == "test" and args.motion is not None:
        raise FreshValueError("--motion is for --kind train (test trajectories have their own)")
    todo: list[jobs.SynthJob] = []
    for target in target_names:
        for distance in distances:
            if args.kind == "train":
                plan = {
                    "distance": distance,
                    "frames": args.frames,
                    "seed": args.seed,
                    "motion": args.motion or "routine",
                }
                if args.exposure_time_us:
                    raise FreshValueError(
                        "--exposure-time-us is for --kind test (--motion random draws one "
                        "per training segment)"
                    )
                if args.event_step_px:
                    plan["event_step_px"] = args.event_step_px
                todo.append(jobs.SynthJob(args.out, target, "train", plan, mesh))
                continue
            for traj in trajectories:
                plan = {
                    "trajectory": traj,
                    "distance": distance,
                    "frames": args.frames or 60,
                    "substeps": args.substeps,
                    "seed": args.seed,
                    "lighting": args.lighting or "sun",
                }
                if args.events_see_lens:
                    plan["events_see_lens"] = True
                if args.exposure_time_us:
                    plan["exposure_time_us"] = args.exposure_time_us
                if args.event_step_px:
                    plan["event_step_px"] = args.event_step_px
                todo.append(jobs.SynthJob(args.out, target, "test", plan, mesh))
    tasks, kept = jobs.plan_synth(todo, force=args.force)
    for name in kept:
        print(f"{args.out / name}: kept (made before from the same plan; --force makes it again)")
    if not tasks:
        return 0
    if args.executor == "local" and (args.workers or 1) == 1 and len(tasks) == 1:
        # one sequence here: rendered in this process, with its own progress bar
        results = {t.key: jobs.synth_task(t.args[0], progress=not args.no_progress) for t in tasks}
    else:
        with jobs.make_executor(args.executor, workers=args.workers, address=args.address) as ex:
            results = jobs.run_tasks(
                ex, tasks, progress=not args.no_progress, desc="fresh synth", groups=kept
            )
    for t in tasks:
        r = results[t.key]
        print(
            f"{args.out / r['name']}: {r['frames']} frames, {r['events']} events, "
            f"harsh_lighting {r['harsh_lighting']}, low_motion {r['low_motion']}"
        )
    return 0
