"""The training loop: curriculum stages, checkpoints with resume, validation curves.

One command trains one model (``fresh train landmarks`` / ``fresh train detector``);
the same command runs on a GPU (``--device auto`` picks CUDA when present). A run
writes into its output folder::

    last.pt            the latest checkpoint (resumed from with --resume)
    best.pt            the checkpoint at the best validation so far (validation_score)
    stage<k>.pt        the checkpoint at the end of curriculum stage k
    log.jsonl          one JSON object per logged step and per validation
    curves.csv         step, stage, size, loss, validation metrics
    curves.png         the validation curves (matplotlib)
    config.json        the run's configuration

Reproducible from its seed: Python, NumPy and PyTorch are seeded, the batches are drawn
by a seeded generator and each sample's augmentation is drawn from (seed, epoch, index).
On a CPU the run is bit-reproducible only with the same thread count.

``precision="bf16"`` runs the forward and backward passes under bfloat16 autocast (weights,
optimiser state, losses and validation stay float32): on a CPU with AMX or AVX-512 BF16
and on recent GPUs it is about twice as fast; on other CPUs it is emulated and slower
(0.35-0.5x float32, measured), and the run warns. ``precision="auto"`` picks bf16 where
the device runs it natively and fp32 elsewhere; the run's config records what it picked.
The model and its inputs are kept channels-last, the layout oneDNN and cuDNN run fastest.
"""

from __future__ import annotations

import json
import math
import random
import time
import warnings
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from fresh.exceptions import FreshValueError
from fresh.geometry import iou as box_iou
from fresh.models import (
    Refine,
    crop_transform,
    decode_heatmaps,
    invert_affine,
    letterbox_transform,
    transform_points,
)
from fresh.train.data import DetectorSamples, FrameCache, LandmarkSamples, find_sequences
from fresh.train.distributed import (
    World,
    check_processes,
    process_group,
    rank_device,
    spawn,
    torchrun_world,
)
from fresh.train.nets import (
    CenterNet,
    DetectorExport,
    HeatmapNet,
    SpatialSoftmax,
    count_parameters,
)
from fresh.train.onnx_init import calibrate_batchnorm, init_from_onnx

RECIPE = "fresh-train-1"
CALIBRATION_BATCHES = 4  # batches that set the BatchNorm statistics of an ONNX --init


@dataclass
class Stage:
    """One curriculum stage: crop/input ``size``, heatmap ``sigma`` (cells), ``steps``."""

    size: int
    sigma: float
    steps: int
    lr: float = 2e-3


@dataclass
class TrainConfig:
    kind: str  # "landmarks" or "detector"
    channel: str
    target: str
    data: list[str]
    val: list[str]
    out: str
    stages: list[Stage]
    batch: int = 16
    seed: int = 0
    device: str = "auto"
    threads: int = 1
    dropout: float = 0.1
    dropout_where: str = "encoder"
    loss: str = "dist"  # "dist" (spatial-softmax cross-entropy + soft-argmax L1) or "mse"
    widths: list[int] = field(default_factory=lambda: [12, 24, 32, 48, 64])
    ckpt_every: int = 200
    val_every: int = 250
    val_frames: int = 60
    cache_gb: float = 8.0  # decoded training frames kept in memory (FrameCache)
    precision: str = "fp32"  # "fp32", "bf16" (autocast of the passes) or "auto" (see above)
    heatmap_stride: int = 4  # landmarks: 4 or 2 (input pixels per heatmap cell)
    antialias: bool = False  # low-pass inputs that shrink the image (fresh.models.warp_crop)
    init: str | None = None  # a checkpoint or exported .onnx whose matching weights start the run
    ema: float = 0.0  # decay of a moving average of the weights, per step (0: off); see train()
    nproc: int = 1  # data-parallel processes, each with `batch` samples a step; see train()
    log_every: int = 25
    recipe: str = RECIPE

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> TrainConfig:
        d = dict(d)
        d["stages"] = [Stage(**s) for s in d["stages"]]
        d.setdefault("loss", "mse")  # runs from before the option trained with MSE
        d.setdefault("ema", 0.0)
        return cls(**d)


