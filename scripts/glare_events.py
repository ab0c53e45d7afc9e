#!/usr/bin/env python3
"""How much the lens's glare adds to the event stream of a test sequence.

    python scripts/glare_events.py [--target satty] [--trajectory 2] [--distance close]
        [--frames 60] [--seed 3]

Runs the plan twice: with ``events_see_lens`` (``fresh synth --events-see-lens``: the
event camera behind the lens, its glare veil and flare) and as ``fresh synth`` does by
default (the event camera sees the bare radiance), and counts, in the harsh-lighting
frames and in the others, the event-frame pixels with events away from the target (more
than 12 px from its silhouette) and near it.
"""

from __future__ import annotations

import argparse
import dataclasses

import cv2
import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--target", default="satty")
    ap.add_argument("--trajectory", type=int, default=2)
    ap.add_argument("--distance", default="close")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args()
    from fresh import synth

    spec = synth.plan_test(args.target, args.trajectory, args.distance, frames=args.frames,
                           seed=args.seed)  # fmt: skip
    lens = synth.run_sequence(dataclasses.replace(spec, events_see_lens=True), progress=False)
    bare = synth.run_sequence(spec, progress=False)
    harsh = lens.periods.mask("harsh_lighting", spec.frames)
    print(f"{spec.name}: {harsh.sum()} harsh-lighting frames of {spec.frames}; events "
          f"{len(lens.events):,} with the lens, {len(bare.events):,} without")  # fmt: skip
    for name, frames in (("harsh lighting", harsh), ("other frames", ~harsh)):
        off, near = [0, 0], [0, 0]
        for i in np.flatnonzero(frames):
            grown = cv2.dilate(lens.masks[i].astype(np.uint8), np.ones((25, 25), np.uint8)) > 0
            for k, res in enumerate((lens, bare)):
                active = res.event_frames[i] != 127
                off[k] += int((active & ~grown).sum())
                near[k] += int((active & grown).sum())
        print(f"{name}: event pixels away from the target {off[0]:,} with the lens, "
              f"{off[1]:,} without; near it {near[0]:,} and {near[1]:,}")  # fmt: skip


if __name__ == "__main__":
    main()
