"""fresh.train on a tiny fixture: samples, augmentations, and (with PyTorch) the loop,
checkpoint/resume, reproducibility and ONNX export with MC dropout.

The PyTorch tests skip where torch is not installed (CI installs no torch)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from fresh import dataset as ds
from fresh.cli import build_parser, main
from fresh.train import augment as aug
from fresh.train.data import (
    DetectorSamples,
    FrameCache,
    LandmarkSamples,
    find_sequences,
    gaussian_heatmaps,
)

W, H = 160, 144
K = np.array([[260.0, 0, 80.0], [0, 260.0, 72.0], [0, 0, 1]])
CUBE = np.array([[x, y, z] for x in (-20, 20) for y in (-20, 20) for z in (-20, 20)], float)


def _rot(axis: np.ndarray, ang: float) -> np.ndarray:
    rv = (axis / np.linalg.norm(axis) * ang).reshape(3, 1)
    return cv2.Rodrigues(rv)[0]


def make_fixture(root: Path, name: str, split: str, n: int = 6, seed: int = 0) -> Path:
    """A FRESH-layout sequence: a cube's faces drawn in grey, events on its edges."""
    rng = np.random.default_rng(seed)
    seq = root / name
    (seq / "frames").mkdir(parents=True)
    poses, kps = [], []
    for i in range(n):
        P = np.eye(4)
        P[:3, :3] = _rot(np.array([0.3, 1.0, 0.2]), 0.3 * i + seed)
        P[:3, 3] = [rng.uniform(-10, 10), rng.uniform(-10, 10), 200 + 10 * i]
        kp = ds.project(CUBE, P, K)
        rgb = np.zeros((H, W, 3), np.uint8)
        hull = cv2.convexHull(kp.astype(np.float32)).astype(np.int32)
        cv2.fillConvexPoly(rgb, hull, (180, 160, 140))
        ev = np.full((H, W), 127, np.uint8)
        cv2.polylines(ev, [hull], True, 255, 1)
        for x, y in kp:
            cv2.circle(rgb, (round(x), round(y)), 2, (255, 255, 255), -1)
        cv2.imwrite(str(seq / "frames" / f"{i:05d}_rgb.png"), rgb)
        cv2.imwrite(str(seq / "frames" / f"{i:05d}_event.png"), ev)
        poses.append(P)
        kps.append(kp)
    kp_all = np.stack(kps)
    labels = ds.Labels(
        landmarks_3d=CUBE,
        wireframe_points=CUBE,
        wireframe_faces=[np.array([0, 1, 3, 2])],
        K=K,
        filenames_rgb=[f"{i:05d}_rgb.png" for i in range(n)],
        filenames_event=[f"{i:05d}_event.png" for i in range(n)],
        camera_from_model=np.stack(poses),
        keypoints=kp_all,
        bbox=ds.bbox_from_keypoints(kp_all),
    )
    ds.write_labels(labels, seq / f"{split}.json")
    return seq


@pytest.fixture
def fixture_data(tmp_path: Path) -> tuple[Path, Path]:
    train = tmp_path / "train"
    make_fixture(train, "cube-train-0", "train", seed=0)
    make_fixture(train, "cube-train-1", "train", seed=1)
    val = make_fixture(tmp_path / "val", "cube-test-0", "test", seed=5)
    return train, val


# --------------------------------------------------------------------------- no torch


def test_heatmap_peak_at_point() -> None:
    hm = gaussian_heatmaps(np.array([[5.25, 7.0]]), 16, 2.0)
    assert hm.shape == (1, 16, 16)
    y, x = np.unravel_index(np.argmax(hm[0]), hm[0].shape)
    assert (x, y) == (5, 7) and hm[0, 7, 5] > 0.99


@pytest.mark.parametrize("channel", ["rgb", "event"])
def test_landmark_samples_keypoints_follow_pixels(
    fixture_data: tuple[Path, Path], channel: str
) -> None:
    """With rotation/translation/scale augmentation, the white corner dots of the RGB
    fixture are where the transformed keypoints say (one affine for both)."""
    train, _ = fixture_data
    seqs = find_sequences([train], "train")
    samples = LandmarkSamples(seqs, channel, size=64, sigma=2.0, augment=True, seed=3)
    samples.cfg = aug.AugmentConfig(blur_prob=0.0, channel_prob=0.0)
    for i in range(len(samples)):
        x, hm, kp = samples[i]
        assert x.shape == (3, 64, 64) and hm.shape == (8, 16, 16) and kp.shape == (8, 2)
        assert x.dtype == np.float32 and 0.0 <= x.min() and x.max() <= 1.0
        if channel == "rgb":
            inside = (kp >= 2).all(1) & (kp < 62).all(1)
            for px, py in np.rint(kp[inside]).astype(int):
                patch = x[:, py - 1 : py + 2, px - 1 : px + 2]
                assert patch.max() > 0.85  # a white dot (faces are ≤ 0.71)
        else:
            assert x.min() >= 127 / 255 - 1e-6  # folded events, grey padding