def parse_stages(text: str) -> list[Stage]:
    """``"128:2.5:3000,256:2:2000"`` → stages (size:sigma:steps[:lr])."""
    out = []
    for part in text.split(","):
        f = part.split(":")
        if len(f) not in (3, 4):
            raise ValueError(f"stage {part!r}: expected size:sigma:steps[:lr]")
        out.append(Stage(int(f[0]), float(f[1]), int(f[2]), float(f[3]) if len(f) == 4 else 2e-3))
    return out


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


PRECISIONS = ("fp32", "bf16", "auto")


def native_bf16(device: torch.device) -> bool:
    """Whether ``device`` runs bfloat16 convolutions natively: a CUDA device with bf16
    support, or a CPU with AMX or AVX-512 BF16 (elsewhere oneDNN emulates bfloat16)."""
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if device.type != "cpu":
        return False
    for probe in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"):
        f = getattr(torch.cpu, probe, None)
        try:
            if f is not None and f():
                return True
        except RuntimeError:  # a probe this build cannot run
            continue
    return False


def check_precision(precision: str, device: torch.device) -> None:
    """Refuses a precision the device cannot run, before any data is read."""
    if precision not in PRECISIONS:
        raise FreshValueError(
            f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}"
        )
    if precision == "bf16" and device.type == "cuda" and not torch.cuda.is_bf16_supported():
        raise FreshValueError(f"precision bf16: {device} does not support bfloat16; use fp32")


def resolve_precision(precision: str, device: torch.device) -> tuple[str, str | None]:
    """(the precision to run, a warning or None): ``auto`` becomes bf16 where
    :func:`native_bf16` holds and fp32 elsewhere; bf16 asked for on a CPU that emulates
    it runs, with a warning that it is slower than fp32 there."""
    check_precision(precision, device)
    if precision == "auto":
        return ("bf16" if native_bf16(device) else "fp32"), None
    if precision == "bf16" and device.type == "cpu" and not native_bf16(device):
        return "bf16", (
            "precision bf16: this CPU has neither AMX nor AVX-512 BF16, so bfloat16 is "
            "emulated, at about half the speed of fp32; --precision auto picks fp32 here"
        )
    return precision, None


def lineage_of(ck: dict[str, Any]) -> list[dict[str, Any]]:
    """The runs that a run started from checkpoint ``ck`` (``--init``) descends from,
    oldest first: ``ck``'s own lineage, then ``ck``'s run (its output folder's name, data
    folders' names, stages as ``[size, sigma, steps, lr]``, seed, antialias, precision and
    the steps it had trained), so that an exported fine-tune says what it was trained on
    before."""
    c = ck.get("config") or {}
    own = {
        "run": Path(str(c.get("out", ""))).name,
        "data": [Path(str(d)).name for d in c.get("data", [])],
        "stages": [[s["size"], s["sigma"], s["steps"], s["lr"]] for s in c.get("stages", [])],
        "seed": c.get("seed"),
        "antialias": bool(c.get("antialias", False)),
        "precision": c.get("precision", "fp32"),
        "steps": int(ck.get("step", 0)),
        **({"ema": c["ema"]} if c.get("ema") else {}),
    }
    return [*ck.get("lineage", []), own]


def init_from(
    model: torch.nn.Module, path: str | Path, device: torch.device
) -> tuple[int, list[str], list[dict[str, Any]]]:
    """Copies into ``model`` the weights of checkpoint ``path`` whose names and shapes
    match (fine-tuning, or a new head on trained features); the optimiser and schedule
    start afresh. Returns the number of tensors copied, the names left as initialised
    and the new run's :func:`lineage_of`. Refuses a checkpoint that shares no tensor
    with the model."""
    src = torch.load(path, map_location=device, weights_only=False)
    theirs = trained_weights(src) if isinstance(src, dict) else None
    if not isinstance(theirs, dict):
        raise FreshValueError(f"init: {path}: not a fresh training checkpoint (no 'model')")
    mine = model.state_dict()
    take = {k: v for k, v in theirs.items() if k in mine and mine[k].shape == v.shape}
    if not take:
        raise FreshValueError(f"init: {path}: no weight matches this model's names and shapes")
    model.load_state_dict(take, strict=False)
    return len(take), sorted(k for k in mine if k not in take), lineage_of(src)


