"""Training-step throughput of fresh's landmark net: float32 against bfloat16 autocast.

    python benches/compare_train_step.py [--threads 1] [--steps 6] [--sizes 128,256]

Times one training step (forward, float32 loss, backward, AdamW) of the heatmap net of
``fresh train landmarks`` (widths 16-32-48-64-96, 11 landmarks, batch 16) on random crops,
in three set-ups: float32 in PyTorch's default (contiguous) layout, the peer; float32
channels-last; and bfloat16 autocast channels-last, what ``--precision bf16`` runs. Prints
steps/s (best of three rounds) and the ratio to the float32 peer. Needs the training
environment (PyTorch). The data pipeline is not timed: ``fresh train``'s log reports the
end-to-end it/s.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "python"))

import torch

from fresh.train.nets import HeatmapNet

MODES = {
    "fp32 (peer)": (False, False),
    "fp32 channels-last": (False, True),
    "bf16 channels-last": (True, True),
}


def steps_per_s(size: int, bf16: bool, channels_last: bool, steps: int) -> float:
    torch.manual_seed(0)
    net = HeatmapNet(11, (16, 32, 48, 64, 96), 0.1, "stem")
    x = torch.rand(16, 3, size, size)
    if channels_last:
        net = net.to(memory_format=torch.channels_last)
        x = x.contiguous(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(net.parameters(), 1e-3)

    def step() -> None:
        with torch.autocast("cpu", torch.bfloat16, enabled=bf16):
            y = net(x).float()
        loss = y.square().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    step()
    step()
    best = 0.0
    for _ in range(3):
        t = time.perf_counter()
        for _ in range(steps):
            step()
        best = max(best, steps / (time.perf_counter() - t))
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--steps", type=int, default=6, help="steps per timed round")
    ap.add_argument("--sizes", default="128,256", help="crop sizes, comma-separated")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} thread(s), batch 16")
    print(f"{'size':>5} {'set-up':<20} {'steps/s':>8} {'ratio':>6}")
    for size in (int(s) for s in args.sizes.split(",")):
        peer = None
        for name, (bf16, cl) in MODES.items():
            r = steps_per_s(size, bf16, cl, args.steps)
            peer = peer or r
            print(f"{size:>5} {name:<20} {r:>8.2f} {r / peer:>5.2f}x", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
