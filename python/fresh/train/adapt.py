"""The paper's two test-time-adapted baselines of Table 2: RGB-UDA and Event-ζ.

Both start from a trained landmark model (a shipped one, or any ``fresh train`` export)
and fine-tune it on the *unlabelled* frames of the test sequences; the result is an
ordinary landmark model (same contract and metadata) whose ``fresh.adaptation`` records
the method, its data and its settings. Of a test sequence only the frames, the camera's
intrinsics and the frame order are read: never its poses, keypoints or boxes. The boxes
come from the detectors with Alg. 1's gate, as in the pipeline.

- ``rgb-uda`` (the Kelvins SPEC2021 winner's self-training under geometric constraints,
  Wang et al., IEEE TAES 2023): the poses of the real frames are latent variables. Each
  epoch begins with pseudo-label generation: the current network's keypoints, RANSAC +
  EPnP against the landmarks, and, for a frame whose pose has enough inliers at a small
  reprojection error, the landmarks reprojected through that pose (a geometrically
  consistent label: a rigid object's projections, not the network's raw guesses). The
  network then trains on batches of 12 labelled synthetic and 4 pseudo-labelled real
  crops (the paper), 2 epochs at 1e-3 then 1e-4.
- ``event-zeta`` (Jawaid et al., IROS 2024, after Talak et al.'s "correct and certify"):
  each epoch the event frames are noise-filtered (0.96), the network's keypoints are
  corrected against the CAD model (:mod:`fresh.certify`: a pose fitted to the keypoints
  and to the filtered events) and certified (the corrected model explains the events,
  and the events outline the model, within a threshold of 100 px² multiplied by 0.975
  every epoch); the certified frames' corrected keypoints are the pseudo-labels. 10
  epochs of batch 12 at 1e-4, ×0.1 from epoch 5; no synthetic data.

An epoch is one pass over the pseudo-labelled real frames (``ceil(n / batch)`` steps).
Every epoch ends with a checkpoint, and ``resume`` continues after the last finished one
(batches are drawn from (seed, epoch, step), so a resumed run equals an uninterrupted
one). Needs PyTorch (``fresh[train]``).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from fresh import geometry
from fresh.dataset import Sequence as FreshSequence
from fresh.exceptions import FreshValueError
from fresh.models import (
    ModelInfo,
    crop_transform,
    decode_heatmaps,
    invert_affine,
    read_info,
    transform_points,
    warp_crop,
    write_metadata,
)
from fresh.train.augment import AugmentConfig, augment_event, augment_rgb
from fresh.train.data import (
    FrameCache,
    LandmarkSamples,
    _h,
    find_sequences,
    gaussian_heatmaps,
    random_similarity,
)
from fresh.train.nets import HeatmapNet, SpatialSoftmax, count_parameters, set_dropout_mode
from fresh.train.onnx_init import _conv_weights, calibrate_batchnorm, init_from_onnx
from fresh.train.trainer import Stage, TrainConfig, landmark_loss, pick_device, seed_everything

__all__ = [
    "CHANNEL",
    "METHODS",
    "AdaptConfig",
    "TargetFrame",
    "adapt",
    "default_config",
    "detect_boxes",
    "net_config_of",
]

METHODS = ("rgb-uda", "event-zeta")
"""The adaptations, in the paper's order."""
CHANNEL = {"rgb-uda": "rgb", "event-zeta": "event"}
"""The channel each adaptation refines."""
RECIPE = "fresh-adapt-1"

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]