def trained_weights(ck: dict[str, Any]) -> Any:
    """The weights a checkpoint stands for: its moving average where the run kept one
    (``ema``), else the optimised weights (``model``); ``None`` if it has neither."""
    return ck.get("ema") or ck.get("model")


def make_ema(model: torch.nn.Module, decay: float) -> AveragedModel | None:
    """The exponential moving average of ``model``'s parameters and buffers (BatchNorm
    statistics too), ``None`` for ``decay`` 0."""
    if decay == 0.0:
        return None
    if not 0.0 < decay < 1.0:
        raise FreshValueError(f"ema: the decay must be in [0, 1), got {decay}")
    return AveragedModel(model, multi_avg_fn=get_ema_multi_avg_fn(decay), use_buffers=True)


def check_same_landmarks(seqs: list[Any], tolerance_mm: float = 1e-3) -> None:
    """Refuses training and validation sets whose labels have other landmarks than the
    first's: one model learns one set of points (the export records them as
    ``fresh.landmarks_3d``, which ``fresh run`` checks)."""
    ref = np.asarray(seqs[0].labels.landmarks_3d, dtype=np.float64)
    for s in seqs[1:]:
        lm = np.asarray(s.labels.landmarks_3d, dtype=np.float64)
        if lm.shape != ref.shape or np.abs(lm - ref).max() > tolerance_mm:
            raise FreshValueError(
                f"{s.path}: its landmarks differ from those of {seqs[0].path} "
                f"({lm.shape[0]} against {ref.shape[0]} points"
                + (
                    f", up to {np.linalg.norm(lm - ref, axis=1).max():.3g} mm"
                    if lm.shape == ref.shape
                    else ""
                )
                + "): train one model per target"
            )


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002  (third-party code that uses the global state)
    torch.manual_seed(seed)


def build_model(cfg: TrainConfig, num_landmarks: int) -> torch.nn.Module:
    w = tuple(cfg.widths)
    assert len(w) == 5
    if cfg.kind == "landmarks":
        return HeatmapNet(
            num_landmarks,
            w,
            cfg.dropout,
            cfg.dropout_where,  # type: ignore[arg-type]
            cfg.heatmap_stride,
        )
    return CenterNet(w)  # type: ignore[arg-type]