def test_samples_reproducible_from_seed(fixture_data: tuple[Path, Path]) -> None:
    train, _ = fixture_data
    seqs = find_sequences([train], "train")
    a = LandmarkSamples(seqs, "rgb", size=64, seed=7)[3]
    b = LandmarkSamples(seqs, "rgb", size=64, seed=7)[3]
    c = LandmarkSamples(seqs, "rgb", size=64, seed=8)[3]
    assert all(np.array_equal(u, v) for u, v in zip(a, b, strict=True))
    assert not np.array_equal(a[0], c[0])


def test_frame_cache_keeps_what_fits_and_samples_do_not_depend_on_it(
    fixture_data: tuple[Path, Path],
) -> None:
    train, _ = fixture_data
    seqs = find_sequences([train], "train")
    one = seqs[0].rgb(0).nbytes
    small = FrameCache(2 * one + 1)  # room for two frames
    none = FrameCache(0)
    a = [LandmarkSamples(seqs, "rgb", size=64, seed=7, cache=small)[i] for i in range(5)]
    b = [LandmarkSamples(seqs, "rgb", size=64, seed=7, cache=none)[i] for i in range(5)]
    c = [LandmarkSamples(seqs, "rgb", size=64, seed=7, cache=small)[i] for i in range(5)]
    for u, v, w in zip(a, b, c, strict=True):
        assert all(np.array_equal(p, q) for p, q in zip(u, v, strict=True))
        assert all(np.array_equal(p, q) for p, q in zip(u, w, strict=True))
    assert len(small) == 2 and small.used_bytes == 2 * one
    assert len(none) == 0 and none.used_bytes == 0
    with pytest.raises(ValueError, match="budget"):
        FrameCache(-1)


def test_one_frame_cache_serves_both_channels(fixture_data: tuple[Path, Path]) -> None:
    """Keys name the channel: an event dataset sharing a cache with an RGB one gets event
    frames (a key of (sequence, frame) alone handed it the RGB image)."""
    train, _ = fixture_data
    seqs = find_sequences([train], "train")
    shared = FrameCache(10**9)
    rgb = LandmarkSamples(seqs, "rgb", size=64, seed=7, cache=shared)
    ev = LandmarkSamples(seqs, "event", size=64, seed=7, cache=shared)
    alone = LandmarkSamples(seqs, "event", size=64, seed=7, cache=None)
    for i in range(3):
        rgb[i]
        assert all(np.array_equal(p, q) for p, q in zip(ev[i], alone[i], strict=True))
    assert len(shared) == 6


@pytest.mark.parametrize("channel", ["rgb", "event"])
@pytest.mark.parametrize("antialias", [False, True])
def test_training_crops_are_the_inference_crops(
    fixture_data: tuple[Path, Path], channel: str, antialias: bool
) -> None:
    """Without augmentation a training sample is the crop a deployed model is given."""
    import fresh.models as fm

    train, _ = fixture_data
    seqs = find_sequences([train], "train")
    s = LandmarkSamples(seqs, channel, size=32, augment=False, antialias=antialias)
    lab = seqs[0].labels
    for i in (0, 3):
        x, _, _ = s[i]
        img = seqs[0].rgb(i) if channel == "rgb" else seqs[0].event(i)
        crop, _ = fm.prepare_crop(
            img,
            lab.bbox[i],
            size=32,
            channel=channel,
            antialias=antialias,  # type: ignore[arg-type]
        )
        got = np.rint(x * 255).astype(np.uint8).transpose(1, 2, 0)
        np.testing.assert_array_equal(got, crop)


@pytest.mark.parametrize("channel", ["rgb", "event"])
@pytest.mark.parametrize("antialias", [False, True])
def test_detector_samples_are_the_detector_inputs(
    fixture_data: tuple[Path, Path], channel: str, antialias: bool
) -> None:
    """Without augmentation a detector sample is the letterboxed input fresh.models
    feeds a detector with the same metadata."""
    import fresh.models as fm

    train, _ = fixture_data
    seqs = find_sequences([train], "train")
    s = DetectorSamples(seqs, channel, size=64, augment=False, antialias=antialias)
    info = fm.ModelInfo("detector", channel, "cube", (64, 64), antialias=antialias)  # type: ignore[arg-type]
    for i in (0, 3):
        x = s[i][0]
        img = seqs[0].rgb(i) if channel == "rgb" else seqs[0].event(i)
        A = fm.letterbox_transform((img.shape[1], img.shape[0]), info.input_size)
        want = fm.warp_crop(img, A, info.input_size, channel=info.channel, antialias=antialias)
        np.testing.assert_array_equal(np.rint(x * 255).astype(np.uint8).transpose(1, 2, 0), want)


def test_detector_samples_centre(fixture_data: tuple[Path, Path]) -> None:
    train, _ = fixture_data
    seqs = find_sequences([train], "train")
    s = DetectorSamples(seqs, "event", size=64, augment=False)
    _, hm, wh, centre = s[0]
    lab = seqs[0].labels
    k = 64 / W
    box = lab.bbox[0]
    np.testing.assert_allclose(wh, [(box[2] - box[0]) * k, (box[3] - box[1]) * k], atol=1.0)
    y, xx = np.unravel_index(np.argmax(hm[0]), hm[0].shape)
    assert abs(xx - centre[0] / 4) <= 1 and abs(y - centre[1] / 4) <= 1