@dataclass
class AdaptConfig:
    """One adaptation run. The defaults of :func:`default_config` are the paper's
    settings (its Section 6)."""

    method: str
    target: str
    model: str  # the landmark model (ONNX) to adapt
    data: list[str]  # unlabelled test sequences (folders, or folders of them)
    out: str  # run folder: checkpoints, log, the adapted model
    source: list[str] = field(default_factory=list)  # rgb-uda: labelled synthetic sets
    models: str | None = None  # the detectors' folder (None: the shipped models)
    epochs: int = 2
    batch: int = 4  # real crops per step
    batch_source: int = 12  # rgb-uda: synthetic crops per step
    lr: list[float] = field(default_factory=lambda: [1e-3, 1e-4])  # per epoch (last repeats)
    seed: int = 0
    threads: int = 1
    device: str = "auto"
    max_frames: int | None = None  # per test sequence (the first N)
    sigma: float | None = None  # target Gaussian (cells); None: the model's last stage's
    # rgb-uda: which pseudo-labels are geometrically consistent
    min_inlier_share: float = 0.5
    max_rmse_px: float = 20.0  # RANSAC's inlier threshold: no further cap
    # event-zeta: the certifier
    noise_confidence: float = 0.96
    cert_threshold_px2: float = 100.0
    cert_factor: float = 0.975
    min_inliers: int = 6
    cache_gb: float = 4.0

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    def lr_at(self, epoch: int) -> float:
        return float(self.lr[min(epoch, len(self.lr) - 1)])


def default_config(method: str, **kw: Any) -> AdaptConfig:
    """The paper's settings for ``method``, overridden by ``kw``."""
    if method not in METHODS:
        raise FreshValueError(f"adaptation method must be one of {METHODS}, got {method!r}")
    if method == "rgb-uda":
        base: dict[str, Any] = {"epochs": 2, "batch": 4, "batch_source": 12, "lr": [1e-3, 1e-4]}
    else:
        base = {"epochs": 10, "batch": 12, "batch_source": 0, "lr": [1e-4] * 5 + [1e-5]}
    base.update({k: v for k, v in kw.items() if v is not None})
    return AdaptConfig(method=method, **base)


def net_config_of(info: ModelInfo) -> dict[str, Any]:
    """The :class:`fresh.train.nets.HeatmapNet` arguments of a fresh landmark model:
    widths from its convolutions' shapes, dropout and heatmap stride from its
    metadata. Refuses a model that is not a fresh heatmap net."""
    assert info.path is not None
    convs = {scope: w.shape for scope, w, _ in _conv_weights(Path(info.path))}

    def out_channels(suffix: str) -> int:
        for scope, shape in convs.items():
            if scope.endswith(suffix):
                return int(shape[0])
        raise FreshValueError(
            f"{info.path}: not a fresh heatmap net (no convolution {suffix!r}); only models "
            "exported by fresh train can be adapted"
        )

    widths = tuple(
        out_channels(s)
        for s in ("backbone.stem.0.0", "backbone.stem.1.0", "e1.0.0", "e2.0.0", "e3.0.0")
    )
    x = info.extra
    p = float(x.get("dropout_p", "0.1"))
    where = x.get("dropout_where", "encoder")
    if where not in ("encoder", "stem", "none"):
        raise FreshValueError(f"{info.path}: unknown fresh.dropout_where {where!r}")
    if info.refine != "local":
        raise FreshValueError(
            f"{info.path}: declares refine={info.refine!r}; adaptation trains the "
            "distribution loss, whose models declare 'local'"
        )
    return {"widths": widths, "p": p, "dropout_where": where, "stride": info.heatmap_stride}


def _last_sigma(info: ModelInfo) -> float:
    """The heatmap σ (cells) of the model's last training stage (1.0 if unrecorded)."""
    try:
        stages = json.loads(info.extra.get("stages", "[]"))
        return float(stages[-1][1]) if stages else 1.0
    except (ValueError, TypeError, IndexError):
        return 1.0


@dataclass(frozen=True)
class TargetFrame:
    """An unlabelled frame of a test sequence and the box the detectors gave it."""

    seq: int
    index: int
    box: F64