def soft_argmax(logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(log p, expected (x, y) in cells) of the spatial softmax of ``logits`` (N×Z×h×w)."""
    n, z, h, w = logits.shape
    logp = F.log_softmax(logits.reshape(n, z, h * w), dim=2)
    p = logp.exp().reshape(n, z, h, w)
    gx = torch.arange(w, dtype=logits.dtype, device=logits.device)
    gy = torch.arange(h, dtype=logits.dtype, device=logits.device)
    ex = (p.sum(dim=2) * gx).sum(dim=2)
    ey = (p.sum(dim=3) * gy).sum(dim=2)
    return logp.reshape(n, z, h, w), torch.stack([ex, ey], dim=2)


def heatmap_decoding(loss: str) -> Refine:
    """The decoding (:func:`fresh.models.decode_heatmaps`) that matches a landmark loss:
    a ``dist`` net is trained on the expectation of its (softmax) maps, so its estimate
    is their local centre of mass; an ``mse`` net regresses Gaussians, decoded the
    authors' way (argmax plus a quarter cell)."""
    return "local" if loss == "dist" else "quarter"


def landmark_loss(
    logits: torch.Tensor, heatmaps: torch.Tensor, kp_cells: torch.Tensor, kind: str
) -> torch.Tensor:
    """``"mse"``: MSE against the Gaussian heatmaps (× 1000). ``"dist"``: each map is a
    distribution over the cells: cross-entropy against the normalised Gaussian (which
    cannot collapse to an all-zero map, the failure mode of MSE on sparse targets) plus
    the L1 distance (cells) of its soft-argmax to the keypoint, which trains sub-cell
    accuracy directly (DSNT / integral regression)."""
    if kind == "mse":
        return F.mse_loss(logits, heatmaps) * 1000.0
    if kind != "dist":
        raise ValueError(f"loss must be dist or mse, got {kind!r}")
    logp, xy = soft_argmax(logits)
    q = heatmaps / heatmaps.sum(dim=(2, 3), keepdim=True).clamp(min=1e-6)
    ce = -(q * logp).sum(dim=(2, 3)).mean()
    return ce + F.l1_loss(xy, kp_cells)


def focal_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss."""
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = target.ge(0.999).float()
    neg = 1 - pos
    pos_loss = torch.log(p) * (1 - p) ** 2 * pos
    neg_loss = torch.log(1 - p) * p**2 * (1 - target) ** 4 * neg
    n = pos.sum().clamp(min=1)
    return -(pos_loss.sum() + neg_loss.sum()) / n


def detector_loss(
    net: CenterNet,
    x: torch.Tensor,
    hm: torch.Tensor,
    wh: torch.Tensor,
    centre: torch.Tensor,
    forward: torch.nn.Module | None = None,
) -> torch.Tensor:
    """The loss of ``net`` (run through ``forward``, e.g. its data-parallel wrapper,
    where given)."""
    run = net if forward is None else forward
    out_hm, out_wh, out_off = (o.float() for o in run(x))  # losses in float32 under autocast
    n, _, h, w = out_hm.shape
    c = centre / net.stride
    cell = c.round().clamp(0, w - 1).long()
    # the peak of the target sits at the rounded cell: make it exactly 1 there
    hm = hm.clone()
    hm[torch.arange(n), 0, cell[:, 1], cell[:, 0]] = 1.0
    idx = (cell[:, 1] * w + cell[:, 0]).view(n, 1, 1).expand(n, 2, 1)
    pwh = out_wh.reshape(n, 2, h * w).gather(2, idx).view(n, 2)
    poff = out_off.reshape(n, 2, h * w).gather(2, idx).view(n, 2)
    l_wh = F.l1_loss(pwh, wh / net.size_unit)
    l_off = F.l1_loss(poff, c - cell.float())
    return focal_loss(out_hm, hm) + 1.0 * l_wh + 1.0 * l_off


@torch.no_grad()
def validate(
    model: torch.nn.Module, cfg: TrainConfig, val_seqs: list[Any], size: int, device: torch.device
) -> dict[str, float]:
    """Landmarks: median / mean error in full-image pixels with the label box (no
    augmentation); detector: mean IoU and the fraction of frames with IoU > 0.5; on up to
    ``cfg.val_frames`` frames outside the sequences' periods."""
    model.eval()
    # landmarks: the maps as exported (a dist net's: the softmax of its logits)
    head = SpatialSoftmax(model) if cfg.loss == "dist" else model  # type: ignore[arg-type]
    rng = np.random.default_rng(12345)
    # Frames inside a harsh-lighting or low-motion period (``fresh synth --kind test``
    # sequences have both) are left out: the recipe trains without harsh effects.
    frames = [(s, int(i)) for s, seq in enumerate(val_seqs) for i in seq.clean_frames()]
    pick = rng.choice(len(frames), min(cfg.val_frames, len(frames)), replace=False)
    errs: list[float] = []
    ious: list[float] = []
    for j in pick:
        s, i = frames[int(j)]
        seq = val_seqs[s]
        lab = seq.labels
        img = seq.rgb(i) if cfg.channel == "rgb" else seq.event(i)
        if cfg.kind == "landmarks":
            ds = LandmarkSamples(
                [seq],
                cfg.channel,
                size=size,
                augment=False,
                stride=cfg.heatmap_stride,
                antialias=cfg.antialias,
            )
            x, _, _ = ds[i]
            out = head(torch.from_numpy(x)[None].to(device)).float().cpu().numpy()
            xy, _ = decode_heatmaps(out[0], heatmap_decoding(cfg.loss))
            A = crop_transform(lab.bbox[i].astype(np.float64), size)
            kp = transform_points(invert_affine(A), xy * cfg.heatmap_stride)
            errs += list(np.linalg.norm(kp - lab.keypoints[i], axis=1))
        else:
            ds2 = DetectorSamples(
                [seq], cfg.channel, size=size, augment=False, antialias=cfg.antialias
            )
            x, _, _, _ = ds2[i]
            boxes, _ = DetectorExport(model)(torch.from_numpy(x)[None].to(device))  # type: ignore[arg-type]
            A = letterbox_transform((img.shape[1], img.shape[0]), (size, size))
            b = transform_points(invert_affine(A), boxes[0, 0].cpu().numpy().reshape(2, 2)).reshape(
                4
            )
            ious.append(float(box_iou(b, lab.bbox[i].astype(np.float64))))
    model.train()
    if cfg.kind == "landmarks":
        e = np.asarray(errs)
        return {
            "val_median_px": float(np.median(e)),
            "val_mean_px": float(e.mean()),
            "val_p90_px": float(np.percentile(e, 90)),
        }
    v = np.asarray(ious)
    return {"val_mean_iou": float(v.mean()), "val_iou_success": float((v > 0.5).mean())}


def validation_score(entry: Mapping[str, Any]) -> tuple[float, ...] | None:
    """How good a validation entry of the log is, lower better, or None for an entry
    that is not a validation: a landmark run's median error (px); a detector's share of
    frames with IoU > 0.5, then its mean IoU, both negated. ``best.pt`` is the
    checkpoint of the lowest score so far."""
    if "val_median_px" in entry:
        return (float(entry["val_median_px"]),)
    if "val_iou_success" in entry:
        return (-float(entry["val_iou_success"]), -float(entry["val_mean_iou"]))
    return None


def _plot(history: list[dict[str, Any]], path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # pragma: no cover
        return
    vals = [h for h in history if any(k.startswith("val_") for k in h)]
    losses = [h for h in history if "loss" in h]
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    if losses:
        ax[0].semilogy([h["step"] for h in losses], [h["loss"] for h in losses])
    ax[0].set_title("training loss")
    ax[0].set_xlabel("step")
    for key in sorted({k for h in vals for k in h if k.startswith("val_")}):
        ax[1].plot(
            [h["step"] for h in vals if key in h], [h[key] for h in vals if key in h], label=key
        )
    ax[1].legend()
    ax[1].set_title("validation")
    ax[1].set_xlabel("step")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def train(
    cfg: TrainConfig,
    *,
    resume: bool = False,
    max_minutes: float | None = None,
    stop_after: int | None = None,
) -> Path:
    """Runs (or resumes) the curriculum of ``cfg``; returns the path of the last checkpoint.

    With ``cfg.ema`` > 0 the run also keeps an exponential moving average of the weights
    and BatchNorm statistics, updated after each step (``w ← ema·w + (1 − ema)·w_step``;
    0.999 averages over about the last 1,000 steps). Validation, export and ``--init``
    from the checkpoint use the average: it smooths the step-to-step noise of small-batch
    training, while the optimiser goes on from the raw weights.

    With ``cfg.nproc`` N > 1 the run is data-parallel over N processes of this machine
    (PyTorch's DistributedDataParallel; one per GPU on CUDA, gloo on the CPU), each
    with ``cfg.batch`` samples a step: rank r takes samples r·batch … (r+1)·batch − 1 of
    the batch of N·batch that one process would draw at that step, and the gradients
    are averaged, so the run follows a one-process run with batch N·batch except for
    BatchNorm, whose batch statistics are each process's own, and dropout masks. Under
    ``torchrun`` the run joins its group instead (``cfg.nproc`` 1 or its world size).
    Rank 0 alone validates and writes the checkpoints (the same as a one-process
    run's, with every rank's generator state) and logs."""
    joined = torchrun_world()
    if joined is not None:  # started by torchrun: join its group
        if cfg.nproc not in (1, joined.size):
            raise FreshValueError(
                f"nproc {cfg.nproc}: torchrun started {joined.size} processes; leave "
                "--nproc out under torchrun"
            )
        cfg = replace(cfg, nproc=joined.size)
        if joined.size == 1:
            return _train(cfg, World(), resume, max_minutes, stop_after)
        device = rank_device(pick_device(cfg.device), joined)
        with process_group(joined, device):
            return _train(cfg, joined, resume, max_minutes, stop_after)
    check_processes(cfg.nproc, pick_device(cfg.device))
    if cfg.nproc == 1:
        return _train(cfg, World(), resume, max_minutes, stop_after)
    spawn(_train_rank, cfg.nproc, (cfg, resume, max_minutes, stop_after))
    return Path(cfg.out) / "last.pt"


def _train_rank(
    world: World,
    store: str,
    cfg: TrainConfig,
    resume: bool,
    max_minutes: float | None,
    stop_after: int | None,
) -> None:
    """One process of a ``--nproc`` run (:func:`fresh.train.distributed.spawn`)."""
    device = rank_device(pick_device(cfg.device), world)
    with process_group(world, device, store):
        _train(cfg, world, resume, max_minutes, stop_after)


def _train(
    cfg: TrainConfig,
    world: World,
    resume: bool,
    max_minutes: float | None,
    stop_after: int | None,
) -> Path:
    """:func:`train` in process ``world.rank`` of ``world.size``."""
    from torch.nn.parallel import DistributedDataParallel

    torch.set_num_threads(cfg.threads)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    device = rank_device(pick_device(cfg.device), world)
    precision, precision_warning = resolve_precision(cfg.precision, device)
    if precision_warning is not None and world.main:
        warnings.warn(precision_warning, stacklevel=3)
    cfg = replace(cfg, precision=precision)  # config.json and checkpoints: what ran
    if cfg.kind == "landmarks" and cfg.heatmap_stride not in (2, 4):
        raise FreshValueError(f"heatmap stride must be 2 or 4, got {cfg.heatmap_stride}")
    if cfg.init is not None and not Path(cfg.init).is_file():
        raise FreshValueError(f"init: {cfg.init}: no such checkpoint")
    seed_everything(cfg.seed)
    train_seqs = find_sequences([Path(p) for p in cfg.data], "train")
    val_seqs = find_sequences([Path(p) for p in cfg.val], "test") if cfg.val else []
    if val_seqs and not any(len(s.clean_frames()) for s in val_seqs):
        raise FreshValueError(
            "val: every frame of the validation sequences is inside a harsh-lighting or "
            "low-motion period (periods.json); validation uses the frames outside them"
        )
    check_same_landmarks(train_seqs + val_seqs)
    z = train_seqs[0].labels.num_landmarks
    model = build_model(cfg, z).to(device).to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.stages[0].lr, weight_decay=1e-4)
    ema = make_ema(model, cfg.ema)
    if world.rank > 0:  # dropout masks of its own (rank 0 draws a one-process run's)
        torch.manual_seed(
            int(np.random.SeedSequence([cfg.seed, 13, world.rank]).generate_state(1)[0])
        )
    stage_i, step_in_stage, step, history = 0, 0, 0, []
    batch_total = cfg.batch * world.size  # the batch of a step, over the ranks
    lineage: list[dict[str, Any]] = []  # the runs this one was --init'ed from
    init_note: dict[str, Any] | None = None
    calibrate: list[str] = []  # BatchNorms unfolded from an ONNX --init, to calibrate
    last = out / "last.pt"
    if resume and last.is_file():
        ck = torch.load(last, map_location=device, weights_only=False)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        stage_i, step_in_stage, step, history = (
            ck["stage"],
            ck["step_in_stage"],
            ck["step"],
            ck["history"],
        )
        ranks = ck.get("torch_rng_ranks")
        if world.main:
            torch.set_rng_state(ck["torch_rng"])
        elif ranks is not None and len(ranks) == world.size:
            torch.set_rng_state(ranks[world.rank])
        lineage = ck.get("lineage", [])
        if ema is not None:
            if "ema" not in ck:
                raise FreshValueError(
                    f"resume: {last} was trained without --ema; resume it without, or "
                    "start a new run from it with --init"
                )
            ema.module.load_state_dict(ck["ema"])
            ema.n_averaged.fill_(int(ck["ema_n"]))
        elif "ema" in ck:  # resuming without it would drop the average it has kept
            was = ck.get("config", {}).get("ema")
            raise FreshValueError(
                f"resume: {last} keeps a moving average of its weights (--ema {was}); "
                "resume it with the same --ema"
            )
    elif cfg.init is not None:
        if Path(cfg.init).suffix.lower() == ".onnx":  # an exported model (fine-tuning it)
            loaded, new, lineage, calibrate = init_from_onnx(model, cfg.init)
        else:
            loaded, new, lineage = init_from(model, cfg.init, device)
        init_note = {"event": "init", "from": cfg.init, "loaded": loaded, "new": new}
    # the network the steps run: the data-parallel wrapper of a run of several
    # processes (it averages the gradients; it starts every rank from rank 0's weights)
    net: torch.nn.Module = model
    if world.size > 1:
        net = DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )
    log = None
    if world.main:  # rank 0 alone writes the run's files
        (out / "config.json").write_text(json.dumps(cfg.to_json(), indent=2))
        log = (out / "log.jsonl").open("a")

    def record(entry: dict[str, Any]) -> None:
        if log is None:
            return
        history.append(entry)
        log.write(json.dumps(entry) + "\n")
        log.flush()

    def close() -> None:
        if log is not None:
            log.close()
            _write_csv(history, out / "curves.csv")

    def save(path: Path, rank_rngs: list[torch.Tensor] | None = None) -> None:
        """Writes the checkpoint (rank 0; ``rank_rngs``: every rank's generator state)."""
        ck = {
            "model": model.state_dict(),
            "opt": opt.state_dict(),
            "stage": stage_i,
            "step_in_stage": step_in_stage,
            "step": step,
            "history": history,
            "lineage": lineage,
            "torch_rng": torch.get_rng_state(),
            **({"torch_rng_ranks": rank_rngs} if rank_rngs is not None else {}),
            **(
                {"ema": ema.module.state_dict(), "ema_n": int(ema.n_averaged)}
                if ema is not None
                else {}
            ),
            "config": cfg.to_json(),
            "num_landmarks": z,
            "landmarks_3d": train_seqs[0].labels.landmarks_3d.tolist(),
        }
        tmp = path.with_suffix(".tmp")
        torch.save(ck, tmp)
        tmp.replace(path)

    def checkpoint(path: Path) -> None:
        """:func:`save` from every rank (they all call it, at the same step)."""
        rngs = world.rng_states()
        if world.main:
            save(path, rngs)

    # the best validation so far: a resumed run goes on from its history's
    best = min((sc for sc in map(validation_score, history) if sc is not None), default=None)
    if step == 0:
        record(
            {
                "event": "start",
                "params": count_parameters(model),
                "device": str(device),
                **(
                    {"processes": world.size, "batch_total": cfg.batch * world.size}
                    if world.size > 1
                    else {}
                ),
                "train_frames": sum(len(s) for s in train_seqs),
                "precision": precision,
            }
        )
        if precision_warning is not None:
            record({"event": "warning", "message": precision_warning})
        if init_note is not None:
            record(init_note)
    t_start = time.time()
    model.train()
    cache = FrameCache(int(cfg.cache_gb * 1e9))  # decoded frames, shared by the stages
    while stage_i < len(cfg.stages):
        st = cfg.stages[stage_i]
        if cfg.kind == "landmarks":
            ds: Any = LandmarkSamples(
                train_seqs,
                cfg.channel,
                size=st.size,
                sigma=st.sigma,
                seed=cfg.seed,
                cache=cache,
                stride=cfg.heatmap_stride,
                antialias=cfg.antialias,
            )
        else:
            ds = DetectorSamples(
                train_seqs,
                cfg.channel,
                size=st.size,
                seed=cfg.seed,
                cache=cache,
                antialias=cfg.antialias,
            )
        if calibrate:  # before the first step: batch statistics where the model's were
            if world.main:  # on the batches of one process (of the whole batch)
                g = np.random.default_rng([cfg.seed, 11])
                xs = []
                for _ in range(CALIBRATION_BATCHES):
                    idx = g.choice(len(ds), batch_total, replace=len(ds) < batch_total)
                    x = torch.from_numpy(np.stack([ds[int(i)][0] for i in idx])).to(device)
                    xs.append(x.contiguous(memory_format=torch.channels_last))
                n = calibrate_batchnorm(model, xs, calibrate)
                record({"event": "calibrate", "batchnorms": len(calibrate), "samples": n})
            world.broadcast_state(model)
            calibrate = []
        t0, seen = time.time(), 0
        while step_in_stage < st.steps:
            # batches drawn from (seed, step): resuming continues the same sequence
            g = np.random.default_rng([cfg.seed, 7, step])
            ds.epoch = step
            idx = g.choice(len(ds), batch_total, replace=len(ds) < batch_total)
            mine = idx[world.rank * cfg.batch : (world.rank + 1) * cfg.batch]  # this rank's
            items = [ds[int(i)] for i in mine]
            cols = [torch.from_numpy(np.stack(c)).to(device) for c in zip(*items, strict=True)]
            cols[0] = cols[0].contiguous(memory_format=torch.channels_last)
            warm = min(1.0, (step_in_stage + 1) / 100)
            cos = 0.5 * (1 + math.cos(math.pi * step_in_stage / st.steps))
            for grp in opt.param_groups:
                grp["lr"] = st.lr * warm * (0.05 + 0.95 * cos)
            with torch.autocast(device.type, torch.bfloat16, enabled=cfg.precision == "bf16"):
                if cfg.kind == "landmarks":
                    logits = net(cols[0]).float()  # the loss in float32
                    kp_cells = cols[2] / cfg.heatmap_stride
                    loss = landmark_loss(logits, cols[1], kp_cells, cfg.loss)
                else:
                    x, hm, wh, centre = cols
                    loss = detector_loss(model, x, hm, wh, centre, forward=net)  # type: ignore[arg-type]
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if ema is not None:
                ema.update_parameters(model)
            step += 1
            step_in_stage += 1
            seen += 1
            if step % cfg.log_every == 0:
                mean_loss = world.mean(loss.detach())  # over the ranks: the whole batch's
                record(
                    {
                        "step": step,
                        "stage": stage_i,
                        "size": st.size,
                        "loss": mean_loss,
                        "it_per_s": seen / (time.time() - t0),
                        "lr": opt.param_groups[0]["lr"],
                    }
                )
            validating = step % cfg.val_every == 0 or step_in_stage == st.steps
            if val_seqs and validating and world.main:  # the others go on to the next step
                entry = {
                    "step": step,
                    "stage": stage_i,
                    "size": st.size,
                    **validate(
                        model if ema is None else ema.module, cfg, val_seqs, st.size, device
                    ),
                }
                score = validation_score(entry)
                is_best = score is not None and (best is None or score < best)
                if is_best:
                    best, entry["best"] = score, True
                record(entry)
                if is_best:
                    save(out / "best.pt")
                _plot(history, out / "curves.png")
            if step % cfg.ckpt_every == 0:
                checkpoint(last)
            if stop_after is not None and step >= stop_after:
                # deterministic pause: a later --resume goes on as if never stopped
                checkpoint(last)
                record({"event": "stopped", "step": step})
                close()
                world.barrier()
                return last
            if max_minutes is not None and world.agree(
                time.time() - t_start > 60 * max_minutes, device
            ):  # rank 0's clock decides for all
                checkpoint(last)
                record({"event": "time limit", "step": step})
                close()
                world.barrier()
                return last
        checkpoint(out / f"stage{stage_i}.pt")
        stage_i += 1
        step_in_stage = 0
        checkpoint(last)
    record({"event": "done", "step": step})
    close()
    if world.main:
        _plot(history, out / "curves.png")
    world.barrier()
    return last


def _write_csv(history: list[dict[str, Any]], path: Path) -> None:
    keys = [
        "step",
        "stage",
        "size",
        "loss",
        "val_median_px",
        "val_mean_px",
        "val_p90_px",
        "val_mean_iou",
        "val_iou_success",
    ]
    rows = [h for h in history if "step" in h and "event" not in h]
    with path.open("w") as f:
        f.write(",".join(keys) + "\n")
        for h in rows:
            f.write(",".join("" if h.get(k) is None else str(h.get(k)) for k in keys) + "\n")