def test_event_augmentations(rng: np.random.Generator) -> None:
    ev = np.full((64, 64), 127, np.uint8)
    ev[10:20, 10] = 0
    cfg = aug.AugmentConfig(channel_prob=1.0, blur_prob=0.0, event_noise_sigma=0.2)
    out = aug.augment_event(ev, rng, cfg)
    assert out.shape == (64, 64, 3) and out.min() >= 127  # folded
    noisy = aug.event_noise(ev, np.random.default_rng(1), cfg)
    assert (noisy != ev).any()
    patch = aug.event_patch_noise(
        np.full((64, 64), 127, np.uint8),
        np.random.default_rng(2),
        aug.AugmentConfig(patch_noise_sigma=0.8),
    )
    assert (patch != 127).sum() > 0


def test_rgb_augmentations_change_the_image(rng: np.random.Generator) -> None:
    img = rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)
    cfg = aug.AugmentConfig(channel_prob=1.0, blur_prob=1.0)
    out = aug.augment_rgb(img, rng, cfg)
    assert out.shape == img.shape and out.dtype == np.uint8 and not np.array_equal(out, img)


def test_train_command_registered() -> None:
    parser = build_parser()
    args = parser.parse_args(["train", "export", "a.pt", "b.onnx", "--mc"])
    assert isinstance(args, argparse.Namespace) and args.mc


