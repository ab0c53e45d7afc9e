"""MC dropout on the head (fresh.mc_head): masks as a graph input, the deterministic
twin as the mask of ones, seeded samples, and the contract checks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("onnx")

from fresh import models as fm
from fresh.mc_head import write_head_mc

BOX = [300.0, 250.0, 500.0, 450.0]


@pytest.fixture(scope="module")
def twins(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[fm.LandmarkRegressor, fm.LandmarkRegressor]:
    det = fm.load_default("proc-satty", "rgb", "landmarks", threads=1)
    assert isinstance(det, fm.LandmarkRegressor) and det.mask_shape is None
    out = tmp_path_factory.mktemp("mc-head") / "rgb-head-mc.onnx"
    mc = fm.LandmarkRegressor(write_head_mc(det.path, out), threads=1)
    return det, mc


def image() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 255, (720, 800, 3), dtype=np.uint8)


def test_the_mask_of_ones_is_the_deterministic_twin(
    twins: tuple[fm.LandmarkRegressor, fm.LandmarkRegressor],
) -> None:
    det, mc = twins
    assert mc.info.mc_dropout and mc.info.mc_mask == "input" and mc.info.mc_rate == 0.1
    crop = det.preprocess(image(), BOX)[0][None]
    assert np.array_equal(det.heatmaps(crop), mc.heatmaps(crop))
    kp, samples = mc.predict_with_mc(image(), BOX, 8, seed=3)
    assert np.array_equal(kp.keypoints, det.predict(image(), BOX).keypoints)
    assert samples.samples.shape == (8, det.info.num_landmarks, 2)
    assert np.array_equal(samples.samples, mc.predict_mc(image(), BOX, 8, seed=3).samples)
    other = mc.predict_mc(image(), BOX, 8, seed=4).samples
    assert not np.array_equal(samples.samples, other)
    assert np.ptp(samples.samples, axis=0).max() > 0  # the samples differ


def test_masks_drop_p_of_the_features(
    twins: tuple[fm.LandmarkRegressor, fm.LandmarkRegressor],
) -> None:
    _, mc = twins
    m = mc.masks(16, seed=1)
    assert m.shape == (16, *mc.mask_shape) and m.dtype == np.float32  # type: ignore[misc]
    assert set(np.unique(m).tolist()) == {0.0, np.float32(1 / 0.9)}
    dropped = float(np.mean(m == 0))
    sigma = np.sqrt(0.1 * 0.9 / m.size)
    assert abs(dropped - 0.1) < 4 * sigma, dropped
    assert np.array_equal(m, mc.masks(16, seed=1))


MASK64 = (1 << 64) - 1


def xoshiro_masks(seed: int, n: int, rate: float) -> np.ndarray:
    """The oracle of the masks, in pure Python from the generators' published
    definitions: SplitMix64 seeds xoshiro256++ (Blackman and Vigna), each 64-bit output
    gives four 16-bit lanes, low bits first; a lane below round((1 − p)·2¹⁶) keeps its
    value, scaled by 1/(1 − p)."""

    def rotl(x: int, k: int) -> int:
        return ((x << k) | (x >> (64 - k))) & MASK64

    x = seed

    def splitmix() -> int:
        nonlocal x
        x = (x + 0x9E3779B97F4A7C15) & MASK64
        z = x
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
        return z ^ (z >> 31)

    s = [splitmix() for _ in range(4)]
    below = round((1 - rate) * 65536)
    out = []
    while len(out) < n:
        result = (rotl((s[0] + s[3]) & MASK64, 23) + s[0]) & MASK64
        t = (s[1] << 17) & MASK64
        s[2] ^= s[0]
        s[3] ^= s[1]
        s[1] ^= s[2]
        s[0] ^= s[3]
        s[2] ^= t
        s[3] = rotl(s[3], 45)
        out += [(result >> (16 * j)) & 0xFFFF for j in range(4)]
    kept = np.array(out[:n]) < below
    return np.where(kept, np.float32(1.0 / (1.0 - rate)), np.float32(0.0)).astype(np.float32)


def test_masks_are_the_reference_generators_stream() -> None:
    from fresh import _fresh

    for seed, n, rate in ((0, 37, 0.1), (12345, 1000, 0.5), (2**64 - 1, 5, 0.25)):
        got = _fresh.geometry_dropout_masks(1, n, rate, seed)
        assert got.shape == (1, n) and got.dtype == np.float32
        assert np.array_equal(got[0], xoshiro_masks(seed, n, rate)), seed
    ones = _fresh.geometry_dropout_masks(2, 6, 0.1, 9, ones=1)
    assert ones.shape == (3, 6) and (ones[0] == 1).all()
    assert np.array_equal(ones[1:].ravel(), xoshiro_masks(9, 12, 0.1))
    for bad in (0.0, 1.0, float("nan")):
        with pytest.raises(ValueError, match="rate"):
            _fresh.geometry_dropout_masks(1, 4, bad, 0)
    with pytest.raises(ValueError, match="2\\^34"):
        _fresh.geometry_dropout_masks(2**40, 2**40, 0.1, 0)


def test_one_run_gives_the_keypoints_and_the_samples(
    twins: tuple[fm.LandmarkRegressor, fm.LandmarkRegressor],
) -> None:
    det, mc = twins
    m = mc.masks(5, seed=3, ones=1)
    assert m.shape == (6, *mc.mask_shape) and (m[0] == 1).all()  # type: ignore[misc]
    assert np.array_equal(m[1:], mc.masks(5, seed=3))
    assert mc.is_mask_input_twin_of(det)
    assert not det.is_mask_input_twin_of(mc) and not mc.is_mask_input_twin_of(mc)
    other = fm.load_default("proc-satty", "event", "landmarks", threads=1)
    assert isinstance(other, fm.LandmarkRegressor) and not mc.is_mask_input_twin_of(other)
    with pytest.raises(fm.FreshValueError, match="seed must be >= 0"):
        mc.masks(2, seed=-1)


def test_the_contract_checks_the_mask_input(
    tmp_path: Path, twins: tuple[fm.LandmarkRegressor, fm.LandmarkRegressor]
) -> None:
    det, mc = twins
    with pytest.raises(fm.ModelContractError, match="expected one input"):
        fm.LandmarkRegressor(mc.path, metadata={**mc.info.to_json(), "mc_mask": "graph"})
    with pytest.raises(fm.ModelContractError, match="'mask'"):
        fm.LandmarkRegressor(
            det.path, metadata={**det.info.to_json(), "mc_dropout": True, "mc_mask": "input"}
        )
    with pytest.raises(fm.ModelContractError, match="mask input"):
        det.masks(4)
    with pytest.raises(fm.ModelContractError, match="mc_mask = input"):
        det.predict_with_mc(image(), BOX)
    with pytest.raises(fm.FreshValueError, match="deterministic landmark model"):
        write_head_mc(mc.path, tmp_path / "again.onnx")


def test_the_shipped_head_twins_are_what_the_script_makes(tmp_path: Path) -> None:
    """scripts/make_head_mc.py (fresh.mc_head) remakes every shipped head twin byte for
    byte from its deterministic model."""
    heads = [m for m in fm.list_default() if m.kind == "landmarks" and m.mc_mask == "input"]
    assert {m.channel for m in heads} == {"rgb", "event"}
    for m in heads:
        assert m.path is not None and m.mc_dropout
        src = m.path.with_name(m.path.name.replace("-landmarks-mc-head.onnx", "-landmarks.onnx"))
        again = write_head_mc(src, tmp_path / m.path.name, rate=m.mc_rate)
        assert again.read_bytes() == m.path.read_bytes(), m.path.name


def test_the_pipeline_picks_the_twin_asked_for() -> None:
    from fresh.pipeline import PipelineModels

    head = PipelineModels.default("proc-satty", threads=1)
    trained = PipelineModels.default("proc-satty", threads=1, mc_dropout="trained")
    for models, mask in ((head, "input"), (trained, "graph")):
        for net in (models.landmarks_rgb_mc, models.landmarks_event_mc):
            assert net is not None and net.info.mc_mask == mask
    with pytest.raises(fm.FreshValueError, match="head or trained"):
        fm.pick_mc(fm.list_default(), "stem")
