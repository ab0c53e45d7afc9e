"""The paper's augmentations, on uint8 images (NumPy + OpenCV, no PyTorch).

Both channels: random rotation and translation (folded into the crop's affine by
:mod:`fresh.train.data`), Gaussian blur. RGB, on 50 % of the samples: ColorJitter
(brightness 0.5, contrast 0.75, hue 0.2), uniform noise, colour noise. Events: IgnorePolarity
(always, as at test time), and on 50 % of the samples EventNoise and EventPatchNoise.
Deliberately no harsh-lighting effects (the uncertainty must rise on them).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from fresh.models import EVENT_BACKGROUND, fold_polarity

U8 = npt.NDArray[np.uint8]


@dataclass(frozen=True)
class AugmentConfig:
    """Strengths of the augmentations (the paper's values where it gives them)."""

    rotation_deg: float = 180.0
    translation_frac: float = 0.1  # of the box side, for crops; of the image for the detector
    scale_range: tuple[float, float] = (0.9, 1.1)
    blur_prob: float = 0.5
    blur_sigma: tuple[float, float] = (0.3, 1.5)
    channel_prob: float = 0.5  # the channel-specific collection
    brightness: float = 0.5
    contrast: float = 0.75
    hue: float = 0.2
    uniform_noise: float = 0.06  # ± fraction of 255
    color_noise: float = 0.04  # per-channel gain σ
    event_noise_sigma: float = 0.02  # fraction of pixels flipped (|N(0, σ)|)
    patch_noise_sigma: float = 0.15


def gaussian_blur(img: U8, rng: np.random.Generator, cfg: AugmentConfig) -> U8:
    if rng.random() >= cfg.blur_prob:
        return img
    s = float(rng.uniform(*cfg.blur_sigma))
    return np.asarray(cv2.GaussianBlur(img, (0, 0), s), dtype=np.uint8)


def color_jitter(img: U8, rng: np.random.Generator, cfg: AugmentConfig) -> U8:
    """torchvision's ColorJitter(brightness, contrast, hue) in a random order."""
    x = img.astype(np.float32) / 255.0
    for op in rng.permutation(3):
        if op == 0 and cfg.brightness > 0:
            x = x * rng.uniform(1 - cfg.brightness, 1 + cfg.brightness)
        elif op == 1 and cfg.contrast > 0:
            mean = float((x @ np.array([0.299, 0.587, 0.114], np.float32)).mean())
            f = rng.uniform(max(0.0, 1 - cfg.contrast), 1 + cfg.contrast)
            x = (x - mean) * f + mean
        elif op == 2 and cfg.hue > 0:
            hsv = cv2.cvtColor(np.clip(x, 0, 1), cv2.COLOR_RGB2HSV)  # H in [0, 360)
            hsv[..., 0] = (hsv[..., 0] + 360.0 * rng.uniform(-cfg.hue, cfg.hue)) % 360.0
            x = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
        x = np.clip(x, 0, 1)
    return (x * 255.0 + 0.5).astype(np.uint8)


def uniform_noise(img: U8, rng: np.random.Generator, cfg: AugmentConfig) -> U8:
    a = 255.0 * cfg.uniform_noise
    n = rng.uniform(-a, a, img.shape)
    return np.clip(img + n, 0, 255).astype(np.uint8)


def color_noise(img: U8, rng: np.random.Generator, cfg: AugmentConfig) -> U8:
    gains = 1.0 + rng.normal(0, cfg.color_noise, (1, 1, 3))
    return np.clip(img * gains, 0, 255).astype(np.uint8)


def _flip_events(ev: U8, mask: npt.NDArray[np.bool_], rng: np.random.Generator) -> U8:
    """Inside ``mask``: removes the events, or adds random ones of either polarity."""
    out = ev.copy()
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return out
    add = rng.random(idx.size) < 0.5
    levels = rng.choice(np.array([0, 63, 191, 255], np.uint8), idx.size)
    flat = out.reshape(-1)
    flat[idx] = np.where(add, levels, EVENT_BACKGROUND)
    return out


def event_noise(ev: U8, rng: np.random.Generator, cfg: AugmentConfig) -> U8:
    """EventNoise: adds or removes events at a fraction |N(0, σ)| of all pixels."""
    frac = min(0.5, abs(rng.normal(0, cfg.event_noise_sigma)))
    return _flip_events(ev, rng.random(ev.shape) < frac, rng)


def event_patch_noise(ev: U8, rng: np.random.Generator, cfg: AugmentConfig) -> U8:
    """EventPatchNoise: EventNoise inside a random quadrilateral."""
    h, w = ev.shape
    c = rng.uniform([0, 0], [w, h])
    r = rng.uniform(0.05, 0.3) * min(w, h)
    ang = np.sort(rng.uniform(0, 2 * np.pi, 4))
    pts = (c + r * rng.uniform(0.5, 1.5, (4, 1)) * np.stack([np.cos(ang), np.sin(ang)], 1)).astype(
        np.int32
    )
    poly = np.zeros((h, w), np.uint8)
    cv2.fillConvexPoly(poly, pts, 1)
    frac = min(0.9, abs(rng.normal(0, cfg.patch_noise_sigma)))
    return _flip_events(ev, (poly > 0) & (rng.random(ev.shape) < frac), rng)


def augment_rgb(img: U8, rng: np.random.Generator, cfg: AugmentConfig) -> U8:
    """H×W×3 RGB crop → augmented crop."""
    img = gaussian_blur(img, rng, cfg)
    if rng.random() < cfg.channel_prob:
        img = color_jitter(img, rng, cfg)
        img = uniform_noise(img, rng, cfg)
        img = color_noise(img, rng, cfg)
    return img


def augment_event(ev: U8, rng: np.random.Generator, cfg: AugmentConfig) -> U8:
    """H×W greyscale event crop (not yet folded) → folded, augmented, H×W×3."""
    if rng.random() < cfg.channel_prob:
        ev = event_noise(ev, rng, cfg)
        ev = event_patch_noise(ev, rng, cfg)
    ev = fold_polarity(ev)
    ev = gaussian_blur(ev, rng, cfg)
    return np.repeat(ev[..., None], 3, axis=2)