def test_train_without_torch_says_how_to_install(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    monkeypatch.setitem(sys.modules, "torch", None)
    code = main(["train", "export", str(tmp_path / "a.pt"), str(tmp_path / "b.onnx")])
    assert code == 1 and "pip install '.[train]'" in capsys.readouterr().err


# --------------------------------------------------------------------------- torch


def _config(train: Path, val: Path, out: Path, kind: str, channel: str = "event"):  # type: ignore[no-untyped-def]
    from fresh.train.trainer import Stage, TrainConfig

    return TrainConfig(
        kind=kind,
        channel=channel,
        target="cube",
        data=[str(train)],
        val=[str(val)],
        out=str(out),
        stages=[Stage(32, 2.0, 3), Stage(64, 1.5, 2)] if kind == "landmarks" else [Stage(64, 0, 4)],
        batch=2,
        seed=11,
        widths=[4, 8, 8, 8, 8],
        val_every=2,
        ckpt_every=1,
        val_frames=3,
        log_every=1,
    )


def test_landmark_training_resume_reproducible_and_export(
    fixture_data: tuple[Path, Path], tmp_path: Path
) -> None:
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnx")
    torch.set_num_threads(1)
    import fresh.models as fm
    from fresh.train.export import export_checkpoint
    from fresh.train.trainer import train

    train_dir, val = fixture_data
    full = train(_config(train_dir, val, tmp_path / "full", "landmarks"))
    # stop after 2 steps, resume: same weights as the uninterrupted run
    part = train(_config(train_dir, val, tmp_path / "part", "landmarks"), max_minutes=0.0)
    ck = torch.load(part, weights_only=False)
    assert ck["step"] == 1
    part = train(_config(train_dir, val, tmp_path / "part", "landmarks"), resume=True)
    a, b = torch.load(full, weights_only=False), torch.load(part, weights_only=False)
    assert a["step"] == b["step"] == 5
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    # --stop-after: a deterministic pause at a step, then the same end
    paused = train(_config(train_dir, val, tmp_path / "paused", "landmarks"), stop_after=3)
    assert torch.load(paused, weights_only=False)["step"] == 3
    paused = train(_config(train_dir, val, tmp_path / "paused", "landmarks"), resume=True)
    c = torch.load(paused, weights_only=False)
    assert c["step"] == 5
    for k in a["model"]:
        assert torch.equal(a["model"][k], c["model"][k]), k
    out = tmp_path / "full"
    assert (
        (out / "stage0.pt").is_file()
        and (out / "curves.csv").is_file()
        and (out / "log.jsonl").is_file()
    )
    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert any("val_median_px" in e for e in log)
    # best.pt: the checkpoint of the lowest validation median, marked in the log; the
    # resumed run picks the same one
    vals = [e for e in log if "val_median_px" in e]
    first_min = min(vals, key=lambda e: e["val_median_px"])
    best = torch.load(out / "best.pt", weights_only=False)
    assert best["step"] == first_min["step"] and first_min.get("best") is True
    assert [e["step"] for e in vals if e.get("best")][-1] == first_min["step"]
    best_part = torch.load(tmp_path / "part" / "best.pt", weights_only=False)
    assert best_part["step"] == best["step"]
    for k in best["model"]:
        assert torch.equal(best["model"][k], best_part["model"][k]), k

    det_path = export_checkpoint(full, tmp_path / "lm.onnx").path
    del det_path
    export_checkpoint(full, tmp_path / "lm-mc.onnx", mc=True)
    m = fm.LandmarkRegressor(tmp_path / "lm.onnx", threads=1)
    mc = fm.LandmarkRegressor(tmp_path / "lm-mc.onnx", threads=1)
    assert m.info.input_size == (64, 64) and m.info.num_landmarks == 8 and m.info.seed == 11
    assert mc.info.mc_dropout and not m.info.mc_dropout
    seq = ds.Sequence(val)
    img, box = seq.event(0), seq.labels.bbox[0]
    crops = np.repeat(m.preprocess(img, box)[0][None], 32, axis=0)
    h1, h2 = m.heatmaps(crops), m.heatmaps(crops)
    assert h1.tobytes() == h2.tobytes()  # deterministic twin: bit-identical
    assert all(np.array_equal(h1[0], h) for h in h1)
    hm = mc.heatmaps(crops)
    assert len({h.tobytes() for h in hm}) == 32  # MC samples differ
    # the deterministic twin equals PyTorch in eval mode with dropout off
    from fresh.train.export import load_checkpoint
    from fresh.train.nets import set_dropout_mode

    net, cfg, _ = load_checkpoint(full)
    set_dropout_mode(net, "off")
    with torch.no_grad():
        ref = net(torch.from_numpy(crops[:1].transpose(0, 3, 1, 2).astype(np.float32) / 255))
        assert cfg.loss == "dist"  # the exported maps are the spatial softmax of the logits
        ref = torch.softmax(ref.flatten(2), dim=2).reshape(ref.shape).numpy()
    np.testing.assert_allclose(h1[:1], ref, atol=1e-5)
    np.testing.assert_allclose(h1.sum(axis=(2, 3)), 1.0, atol=1e-4)


def test_validation_score_orders_log_entries() -> None:
    pytest.importorskip("torch")
    from fresh.train.trainer import validation_score

    assert validation_score({"step": 3, "loss": 1.0}) is None
    lo, hi = validation_score({"val_median_px": 4.0}), validation_score({"val_median_px": 5.0})
    assert lo is not None and hi is not None and lo < hi
    a = validation_score({"val_iou_success": 0.9, "val_mean_iou": 0.6})
    b = validation_score({"val_iou_success": 0.9, "val_mean_iou": 0.7})
    c = validation_score({"val_iou_success": 1.0, "val_mean_iou": 0.5})
    assert a is not None and b is not None and c is not None and c < b < a


def test_ema_weights_resume_and_export(fixture_data: tuple[Path, Path], tmp_path: Path) -> None:
    """--ema keeps a moving average of the weights and BatchNorm statistics: resuming
    reproduces it bit for bit, and export (and --init from the checkpoint) use it."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnx")
    torch.set_num_threads(1)
    from dataclasses import replace

    import fresh.models as fm
    from fresh.train.export import export_checkpoint, load_checkpoint
    from fresh.train.nets import set_dropout_mode
    from fresh.train.trainer import train

    train_dir, val = fixture_data

    def cfg(out: str):  # type: ignore[no-untyped-def]
        return replace(_config(train_dir, val, tmp_path / out, "landmarks"), ema=0.5)

    full = train(cfg("full"))
    part = train(cfg("part"), max_minutes=0.0)
    assert torch.load(part, weights_only=False)["ema_n"] == 1
    part = train(cfg("part"), resume=True)
    a, b = torch.load(full, weights_only=False), torch.load(part, weights_only=False)
    assert a["ema_n"] == 5 and a["config"]["ema"] == 0.5
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
        assert torch.equal(a["ema"][k], b["ema"][k]), k
    w = "backbone.stem.0.0.weight"
    assert not torch.equal(a["ema"][w], a["model"][w])  # an average, not the last step
    rm = "backbone.stem.0.1.running_mean"
    assert not torch.equal(a["ema"][rm], a["model"][rm])  # BatchNorm statistics too

    info = export_checkpoint(full, tmp_path / "lm.onnx")
    assert info.extra["ema"] == "0.5"
    net, _, _ = load_checkpoint(full)
    assert torch.equal(net.state_dict()[w], a["ema"][w])
    set_dropout_mode(net, "off")
    m = fm.LandmarkRegressor(tmp_path / "lm.onnx", threads=1)
    seq = ds.Sequence(val)
    crop = m.preprocess(seq.event(0), seq.labels.bbox[0])[0][None]
    with torch.no_grad():
        ref = net(torch.from_numpy(crop.transpose(0, 3, 1, 2).astype(np.float32) / 255))
        ref = torch.softmax(ref.flatten(2), dim=2).reshape(ref.shape).numpy()
    np.testing.assert_allclose(m.heatmaps(crop), ref, atol=1e-5)

    # a run --init'ed from the checkpoint starts from the average
    from fresh.train.trainer import TrainConfig, build_model, init_from

    fresh_net = build_model(TrainConfig.from_json(a["config"]), 8)
    init_from(fresh_net, full, torch.device("cpu"))
    assert torch.equal(fresh_net.state_dict()[w], a["ema"][w])


def test_ema_refuses_a_bad_decay_and_a_resume_without_average(
    fixture_data: tuple[Path, Path], tmp_path: Path
) -> None:
    pytest.importorskip("torch")
    from dataclasses import replace

    from fresh.exceptions import FreshValueError
    from fresh.train.trainer import train

    train_dir, val = fixture_data
    base = _config(train_dir, val, tmp_path / "run", "landmarks")
    for bad in (1.0, -0.1):
        with pytest.raises(FreshValueError, match="ema"):
            train(replace(base, ema=bad))
    train(base, max_minutes=0.0)
    with pytest.raises(FreshValueError, match="without --ema"):
        train(replace(base, ema=0.9), resume=True)
    averaged = replace(base, out=str(tmp_path / "averaged"), ema=0.9)
    train(averaged, max_minutes=0.0)
    with pytest.raises(FreshValueError, match="same --ema"):
        train(replace(averaged, ema=0.0), resume=True)


def test_export_names_training_sets_apart(tmp_path: Path) -> None:
    """fresh.train_data: sets of the same name under different parents stay apart."""
    pytest.importorskip("torch")
    from fresh.train.export import data_names

    a, b = tmp_path / "tumble-21" / "seq", tmp_path / "tumble-22" / "seq"
    assert data_names([str(a), str(b)]) == ["tumble-21/seq", "tumble-22/seq"]
    assert data_names([str(a)]) == ["seq"]
    assert data_names([str(tmp_path), str(a)]) == [tmp_path.name, "tumble-21/seq"]
    assert data_names([]) == []


def test_distribution_loss_soft_argmax_and_minimum() -> None:
    torch = pytest.importorskip("torch")
    from fresh.train.trainer import heatmap_decoding, landmark_loss, soft_argmax

    # a sharp peak at cell (5, 3) of an 8×12 map: the soft-argmax is that cell
    logits = torch.full((1, 2, 8, 12), -50.0)
    logits[0, 0, 3, 5] = 50.0
    logits[0, 1, 6, 10] = 50.0
    _, xy = soft_argmax(logits)
    torch.testing.assert_close(xy[0], torch.tensor([[5.0, 3.0], [10.0, 6.0]]))
    # the loss is smaller for logits that put the mass at the keypoint than elsewhere
    kp = torch.tensor([[[5.0, 3.0], [10.0, 6.0]]])
    gy, gx = torch.meshgrid(torch.arange(8.0), torch.arange(12.0), indexing="ij")
    target = torch.stack(
        [torch.exp(-((gx - x) ** 2 + (gy - y) ** 2) / (2 * 1.5**2)) for x, y in kp[0]]
    )[None]
    good = landmark_loss(torch.log(target + 1e-9), target, kp, "dist")
    bad = landmark_loss(torch.log(target.flip(3) + 1e-9), target, kp, "dist")
    assert float(good) < float(bad)
    assert float(landmark_loss(target, target, kp, "mse")) == 0.0
    with pytest.raises(ValueError, match="dist or mse"):
        landmark_loss(target, target, kp, "l2")
    # the decoding each loss's exported maps declare (fresh.refine)
    assert heatmap_decoding("dist") == "local" and heatmap_decoding("mse") == "quarter"


def test_detector_training_and_export(fixture_data: tuple[Path, Path], tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnx")
    torch.set_num_threads(1)
    import fresh.models as fm
    from fresh.train.export import export_checkpoint
    from fresh.train.trainer import train

    train_dir, val = fixture_data
    cfg = _config(train_dir, val, tmp_path / "det", "detector")
    cfg.antialias = True
    last = train(cfg)
    info = export_checkpoint(last, tmp_path / "det.onnx")
    assert info.kind == "detector" and info.input_size == (64, 64) and info.antialias
    assert export_checkpoint(tmp_path / "det" / "best.pt", tmp_path / "best.onnx").kind == (
        "detector"
    )
    d = fm.Detector(tmp_path / "det.onnx", threads=1)
    assert d.info.antialias
    det = d.detect(ds.Sequence(val).event(0))
    assert det.boxes.shape == (1, 4) and 0 <= det.score <= 1
    with pytest.raises(ValueError, match="no MC"):
        export_checkpoint(last, tmp_path / "x.onnx", mc=True)


@pytest.mark.parametrize("kind", ["landmarks", "detector"])
@pytest.mark.filterwarnings("ignore:precision bf16. this CPU:UserWarning")  # CPUs without AMX
def test_bf16_training_is_reproducible_and_keeps_float32_weights(
    fixture_data: tuple[Path, Path], tmp_path: Path, kind: str
) -> None:
    """bfloat16 autocast: the weights stay float32, a rerun is bit-identical, and the
    result differs from the float32 run's (the autocast took effect)."""
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)
    from fresh.train.trainer import train

    train_dir, val = fixture_data
    runs = {}
    for name, precision in (("a", "bf16"), ("b", "bf16"), ("f", "fp32")):
        cfg = _config(train_dir, val, tmp_path / name, kind)
        cfg.precision = precision
        runs[name] = torch.load(train(cfg), weights_only=False)["model"]
    a, b, f = runs["a"], runs["b"], runs["f"]
    assert all(v.dtype != torch.bfloat16 for v in a.values())
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert any(v.is_floating_point() and not torch.equal(v, f[k]) for k, v in a.items())