def detect_boxes(
    seqs: Sequence[FreshSequence],
    models: Any,
    landmarks_mm: F64,
    *,
    max_frames: int | None = None,
) -> list[TargetFrame]:
    """The gated box (Alg. 1, the pipeline's detection stage) of every frame of
    ``seqs`` in frame order; frames without one are left out."""
    from fresh.pipeline import FrameInputs, Pipeline

    out: list[TargetFrame] = []
    for s, seq in enumerate(seqs):
        pipe = Pipeline(
            models, landmarks_mm, seq.labels.K, methods=["event-only"], check_landmarks=False
        )
        n = len(seq) if max_frames is None else min(len(seq), max_frames)
        for i in range(n):
            det = pipe.detect(FrameInputs(seq.rgb(i), seq.event(i), index=i))
            box = np.asarray(det.gated.bbox, dtype=np.float64)
            if box.shape == (4,) and box[2] > box[0] and box[3] > box[1]:
                out.append(TargetFrame(s, i, box))
    return out


class _Images:
    """Decoded test frames of one channel (kept up to a budget, as training does)."""

    def __init__(self, seqs: Sequence[FreshSequence], channel: str, cache: FrameCache) -> None:
        self.seqs, self.channel, self.cache = seqs, channel, cache

    def __call__(self, f: TargetFrame) -> U8:
        key = (str(self.seqs[f.seq].path), self.channel, f.index)
        img = self.cache.get(key)
        if img is None:
            seq = self.seqs[f.seq]
            img = seq.rgb(f.index) if self.channel == "rgb" else seq.event(f.index)
            self.cache.put(key, img)
        return img


def _keypoints(
    model: torch.nn.Module,
    frames: Sequence[TargetFrame],
    images: _Images,
    info: ModelInfo,
    device: torch.device,
    batch: int = 16,
) -> list[F64]:
    """The network's keypoints (image pixels) on each frame's box, decoded as the
    exported model's are (:class:`SpatialSoftmax`, the declared ``local`` refinement)."""
    size = info.input_size[0]
    head = SpatialSoftmax(model).eval()  # type: ignore[arg-type]
    set_dropout_mode(model, "off")
    out: list[F64] = []
    with torch.no_grad():
        for k in range(0, len(frames), batch):
            part = frames[k : k + batch]
            As = [crop_transform(f.box, size, info.box_scale) for f in part]
            xs = [
                warp_crop(images(f), A, size, channel=info.channel, antialias=info.antialias)
                for f, A in zip(part, As, strict=True)
            ]
            x = torch.from_numpy(np.stack(xs).transpose(0, 3, 1, 2).astype(np.float32) / 255.0)
            maps = head(x.to(device).contiguous(memory_format=torch.channels_last))
            maps_np = maps.float().cpu().numpy()
            for A, m in zip(As, maps_np, strict=True):
                xy, _ = decode_heatmaps(m, info.refine)
                out.append(transform_points(invert_affine(A), xy * info.heatmap_stride))
    set_dropout_mode(model, "train")
    model.train()
    return out


def _uda_labels(
    kps: Sequence[F64],
    frames: Sequence[TargetFrame],
    seqs: Sequence[FreshSequence],
    landmarks: F64,
    cfg: AdaptConfig,
) -> tuple[list[int], list[F64], dict[str, Any]]:
    """RGB-UDA's pseudo-labels: the landmarks reprojected through each frame's RANSAC
    pose, for the frames whose pose is consistent (inlier share, RMSE)."""
    from fresh.dataset import project

    keep: list[int] = []
    labels: list[F64] = []
    z = len(landmarks)
    need = max(4, math.ceil(cfg.min_inlier_share * z))
    for j, (kp, f) in enumerate(zip(kps, frames, strict=True)):
        K = seqs[f.seq].labels.K
        r = geometry.ransac_pnp(kp, landmarks, K, seed=cfg.seed)
        if not r.success or int(np.sum(r.inliers)) < need:
            continue
        if r.rmse_px is None or not r.rmse_px <= cfg.max_rmse_px:
            continue
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = r.rotation, r.translation
        if np.any((T[:3, :3] @ landmarks.T + T[:3, 3:4])[2] <= 1.0):
            continue
        keep.append(j)
        labels.append(project(landmarks, T, K))
    return keep, labels, {"pseudo_labels": len(keep), "frames": len(frames)}


