"""``fresh dataset``: check and describe FRESH sequences and label files.

``fresh dataset check PATH [--labels-only] [--size WxH] [--kp-tol PX] [--bbox-tol PX]
[--override FILE] [--max-problems N]`` prints each problem with its frame, then a summary; exit code 0 if
the sequence (or label file) is valid, 1 if not. ``fresh dataset info PATH`` prints the
frame and landmark counts, the camera distance range and the periods.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

NAME = "dataset"
HELP = "check or describe a FRESH sequence folder or label file"


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = text.lower().split("x")
        size = (int(w), int(h))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH (e.g. 800x720), got {text!r}") from None
    if size[0] <= 0 or size[1] <= 0:
        raise argparse.ArgumentTypeError(f"size must be positive, got {text!r}")
    return size


def register(parser: argparse.ArgumentParser) -> None:
    """Adds the ``check`` and ``info`` sub-commands to ``parser``."""
    sub = parser.add_subparsers(dest="dataset_command", metavar="ACTION", required=True)

    c = sub.add_parser(
        "check",
        help="validate a sequence folder or a label file",
        description="Validate a FRESH sequence folder or label file (exit 0 if valid, 1 if not).",
    )
    c.add_argument("path", type=Path, help="sequence folder, or a test.json/train.json")
    c.add_argument(
        "--labels-only",
        action="store_true",
        help="skip the image checks (implied when PATH is a label file)",
    )
    c.add_argument(
        "--size",
        type=_size,
        default=(800, 720),
        metavar="WxH",
        help="declared image size in pixels (default 800x720)",
    )
    c.add_argument(
        "--kp-tol",
        type=float,
        default=0.01,
        metavar="PX",
        help="keypoint-to-projection tolerance in pixels (default 0.01)",
    )
    c.add_argument(
        "--bbox-tol",
        type=float,
        default=1.0,
        metavar="PX",
        help="bbox-to-10%%-rule tolerance in pixels (default 1)",
    )
    c.add_argument(
        "--override",
        type=Path,
        metavar="FILE",
        help="label file to use instead of the sequence's own test.json",
    )
    c.add_argument(
        "--max-problems",
        type=int,
        default=100,
        metavar="N",
        help="print at most N problems (0: all; default 100); the summary counts all",
    )
    c.set_defaults(func=_check)

    i = sub.add_parser(
        "info",
        help="describe a sequence folder or a label file",
        description="Frames, landmarks, camera distance range and periods of a sequence.",
    )
    i.add_argument("path", type=Path, help="sequence folder, or a test.json/train.json")
    i.add_argument("--override", type=Path, metavar="FILE", help="label file to use instead")
    i.set_defaults(func=_info)


def _check(args: argparse.Namespace) -> int:
    from fresh.dataset import check

    report = check(
        args.path,
        labels_only=args.labels_only,
        image_size=args.size,
        kp_tol=args.kp_tol,
        bbox_tol=args.bbox_tol,
        labels_override=args.override,
    )
    shown = report.problems if args.max_problems <= 0 else report.problems[: args.max_problems]
    for problem in shown:
        print(problem)
    if len(shown) < len(report.problems):
        print(f"... {len(report.problems) - len(shown)} more problem(s) not shown")
    print(report.summary())
    return 0 if report.ok else 1


def _ranges(ranges: list[tuple[int, int]]) -> str:
    return ", ".join(f"[{a}, {b}]" for a, b in ranges) or "none"


def _info(args: argparse.Namespace) -> int:
    from fresh.dataset import Periods, Sequence, read_labels, read_periods

    path: Path = args.path
    if path.is_dir():
        seq = Sequence(path, labels_override=args.override)
        labels = seq.labels
        periods = seq.periods
        where = f"{path} (labels: {seq.labels_path})"
    else:
        labels = read_labels(args.override or path)
        pp = path.parent / "periods.json"
        periods = read_periods(pp) if pp.is_file() else Periods()
        where = str(path)
    f = labels.num_frames
    print(where)
    print(f"  frames: {f}")
    print(f"  landmarks: {labels.num_landmarks}")
    print(
        f"  wireframe: {len(labels.wireframe_points)} points, {len(labels.wireframe_faces)} faces"
    )
    K = labels.K
    print(f"  K: fx={K[0, 0]:.6g} fy={K[1, 1]:.6g} cx={K[0, 2]:.6g} cy={K[1, 2]:.6g}")
    if f:
        d = np.linalg.norm(labels.translation, axis=1)
        tz = labels.translation[:, 2]
        print(f"  distance |t|: {d.min():.1f} to {d.max():.1f} mm (mean {d.mean():.1f})")
        print(f"  depth t_z: {tz.min():.1f} to {tz.max():.1f} mm")
    print(f"  harsh lighting: {_ranges(periods.harsh_lighting)}")
    print(f"  low motion: {_ranges(periods.low_motion)}")
    print(f"  Ψ frames: {int(periods.psi_mask(f).sum())} of {f}")
    if path.is_dir():
        print(f"  timestamps.txt: {'yes' if seq.timestamps_path.is_file() else 'no'}")
        print(f"  events/events.txt: {'yes' if seq.events_path is not None else 'no'}")
    return 0
