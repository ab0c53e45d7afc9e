"""Sub-commands of the ``fresh`` command line, one module each.

Each module defines ``NAME`` (the sub-command), ``HELP`` (one line) and
``register(parser)`` which adds its arguments and sets ``func`` to the function that
runs it and returns the exit code. :mod:`fresh.cli` imports them by the names below.
"""

from __future__ import annotations

import argparse

MODULES = [
    "adapt",
    "bench",
    "benchmark",
    "calibrate",
    "dataset",
    "demo",
    "eval",
    "run",
    "synth",
    "train",
]


def add_executor_arguments(
    parser: argparse.ArgumentParser, *, default_workers: int | None, workers: bool = True
) -> None:
    """``--executor local|ray``, ``--address`` and ``--workers``, the same for every
    command that runs a job over many sequences (:mod:`fresh.jobs`)."""
    g = parser.add_argument_group(
        "executor", "where the work runs: this machine, or a Ray cluster (fresh[ray])"
    )
    g.add_argument(
        "--executor",
        choices=["local", "ray"],
        default="local",
        help="local (default): this machine's processes; ray: a Ray cluster, one started "
        "on this machine for the job unless --address (or RAY_ADDRESS) names one",
    )
    g.add_argument(
        "--address",
        help="an existing Ray cluster's address (auto, host:6379, ray://host:10001)",
    )
    if not workers:  # the command has its own --workers
        return
    dflt = "the usable cores" if default_workers is None else str(default_workers)
    g.add_argument(
        "--workers",
        type=int,
        help=f"processes in parallel (local, default {dflt}), or the CPUs of the Ray "
        "cluster started for the job",
    )