def _zeta_labels(
    kps: Sequence[F64],
    frames: Sequence[TargetFrame],
    seqs: Sequence[FreshSequence],
    images: _Images,
    certifiers: dict[int, Any],
    threshold_px2: float,
) -> tuple[list[int], list[F64], dict[str, Any]]:
    """Event-ζ's pseudo-labels: the corrected keypoints of the certified frames."""
    keep: list[int] = []
    labels: list[F64] = []
    reasons: dict[str, int] = {}
    for j, (kp, f) in enumerate(zip(kps, frames, strict=True)):
        corr, cert = certifiers[f.seq](images(f), kp, threshold_px2, box=f.box)
        if cert.certified:
            keep.append(j)
            labels.append(np.asarray(corr.keypoints_px, dtype=np.float64))
        else:
            key = _rejection(cert.reason)
            reasons[key] = reasons.get(key, 0) + 1
    return (
        keep,
        labels,
        {
            "pseudo_labels": len(keep),
            "frames": len(frames),
            "threshold_px2": threshold_px2,
            "rejected": reasons,
        },
    )


_REJECTIONS = (
    ("correction failed", "correction"),
    ("behind the camera", "behind"),
    ("outside the frame", "outside"),
    ("no filtered events", "no_events"),
    ("no outline", "outside"),
    ("inliers,", "inliers"),
    ("observation", "observation"),
    ("model ", "model"),
)


def _rejection(reason: str) -> str:
    """A short name for why the certifier refused a frame (the first check it names)."""
    for text, key in _REJECTIONS:
        if text in reason:
            return key
    return "other"


