"""Training samples from FRESH-layout sequence folders (``fresh synth`` training sets).

Every sample is cut with ONE affine: the random rotation/translation/scale about the
object and the crop (or the detector's letterbox) are composed before a single
:func:`fresh.models.warp_crop`, the function inference uses; the keypoints go through the
same matrix, so labels and pixels cannot drift apart. Images are read through
:class:`fresh.dataset.Sequence`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from fresh.dataset import Sequence
from fresh.exceptions import DatasetError
from fresh.models import (
    Channel,
    crop_transform,
    letterbox_transform,
    transform_points,
    warp_crop,
)
from fresh.train.augment import AugmentConfig, augment_event, augment_rgb

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]


def find_sequences(paths: list[Path], split: str) -> list[Sequence]:
    """The sequence folders under ``paths`` (each a sequence, or a folder of them) that
    have ``<split>.json``."""
    out: list[Sequence] = []
    for p in paths:
        p = Path(p)
        if (p / f"{split}.json").is_file():
            out.append(Sequence(p, split=split))
        elif p.is_dir():
            out += [
                Sequence(q, split=split)
                for q in sorted(p.iterdir())
                if (q / f"{split}.json").is_file()
            ]
    if not out:
        raise DatasetError(f"no sequence with {split}.json under {', '.join(map(str, paths))}")
    return out


def _h(A: F64) -> F64:
    return np.vstack([A, [0.0, 0.0, 1.0]])


def random_similarity(
    rng: np.random.Generator,
    centre: npt.ArrayLike,
    rot_deg: float,
    shift: npt.ArrayLike,
    scale: float,
) -> F64:
    """A 2×3 rotation by ``rot_deg`` and ``scale`` about ``centre``, then ``shift``."""
    del rng
    c = np.asarray(centre, dtype=np.float64)
    a = math.radians(rot_deg)
    R = scale * np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    t = c - R @ c + np.asarray(shift, dtype=np.float64)
    return np.concatenate([R, t[:, None]], axis=1)


def gaussian_heatmaps(points: F64, size: int, sigma: float) -> F32:
    """(Z, size, size) Gaussians of std ``sigma`` cells at ``points`` (heatmap cells)."""
    g = np.arange(size, dtype=np.float32)
    dx = g[None, :] - points[:, 0:1].astype(np.float32)
    dy = g[None, :] - points[:, 1:2].astype(np.float32)
    ex = np.exp(-(dx**2) / (2 * sigma**2))
    ey = np.exp(-(dy**2) / (2 * sigma**2))
    out: F32 = ey[:, :, None] * ex[:, None, :]
    return out


@dataclass
class _Frame:
    seq: int
    index: int


class FrameCache:
    """Decoded training frames kept in memory, up to ``budget_bytes`` in all.

    PNG decoding costs more than a training step's augmentation, so frames are decoded
    once; a frame that does not fit the budget is decoded again each time it is drawn
    (none is evicted: with frames drawn uniformly, the hit rate is the share that fits,
    as with any eviction rule). Results never depend on the budget, only the speed.
    """

    def __init__(self, budget_bytes: int) -> None:
        if budget_bytes < 0:
            raise ValueError(f"cache budget must be >= 0 bytes, got {budget_bytes}")
        self.budget_bytes = budget_bytes
        self.used_bytes = 0
        self._frames: dict[tuple[str, str, int], U8] = {}

    def __len__(self) -> int:
        return len(self._frames)

    def get(self, key: tuple[str, str, int]) -> U8 | None:
        return self._frames.get(key)

    def put(self, key: tuple[str, str, int], image: U8) -> None:
        if key in self._frames or self.used_bytes + image.nbytes > self.budget_bytes:
            return
        self._frames[key] = image
        self.used_bytes += image.nbytes


class _Base:
    def __init__(
        self,
        sequences: list[Sequence],
        channel: str,
        augment: bool,
        seed: int,
        cache: FrameCache | None = None,
        antialias: bool = False,
    ) -> None:
        if channel not in ("rgb", "event"):
            raise ValueError(f"channel must be rgb or event, got {channel!r}")
        self.sequences = sequences
        self.channel: Channel = "event" if channel == "event" else "rgb"
        self.augment = augment
        self.cfg = AugmentConfig()
        self.frames = [_Frame(s, i) for s, seq in enumerate(sequences) for i in range(len(seq))]
        self.seed = seed
        self.epoch = 0
        self.num_landmarks = sequences[0].labels.num_landmarks
        self.cache = cache
        self.antialias = antialias

    def __len__(self) -> int:
        return len(self.frames)

    def _rng(self, i: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, self.epoch, i])

    def _image(self, f: _Frame) -> U8:
        """The frame's image; kept in ``cache`` (if given) once decoded: PNG decoding
        costs more than a training step's augmentation, and the training sets are a
        few GB decoded. The key names the sequence folder and the channel, so one
        cache can serve several datasets."""
        seq = self.sequences[f.seq]
        key = (str(seq.path), self.channel, f.index)
        if self.cache is not None:
            hit = self.cache.get(key)
            if hit is not None:
                return hit
        img = seq.rgb(f.index) if self.channel == "rgb" else seq.event(f.index)
        if self.cache is not None:
            self.cache.put(key, img)
        return img

    def _cut(self, img: U8, A: F64, size: int) -> U8:
        """The size²×3 input through ``A``, cut as inference cuts it
        (:func:`fresh.models.warp_crop`: events folded, then warped)."""
        return warp_crop(img, A, size, channel=self.channel, antialias=self.antialias)

    def _finish(self, crop: U8, rng: np.random.Generator) -> F32:
        """The network input of a :meth:`_cut` crop, augmented when ``augment``."""
        if self.channel == "event":
            if self.augment:  # the event augmentations work on the folded grey H×W
                crop = augment_event(crop[..., 0], rng, self.cfg)
        elif self.augment:
            crop = augment_rgb(crop, rng, self.cfg)
        out: F32 = np.ascontiguousarray(crop.transpose(2, 0, 1), dtype=np.float32) / np.float32(
            255.0
        )
        return out


class LandmarkSamples(_Base):
    """(crop 3×S×S float in [0, 1], heatmaps Z×S/stride×S/stride, keypoints Z×2 in crop
    pixels).

    The box is the label's; with augmentation the crop is also rotated (any angle),
    shifted by up to ``translation_frac`` of the box side and scaled, as a detector's
    box would be off.
    """

    def __init__(
        self,
        sequences: list[Sequence],
        channel: str,
        *,
        size: int = 128,
        sigma: float = 2.0,
        stride: int = 4,
        augment: bool = True,
        seed: int = 0,
        cache: FrameCache | None = None,
        antialias: bool = False,
    ) -> None:
        super().__init__(sequences, channel, augment, seed, cache, antialias)
        self.size = size
        self.sigma = sigma
        self.stride = stride

    def __getitem__(self, i: int) -> tuple[F32, F32, F32]:
        f = self.frames[i]
        lab = self.sequences[f.seq].labels
        kp = lab.keypoints[f.index]
        box = lab.bbox[f.index].astype(np.float64)
        rng = self._rng(i)
        A = crop_transform(box, self.size)
        if self.augment:
            c = self.cfg
            S = random_similarity(
                rng,
                (self.size / 2, self.size / 2),
                rng.uniform(-c.rotation_deg, c.rotation_deg),
                rng.uniform(-c.translation_frac, c.translation_frac, 2) * self.size,
                rng.uniform(*c.scale_range),
            )
            A = (_h(S) @ _h(A))[:2]
        crop = self._cut(self._image(f), A, self.size)
        kp_crop = transform_points(A, kp)
        hm = gaussian_heatmaps(kp_crop / self.stride, self.size // self.stride, self.sigma)
        return self._finish(crop, rng), hm, kp_crop.astype(np.float32)


class DetectorSamples(_Base):
    """(image 3×H×W float, centre heatmap 1×H/4×W/4, size 2 (w, h input px), centre 2
    (input px)) of the full frame letterboxed to ``size`` (rotated, shifted, scaled with
    augmentation; the box is re-derived from the moved keypoints)."""

    def __init__(
        self,
        sequences: list[Sequence],
        channel: str,
        *,
        size: int = 256,
        stride: int = 4,
        augment: bool = True,
        seed: int = 0,
        cache: FrameCache | None = None,
        antialias: bool = False,
    ) -> None:
        super().__init__(sequences, channel, augment, seed, cache, antialias)
        self.size = size
        self.stride = stride

    def __getitem__(self, i: int) -> tuple[F32, F32, F32, F32]:
        f = self.frames[i]
        seq = self.sequences[f.seq]
        lab = seq.labels
        img = self._image(f)
        h, w = img.shape[:2]
        A = letterbox_transform((w, h), (self.size, self.size))
        rng = self._rng(i)
        kp = lab.keypoints[f.index]
        if self.augment:
            c = self.cfg
            kc = transform_points(A, kp).mean(axis=0)
            S = random_similarity(
                rng,
                kc,
                rng.uniform(-c.rotation_deg, c.rotation_deg),
                rng.uniform(-c.translation_frac, c.translation_frac, 2) * self.size,
                rng.uniform(0.7, 1.3),
            )
            A = (_h(S) @ _h(A))[:2]
        x = self._cut(img, A, self.size)
        k = transform_points(A, kp)
        lo, hi = k.min(0), k.max(0)
        pad = 0.1 * (hi - lo)  # the dataset's 10 % rule
        lo, hi = lo - pad, hi + pad
        centre = ((lo + hi) / 2).astype(np.float32)
        wh = (hi - lo).astype(np.float32)
        n = self.size // self.stride
        sigma = max(1.0, float(min(wh)) / self.stride / 6)
        hm = gaussian_heatmaps((centre / self.stride)[None].astype(np.float64), n, sigma)
        return self._finish(x, rng), hm, wh, centre
