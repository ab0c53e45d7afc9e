"""``fresh eval``: the paper's tables and figures from run directories."""

from __future__ import annotations

import argparse
from pathlib import Path

from fresh.commands import add_executor_arguments

NAME = "eval"
HELP = "score run directories: Table 1, Table 2 (Markdown, CSV, LaTeX), Kelvins, failures, figures"


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("runs", type=Path, nargs="+", help="run directories of `fresh run`")
    parser.add_argument("--out", type=Path, required=True, help="report folder to write")
    parser.add_argument("--rho", type=float, default=10.0, help="translation threshold (mm)")
    parser.add_argument("--sigma", type=float, default=10.0, help="rotation threshold (deg)")
    add_executor_arguments(parser, default_workers=1)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from fresh import jobs
    from fresh.evaluation import write_report

    tasks = jobs.plan_eval(args.runs, rho=args.rho, sigma_deg=args.sigma)
    with jobs.make_executor(args.executor, workers=args.workers, address=args.address) as ex:
        done = jobs.run_tasks(ex, tasks, progress=False, desc="fresh eval")
    paths = write_report([done[t.key] for t in tasks], args.out)
    print(paths["table2.md"].read_text())
    print(paths["table1.md"].read_text())
    print(f"fresh eval: wrote {len(paths)} files to {args.out}")
    return 0