def _target_sample(
    img: U8,
    box: F64,
    kp: F64,
    info: ModelInfo,
    sigma: float,
    rng: np.random.Generator,
    aug: AugmentConfig,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """A training sample of a real frame and its pseudo-label: the crop of its box,
    moved by the augmentations' similarity (one affine, as :mod:`fresh.train.data`)."""
    size = info.input_size[0]
    A = crop_transform(box, size, info.box_scale)
    S = random_similarity(
        rng,
        (size / 2, size / 2),
        rng.uniform(-aug.rotation_deg, aug.rotation_deg),
        rng.uniform(-aug.translation_frac, aug.translation_frac, 2) * size,
        rng.uniform(*aug.scale_range),
    )
    A = (_h(S) @ _h(A))[:2]
    crop = warp_crop(img, A, size, channel=info.channel, antialias=info.antialias)
    if info.channel == "event":
        crop = augment_event(crop[..., 0], rng, aug)
    else:
        crop = augment_rgb(crop, rng, aug)
    x = np.ascontiguousarray(crop.transpose(2, 0, 1), dtype=np.float32) / np.float32(255.0)
    kc = transform_points(A, kp)
    stride = info.heatmap_stride
    hm = gaussian_heatmaps(kc / stride, size // stride, sigma)
    return x, hm, kc.astype(np.float32)


def _write_index(folder: Path) -> None:
    """``folder/index.json`` from the metadata of every ONNX file in it."""
    entries = [
        {"file": p.name, "metadata": read_info(p).to_json()} for p in sorted(folder.glob("*.onnx"))
    ]
    (folder / "index.json").write_text(json.dumps({"models": entries}, indent=2) + "\n")


def adapt(
    cfg: AdaptConfig,
    *,
    resume: bool = False,
    log: Any = None,
    out_models: str | Path | None = None,
) -> Path:
    """Runs the adaptation ``cfg``; returns the adapted model's path,
    ``<target>-<channel>-landmarks-<method>.onnx`` in ``out_models`` (default: the run
    folder ``cfg.out``), listed in that folder's ``index.json``.

    ``log``: a callable given each log entry (also written to ``cfg.out/log.jsonl``)."""
    from fresh.pipeline import PipelineModels

    if cfg.method not in METHODS:
        raise FreshValueError(f"adaptation method must be one of {METHODS}, got {cfg.method!r}")
    if cfg.epochs < 1 or cfg.batch < 1:
        raise FreshValueError(f"epochs and batch must be >= 1, got {cfg.epochs} and {cfg.batch}")
    if not cfg.lr or any(not (v > 0) for v in cfg.lr):
        raise FreshValueError(f"lr: expected positive learning rates, got {cfg.lr}")
    channel = CHANNEL[cfg.method]
    info = read_info(cfg.model)
    if info.kind != "landmarks" or info.mc_dropout:
        raise FreshValueError(
            f"{cfg.model}: adaptation starts from a deterministic landmark model, not a "
            f"{'MC twin' if info.mc_dropout else info.kind}"
        )
    if info.channel != channel:
        raise FreshValueError(
            f"{cfg.model}: {cfg.method} adapts the {channel} channel's landmark model, "
            f"this one is the {info.channel} channel's"
        )
    landmarks = np.asarray(json.loads(info.extra.get("landmarks_3d", "[]")), dtype=np.float64)
    if landmarks.shape != (info.num_landmarks, 3):
        raise FreshValueError(
            f"{cfg.model}: no fresh.landmarks_3d of {info.num_landmarks} points; adaptation "
            "needs the landmarks the model was trained to find (fresh train export writes them)"
        )
    if cfg.method == "rgb-uda" and not cfg.source:
        raise FreshValueError(
            "rgb-uda refines on labelled synthetic crops beside the real ones: give the "
            "fresh synth training sets (--source)"
        )
    torch.set_num_threads(cfg.threads)
    device = pick_device(cfg.device)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    seed_everything(cfg.seed)

    seqs = find_sequences([Path(p) for p in cfg.data], "test")
    for s in seqs:  # the model's landmarks are the ones PnP and the certifier use
        d = float(np.max(np.linalg.norm(s.labels.landmarks_3d - landmarks, axis=1)))
        if s.labels.landmarks_3d.shape != landmarks.shape or d > 1.0:
            raise FreshValueError(
                f"{s.path}: its landmarks are not the model's ({cfg.model}): adapt a model "
                f"of this target"
            )
    source_seqs = find_sequences([Path(p) for p in cfg.source], "train") if cfg.source else []
    net_kw = net_config_of(info)
    model = HeatmapNet(
        info.num_landmarks,
        net_kw["widths"],
        net_kw["p"],
        net_kw["dropout_where"],
        net_kw["stride"],
    ).to(device)
    model = model.to(memory_format=torch.channels_last)
    _, _, lineage, folded = init_from_onnx(model, cfg.model)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr_at(0), weight_decay=1e-4)
    sigma = cfg.sigma if cfg.sigma is not None else _last_sigma(info)
    size = info.input_size[0]
    history: list[dict[str, Any]] = []
    epoch0 = 0
    last = out / "last.pt"
    if resume and last.is_file():
        ck = torch.load(last, map_location=device, weights_only=False)
        if ck.get("adapt_config", {}).get("method") != cfg.method:
            raise FreshValueError(f"resume: {last} is another adaptation's checkpoint")
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        epoch0, history = int(ck["epoch"]), list(ck["history"])
        torch.set_rng_state(ck["torch_rng"])  # dropout masks go on as if never stopped
        folded = []
    logf = (out / "log.jsonl").open("a")

    def record(entry: dict[str, Any]) -> None:
        history.append(entry)
        logf.write(json.dumps(entry) + "\n")
        logf.flush()
        if log is not None:
            log(entry)

    cache = FrameCache(int(cfg.cache_gb * 1e9))
    images = _Images(seqs, channel, cache)
    t0 = time.time()
    models = PipelineModels.load(cfg.models, cfg.target, threads=cfg.threads)
    frames = detect_boxes(seqs, models, landmarks, max_frames=cfg.max_frames)
    if not frames:
        raise FreshValueError("no frame of the test sequences has a detection to crop")
    if epoch0 == 0:
        record(
            {
                "event": "start",
                "method": cfg.method,
                "model": str(cfg.model),
                "params": count_parameters(model),
                "frames": len(frames),
                "sequences": [s.name for s in seqs],
                "detect_s": time.time() - t0,
            }
        )
    certifiers: dict[int, Any] = {}
    if cfg.method == "event-zeta":
        from fresh import certify, synth

        tgt = synth.get_target(cfg.target)  # shipped, fixture, registered or a folder
        for k, seq in enumerate(seqs):
            certifiers[k] = certify.Certifier(
                tgt,
                seq.labels.K,
                confidence=cfg.noise_confidence,
                min_inliers=cfg.min_inliers,
            )
    src = None
    if source_seqs:
        src = LandmarkSamples(
            source_seqs,
            channel,
            size=size,
            sigma=sigma,
            stride=info.heatmap_stride,
            seed=cfg.seed,
            cache=cache,
            antialias=info.antialias,
        )
    aug = AugmentConfig()
    if folded:  # the BatchNorms unfolded from the file start at the real crops' statistics
        g = np.random.default_rng([cfg.seed, 11])
        xs = []
        for _ in range(4):
            pick = g.choice(len(frames), min(len(frames), 16), replace=False)
            xs.append(
                torch.from_numpy(
                    np.stack(
                        [
                            warp_crop(
                                images(frames[int(i)]),
                                crop_transform(frames[int(i)].box, size, info.box_scale),
                                size,
                                channel=channel,  # type: ignore[arg-type]
                                antialias=info.antialias,
                            )
                            .transpose(2, 0, 1)
                            .astype(np.float32)
                            / 255.0
                            for i in pick
                        ]
                    )
                ).to(device)
            )
        calibrate_batchnorm(model, xs, folded)
    step = sum(1 for e in history if "step" in e and e.get("event") == "step")
    for epoch in range(epoch0, cfg.epochs):
        te = time.time()
        kps = _keypoints(model, frames, images, info, device)
        if cfg.method == "rgb-uda":
            keep, labels, stats = _uda_labels(kps, frames, seqs, landmarks, cfg)
        else:
            thr = cfg.cert_threshold_px2 * cfg.cert_factor**epoch
            keep, labels, stats = _zeta_labels(kps, frames, seqs, images, certifiers, thr)
        record({"event": "pseudo_labels", "epoch": epoch, "s": time.time() - te, **stats})
        lr = cfg.lr_at(epoch)
        for grp in opt.param_groups:
            grp["lr"] = lr
        losses: list[float] = []
        steps = math.ceil(len(keep) / cfg.batch) if keep else 0
        model.train()
        ts = time.time()
        for k in range(steps):
            g = np.random.default_rng([cfg.seed, 7, epoch, k])
            pick = g.choice(len(keep), cfg.batch, replace=len(keep) < cfg.batch)
            items = []
            for j, p in enumerate(pick):
                rng = np.random.default_rng([cfg.seed, 9, epoch, k, j])
                f = frames[keep[int(p)]]
                items.append(
                    _target_sample(images(f), f.box, labels[int(p)], info, sigma, rng, aug)
                )
            if src is not None and cfg.batch_source > 0:
                src.epoch = 1_000_000 + epoch * 10_000 + k  # its own augmentation stream
                si = g.choice(len(src), cfg.batch_source, replace=len(src) < cfg.batch_source)
                items += [src[int(i)] for i in si]
            cols = [torch.from_numpy(np.stack(c)).to(device) for c in zip(*items, strict=True)]
            x = cols[0].contiguous(memory_format=torch.channels_last)
            logits = model(x).float()
            loss = landmark_loss(logits, cols[1], cols[2] / info.heatmap_stride, "dist")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
            step += 1
        record(
            {
                "event": "epoch",
                "epoch": epoch,
                "steps": steps,
                "lr": lr,
                "loss": float(np.mean(losses)) if losses else None,
                "train_s": time.time() - ts,
            }
        )
        ck = {
            "model": model.state_dict(),
            "opt": opt.state_dict(),
            "epoch": epoch + 1,
            "history": history,
            "adapt_config": cfg.to_json(),
            "torch_rng": torch.get_rng_state(),
        }
        tmp = last.with_suffix(".tmp")
        torch.save(ck, tmp)
        tmp.replace(last)
    logf.close()
    dest = Path(out_models) if out_models is not None else out
    dest.mkdir(parents=True, exist_ok=True)
    return _export(cfg, info, model, history, lineage, sigma, step, out, dest)


def _export(
    cfg: AdaptConfig,
    info: ModelInfo,
    model: torch.nn.Module,
    history: list[dict[str, Any]],
    lineage: list[dict[str, Any]],
    sigma: float,
    steps: int,
    out: Path,
    dest: Path,
) -> Path:
    """The adapted network as a fresh landmark model: the trainer's checkpoint format
    exported by :func:`fresh.train.export.export_checkpoint`, then the adaptation
    record (``fresh.adaptation``) and the folder's ``index.json``."""
    from fresh.train.export import export_checkpoint

    net_kw = net_config_of(info)
    size = info.input_size[0]
    tc = TrainConfig(
        kind="landmarks",
        channel=info.channel,
        target=info.target,
        data=[str(p) for p in cfg.data] + [str(p) for p in cfg.source],
        val=[],
        out=str(out),
        stages=[Stage(size, sigma, max(steps, 1), cfg.lr_at(0))],
        batch=cfg.batch + (cfg.batch_source if cfg.method == "rgb-uda" else 0),
        seed=cfg.seed,
        dropout=net_kw["p"],
        dropout_where=net_kw["dropout_where"],
        loss="dist",
        widths=list(net_kw["widths"]),
        heatmap_stride=net_kw["stride"],
        antialias=info.antialias,
        init=str(cfg.model),
        recipe=f"{RECIPE} {cfg.method}",
    )
    ckpt = out / "adapted.pt"
    torch.save(
        {
            "model": model.state_dict(),
            "stage": 1,
            "step_in_stage": 0,
            "step": steps,
            "lineage": lineage,
            "config": tc.to_json(),
            "num_landmarks": info.num_landmarks,
            "landmarks_3d": json.loads(info.extra["landmarks_3d"]),
        },
        ckpt,
    )
    path = dest / f"{info.target}-{info.channel}-landmarks-{cfg.method}.onnx"
    export_checkpoint(ckpt, path, size=size)
    pseudo = [e for e in history if e.get("event") == "pseudo_labels"]
    record = {
        "method": cfg.method,
        "from": Path(cfg.model).name,
        "data": [Path(p).name for p in cfg.data],
        "source": [Path(p).name for p in cfg.source],
        "frames": pseudo[0]["frames"] if pseudo else 0,
        "pseudo_labels": [int(e["pseudo_labels"]) for e in pseudo],
        "settings": {
            k: v
            for k, v in replace(cfg, data=[], source=[], out="", model="", models=None)
            .to_json()
            .items()
            if k not in ("data", "source", "out", "model", "models", "threads", "device")
        },
    }
    meta: dict[str, Any] = {"adaptation": json.dumps(record)}
    if info.landmark_names:
        meta["landmark_names"] = list(info.landmark_names)
    write_metadata(path, meta)
    _write_index(dest)
    return path