def test_precision_auto_picks_bf16_only_where_it_is_native(
    fixture_data: tuple[Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """auto: bf16 on a CPU with AMX or AVX-512 BF16, fp32 elsewhere, recorded in the
    run's config; bf16 asked for on a CPU that emulates it runs, with a warning."""
    torch = pytest.importorskip("torch")
    from fresh.train import trainer

    cpu = torch.device("cpu")
    for amx, avx in ((False, False), (True, False), (False, True)):
        monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda v=amx: v, raising=False)
        monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda v=avx: v, raising=False)
        native = amx or avx
        assert trainer.native_bf16(cpu) is native
        assert trainer.resolve_precision("auto", cpu) == ("bf16" if native else "fp32", None)
        got, warning = trainer.resolve_precision("bf16", cpu)
        assert got == "bf16" and (warning is None) is native
        assert trainer.resolve_precision("fp32", cpu) == ("fp32", None)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False, raising=False)
    train_dir, val = fixture_data
    cfg = _config(train_dir, val, tmp_path / "auto", "landmarks")
    cfg.precision = "auto"  # the probes say: emulated
    trainer.train(cfg)
    assert json.loads((tmp_path / "auto" / "config.json").read_text())["precision"] == "fp32"
    cfg = _config(train_dir, val, tmp_path / "emulated", "landmarks")
    cfg.precision = "bf16"
    with pytest.warns(UserWarning, match="bfloat16 is emulated"):
        trainer.train(cfg)
    log = (tmp_path / "emulated" / "log.jsonl").read_text()
    assert '"event": "warning"' in log and "emulated" in log


