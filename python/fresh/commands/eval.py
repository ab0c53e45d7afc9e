"""``fresh eval``: the paper's tables and figures from run directories."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "eval"
HELP = "score run directories: Table 1, Table 2 (Markdown, CSV, LaTeX), Kelvins, failures, figures"


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("runs", type=Path, nargs="+", help="run directories of `fresh run`")
    parser.add_argument("--out", type=Path, required=True, help="report folder to write")
    parser.add_argument("--rho", type=float, default=10.0, help="translation threshold (mm)")
    parser.add_argument("--sigma", type=float, default=10.0, help="rotation threshold (deg)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from fresh.evaluation import evaluate_run, load_run, write_report

    results = []
    for r in args.runs:
        manifest, records = load_run(r)
        results.append(evaluate_run(manifest, records, rho=args.rho, sigma_deg=args.sigma))
    paths = write_report(results, args.out)
    print(paths["table2.md"].read_text())
    print(paths["table1.md"].read_text())
    print(f"fresh eval: wrote {len(paths)} files to {args.out}")
    return 0
