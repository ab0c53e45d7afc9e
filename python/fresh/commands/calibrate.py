"""``fresh calibrate``: checkerboard calibration of both sensors and the event → RGB warp.

``fresh calibrate --rgb DIR --event DIR --out calibration.json [--board 11x6]
[--square-size 30] [--pair N] [--model scale_translation|affine]`` reads the board views
of each sensor (images sorted by name; ``--event`` may instead be an event recording
with ``--event-size WxH``, ``--window-us`` and ``--t0-us``: one view per window of the
flickering board) and writes one JSON calibration (``docs/calibration.md``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import numpy.typing as npt

NAME = "calibrate"
HELP = "calibrate the RGB and event cameras on a checkerboard and fit the event → RGB warp"

_IMAGE_EXT = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH, got {text!r}") from None
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive size, got {text!r}")
    return w, h


def register(parser: argparse.ArgumentParser) -> None:
    """Adds the ``fresh calibrate`` arguments to ``parser``."""
    parser.add_argument("--rgb", type=Path, required=True, metavar="DIR", help="RGB board views")
    parser.add_argument(
        "--event",
        type=Path,
        required=True,
        metavar="DIR|FILE",
        help="event-frame board views, or an event recording of the flickering board",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="FILE", help="JSON output")
    parser.add_argument("--board", type=_size, default=(11, 6), help="inner corners (default 11x6)")
    parser.add_argument("--square-size", type=float, default=1.0, help="square side (e.g. mm)")
    parser.add_argument("--pair", type=int, default=None, help="view pair fitting the warp")
    parser.add_argument(
        "--model", choices=["scale_translation", "affine"], default="scale_translation"
    )
    parser.add_argument("--event-size", type=_size, default=None, help="event sensor WxH")
    parser.add_argument("--window-us", type=int, default=33_333, help="flicker window (µs)")
    parser.add_argument("--t0-us", type=int, default=0, help="start of window 0 (µs)")
    parser.set_defaults(func=_run)


def _images(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in _IMAGE_EXT)


def _read(path: Path, flag: int) -> npt.NDArray[np.uint8]:
    import cv2

    img = cv2.imread(str(path), flag)
    if img is None:
        raise SystemExit(f"fresh calibrate: cannot read the image {path}")
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return np.asarray(img, dtype=np.uint8)


def _run(args: argparse.Namespace) -> int:
    import cv2

    from fresh import calibration as calib
    from fresh import events as fev

    rgb = [_read(p, cv2.IMREAD_COLOR) for p in _images(args.rgb)]
    if args.event.is_dir():
        ev = [_read(p, cv2.IMREAD_GRAYSCALE) for p in _images(args.event)]
    else:
        rec = fev.read(args.event)
        w, h = args.event_size or (rec.width, rec.height)
        if w is None or h is None:
            raise SystemExit(f"{args.event} does not declare its sensor size: pass --event-size")
        ev = [
            calib.event_frame_from_events(
                rec.events, w, h, args.t0_us + i * args.window_us, args.window_us
            )
            for i in range(len(rgb))
        ]
    cal = calib.calibrate(
        rgb,
        ev,
        board=tuple(args.board),
        square_size=args.square_size,
        pair_index=args.pair,
        model=args.model,
    )
    cal.save(args.out)
    print(
        f"RGB rms {cal.rgb.rms_px:.3f} px ({cal.rgb.views} views), event rms {cal.event.rms_px:.3f} px "
        f"({cal.event.views} views), warp rms {cal.warp_rms_px:.3f} px -> {args.out}"
    )
    return 0