def test_training_refuses_an_unknown_precision(
    fixture_data: tuple[Path, Path], tmp_path: Path
) -> None:
    pytest.importorskip("torch")
    from fresh.exceptions import FreshValueError
    from fresh.train.trainer import train

    train_dir, val = fixture_data
    cfg = _config(train_dir, val, tmp_path / "x", "landmarks")
    cfg.precision = "fp16"
    with pytest.raises(FreshValueError, match="precision must be one of fp32, bf16, auto"):
        train(cfg)
    assert not (tmp_path / "x" / "last.pt").exists()


def test_stride_2_heatmaps_train_export_and_decode(
    fixture_data: tuple[Path, Path], tmp_path: Path
) -> None:
    """--heatmap-stride 2: maps of size/2, written into the metadata, decoded by the
    runtime at 2 px per cell; a run started from a stride-4 checkpoint (--init) takes
    every tensor but the new decoder stage and the head."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnx")
    torch.set_num_threads(1)
    import fresh.models as fm
    from fresh.exceptions import FreshValueError
    from fresh.train.export import export_checkpoint, load_checkpoint
    from fresh.train.nets import set_dropout_mode
    from fresh.train.trainer import train

    train_dir, val = fixture_data
    s4 = train(_config(train_dir, val, tmp_path / "s4", "landmarks"))
    cfg = _config(train_dir, val, tmp_path / "s2", "landmarks")
    cfg.heatmap_stride, cfg.init, cfg.antialias = 2, str(s4), True
    s2 = train(cfg)
    log = [json.loads(line) for line in (tmp_path / "s2" / "log.jsonl").read_text().splitlines()]
    init = next(e for e in log if e.get("event") == "init")
    assert init["new"] and all(k.startswith(("backbone.dm1.", "head.")) for k in init["new"])
    assert any(k.startswith("backbone.dm1.") for k in init["new"])
    # all but the head's weight (its input is now the stride-2 stage; the bias fits)
    assert init["loaded"] == len(torch.load(s4, weights_only=False)["model"]) - 1

    info = export_checkpoint(s2, tmp_path / "s2.onnx")
    assert info.heatmap_stride == 2 and "stride=2" in info.recipe and info.antialias
    # the export names the run it was started from, and counts the steps of both
    s4_steps = int(torch.load(s4, weights_only=False)["step"])
    lineage = json.loads(info.extra["init_lineage"])
    assert [e["run"] for e in lineage] == ["s4"] and lineage[0]["steps"] == s4_steps
    assert lineage[0]["data"] == [train_dir.name] and not lineage[0]["antialias"]
    assert int(info.extra["total_steps"]) == int(info.extra["trained_steps"]) + s4_steps
    assert "init_lineage" not in export_checkpoint(s4, tmp_path / "s4.onnx").extra
    # a fine-tune of the fine-tune keeps the whole chain, oldest first
    cfg3 = _config(train_dir, val, tmp_path / "s2b", "landmarks")
    cfg3.heatmap_stride, cfg3.init, cfg3.antialias = 2, str(s2), True
    chain = json.loads(export_checkpoint(train(cfg3), tmp_path / "s2b.onnx").extra["init_lineage"])
    assert [e["run"] for e in chain] == ["s4", "s2"] and chain[1]["antialias"]
    m = fm.LandmarkRegressor(tmp_path / "s2.onnx", threads=1)
    assert m.info.heatmap_stride == 2 and m.info.antialias  # its crops are antialiased
    seq = ds.Sequence(val)
    img, box = seq.event(0), seq.labels.bbox[0]
    crop, A = m.preprocess(img, box)
    hm = m.heatmaps(crop[None])
    assert hm.shape == (1, 8, 32, 32)
    net, _, _ = load_checkpoint(s2)
    set_dropout_mode(net, "off")
    with torch.no_grad():
        ref = net(torch.from_numpy(crop[None].transpose(0, 3, 1, 2).astype(np.float32) / 255))
        ref = torch.softmax(ref.flatten(2), dim=2).reshape(ref.shape).numpy()
    np.testing.assert_allclose(hm, ref, atol=1e-5)
    # keypoints: the decoded cells times 2, through the inverse crop transform; a
    # dist-loss net declares the decoding matched to it (the maps' local centre of mass)
    assert info.refine == "local" and m.refine == "local"
    xy, _ = fm.decode_heatmaps(hm[0], "local")
    kp = m.predict(img, box).keypoints
    np.testing.assert_allclose(kp, fm.transform_points(fm.invert_affine(A), xy * 2), atol=1e-6)

    bad = _config(train_dir, val, tmp_path / "bad", "landmarks")
    bad.init = str(tmp_path / "missing.pt")
    with pytest.raises(FreshValueError, match="no such checkpoint"):
        train(bad)
    bad.init, bad.heatmap_stride = None, 8
    with pytest.raises(FreshValueError, match="heatmap stride must be 2 or 4"):
        train(bad)


def test_module_path_of_exported_nodes() -> None:
    pytest.importorskip("torch")
    from fresh.train.onnx_init import module_path

    assert module_path("/net/backbone/stem.0/stem.0.0/Conv") == "net.backbone.stem.0.0"
    assert module_path("/net/backbone/d2/conv/conv.1/conv.1.0/Conv") == "net.backbone.d2.conv.1.0"
    assert module_path("/net/head/Conv") == "net.head"
    assert module_path("/Conv") == "" and module_path("") == ""


def test_conv_weights_from_constants_and_identity_chains(tmp_path: Path) -> None:
    """Weights held by Constant nodes or reached through Identity chains (other exporters'
    graphs) are read like initializers; a Conv whose weight is computed is left out."""
    pytest.importorskip("torch")
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper, numpy_helper

    from fresh.train.onnx_init import _conv_weights

    rng = np.random.default_rng(3)
    w1 = rng.standard_normal((4, 3, 3, 3)).astype(np.float32)
    b1 = rng.standard_normal(4).astype(np.float32)
    w2 = rng.standard_normal((2, 4, 1, 1)).astype(np.float32)
    nodes = [
        helper.make_node("Identity", ["w1_init"], ["w1_a"]),
        helper.make_node("Identity", ["w1_a"], ["w1"]),
        helper.make_node("Constant", [], ["b1"], value=numpy_helper.from_array(b1)),
        helper.make_node("Conv", ["x", "w1", "b1"], ["y1"], name="/net/stem/Conv", pads=[1] * 4),
        helper.make_node("Constant", [], ["w2"], value=numpy_helper.from_array(w2)),
        helper.make_node("Conv", ["y1", "w2"], ["y2"], name="/net/head/Conv"),
        helper.make_node("Mul", ["w2", "w2"], ["w3"]),
        helper.make_node("Conv", ["y1", "w3"], ["y3"], name="/net/aux/Conv"),
    ]
    g = helper.make_graph(
        nodes,
        "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, 8, 8])],
        [
            helper.make_tensor_value_info("y2", TensorProto.FLOAT, None),
            helper.make_tensor_value_info("y3", TensorProto.FLOAT, None),
        ],
        initializer=[numpy_helper.from_array(w1, "w1_init")],
    )
    path = tmp_path / "g.onnx"
    onnx.save(helper.make_model(g), str(path))
    got = _conv_weights(path)
    assert [p for p, _, _ in got] == ["net.stem", "net.head"]
    assert np.array_equal(got[0][1], w1) and got[0][2] is not None
    assert np.array_equal(got[0][2], b1)
    assert np.array_equal(got[1][1], w2) and got[1][2] is None


def test_init_from_exported_onnx(fixture_data: tuple[Path, Path], tmp_path: Path) -> None:
    """--init MODEL.onnx: the convolutions of an exported model (BatchNorms folded into
    them) set every tensor of the same network; the inference-mode function equals the
    checkpoint's, and after calibration training-mode batch statistics match it too.
    The export records what a fine-tune from it needs for its lineage."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnx")
    torch.set_num_threads(1)
    from fresh.exceptions import FreshValueError
    from fresh.train.export import export_checkpoint, load_checkpoint
    from fresh.train.nets import set_dropout_mode
    from fresh.train.onnx_init import calibrate_batchnorm, init_from_onnx
    from fresh.train.trainer import build_model, train

    train_dir, val = fixture_data
    cfg = _config(train_dir, val, tmp_path / "base", "landmarks")
    ck = train(cfg)
    export_checkpoint(ck, tmp_path / "base.onnx")
    export_checkpoint(ck, tmp_path / "base-mc.onnx", mc=True)
    ref, _, src = load_checkpoint(ck)
    set_dropout_mode(ref, "off")
    x = torch.rand(4, 3, 64, 64, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        want = ref(x)
    for f in ("base.onnx", "base-mc.onnx"):  # the MC variant carries the same weights
        net = build_model(cfg, 8)
        loaded, new, lineage, bns = init_from_onnx(net, tmp_path / f)
        assert new == [] and loaded == len(src["model"])
        assert len(bns) == sum(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules())
        set_dropout_mode(net, "off")
        net.eval()
        with torch.no_grad():
            torch.testing.assert_close(net(x), want, atol=1e-5, rtol=1e-4)
        assert calibrate_batchnorm(net, [x[:2], x[2:]], bns) == 4
        with torch.no_grad():
            torch.testing.assert_close(net(x), want, atol=1e-5, rtol=1e-4)  # unchanged
            net.train()  # batch statistics of x: now those the BatchNorms were set to
            torch.testing.assert_close(net(x), want, atol=1e-4, rtol=1e-3)
        assert lineage[-1]["run"] == f and lineage[-1]["data"] == [train_dir.name]
        assert lineage[-1]["stages"] == [[32, 2.0, 3, 0.002], [64, 1.5, 2, 0.002]]
        assert lineage[-1]["steps"] == int(src["step"])

    # through the trainer: calibrated before the first step, lineage exported
    ft = _config(train_dir, val, tmp_path / "ft", "landmarks")
    ft.init = str(tmp_path / "base.onnx")
    out = train(ft)
    log = [json.loads(line) for line in (tmp_path / "ft" / "log.jsonl").read_text().splitlines()]
    assert next(e for e in log if e.get("event") == "init")["new"] == []
    cal = next(e for e in log if e.get("event") == "calibrate")
    assert cal["samples"] == 4 * ft.batch and cal["batchnorms"] > 0
    info = export_checkpoint(out, tmp_path / "ft.onnx")
    assert [e["run"] for e in json.loads(info.extra["init_lineage"])] == ["base.onnx"]
    assert int(info.extra["total_steps"]) == 2 * int(src["step"])

    # weights without fresh's metadata still load; the lineage names the file alone
    import onnx

    bare = onnx.load(str(tmp_path / "base.onnx"))
    del bare.metadata_props[:]
    onnx.save(bare, str(tmp_path / "bare.onnx"))
    _, new, lineage, _ = init_from_onnx(build_model(cfg, 8), tmp_path / "bare.onnx")
    assert new == [] and [(e["run"], e["steps"]) for e in lineage] == [("bare.onnx", 0)]

    # a network of other widths shares no convolution shape; a file that is not ONNX
    other = _config(train_dir, val, tmp_path / "o", "landmarks")
    other.widths = [6, 10, 12, 12, 12]
    with pytest.raises(FreshValueError, match="no convolution of the model matches"):
        init_from_onnx(build_model(other, 8), tmp_path / "base.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(FreshValueError, match="not a readable ONNX model"):
        init_from_onnx(build_model(cfg, 8), tmp_path / "junk.onnx")


def test_validation_leaves_out_psi_frames(fixture_data: tuple[Path, Path]) -> None:
    """Validation reads only the frames outside the sequence's periods (harsh lighting,
    low motion), however many frames it may draw."""
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)
    from fresh.train.trainer import build_model, validate

    _, val = fixture_data
    ds.write_periods(ds.Periods(harsh_lighting=[(1, 2)], low_motion=[(4, 4)]), val / "periods.json")
    read: list[int] = []

    class Recording(ds.Sequence):
        def event(self, i: int) -> np.ndarray:  # type: ignore[override]
            read.append(int(i))
            return super().event(i)

    seq = Recording(val)
    cfg = _config(val, val, val, "landmarks")
    cfg.val_frames = 100
    out = validate(build_model(cfg, 8), cfg, [seq], 32, torch.device("cpu"))
    assert set(read) == {0, 3, 5}
    assert np.isfinite(out["val_median_px"])


def test_training_refuses_validation_without_clean_frames(
    fixture_data: tuple[Path, Path], tmp_path: Path
) -> None:
    """Validation sequences whose every frame is inside a period fail at the start, with a
    message, instead of at the first validation hours later."""
    pytest.importorskip("torch")
    from fresh.exceptions import FreshValueError
    from fresh.train.trainer import train

    train_dir, val = fixture_data
    ds.write_periods(ds.Periods(harsh_lighting=[(0, 3)], low_motion=[(4, 5)]), val / "periods.json")
    with pytest.raises(FreshValueError, match="every frame of the validation sequences"):
        train(_config(train_dir, val, tmp_path / "run", "landmarks"))
    assert not (tmp_path / "run" / "last.pt").exists()
