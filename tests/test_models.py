"""fresh.models: the ONNX contract, crops and their inverse, decoding, MC dropout.

The ONNX graphs are built here with the ``onnx`` helper API (no PyTorch).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

import fresh.geometry as g  # noqa: E402
import fresh.models as fm  # noqa: E402

SIZE = 32
STRIDE = 4
Z = 5


def _save(graph: object, path: Path, meta: dict[str, str] | None) -> Path:
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    if meta:
        helper.set_model_props(model, meta)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def landmark_graph(z: int = Z, size: int = SIZE, rank: int = 4, mc: bool = False) -> object:
    """image (N,3,S,S) → mean over channels → AveragePool(stride) → Z copies (Conv 1×1).

    With ``mc`` an explicit dropout mask (RandomUniformLike → Less → Cast → Mul → scale,
    p = 0.5) follows the pooling, the way fresh exports its MC models.
    """
    shape: list[object] = ["N", 3, size, size] if rank == 4 else [3, size, size]
    x = helper.make_tensor_value_info("image", TensorProto.FLOAT, shape)
    y = helper.make_tensor_value_info(
        "heatmaps", TensorProto.FLOAT, ["N", z, size // STRIDE, size // STRIDE]
    )
    w = numpy_helper.from_array(np.full((z, 3, 1, 1), 1 / 3, np.float32), "w")
    inits = [w]
    nodes = []
    src = "image"
    if rank == 3:  # no batch dimension: unsqueeze it inside the graph
        inits.append(numpy_helper.from_array(np.array([0], np.int64), "ax0"))
        nodes.append(helper.make_node("Unsqueeze", ["image", "ax0"], ["image4"]))
        src = "image4"
    nodes.append(
        helper.make_node(
            "AveragePool",
            [src],
            ["pooled"],
            kernel_shape=[STRIDE, STRIDE],
            strides=[STRIDE, STRIDE],
        )
    )
    src = "pooled"
    if mc:
        keep = numpy_helper.from_array(np.array(0.5, np.float32), "keep")
        scale = numpy_helper.from_array(np.array(2.0, np.float32), "scale")
        inits += [keep, scale]
        nodes += [
            helper.make_node("RandomUniformLike", ["pooled"], ["u"]),
            helper.make_node("Less", ["u", "keep"], ["m"]),
            helper.make_node("Cast", ["m"], ["mf"], to=TensorProto.FLOAT),
            helper.make_node("Mul", ["pooled", "mf"], ["dropped"]),
            helper.make_node("Mul", ["dropped", "scale"], ["rescaled"]),
        ]
        src = "rescaled"
    nodes.append(helper.make_node("Conv", [src, "w"], ["heatmaps"]))
    return helper.make_graph(nodes, "landmarks", [x], [y], inits)


def detector_graph(
    size: tuple[int, int] = (64, 64), box: tuple[float, ...] = (8, 16, 40, 48), nhwc: bool = False
) -> object:
    """image → boxes (N,1,4) = a constant box, scores (N,1) = mean intensity."""
    h, w = size
    shape: list[object] = ["N", h, w, 3] if nhwc else ["N", 3, h, w]
    x = helper.make_tensor_value_info("image", TensorProto.FLOAT, shape)
    b = helper.make_tensor_value_info("boxes", TensorProto.FLOAT, ["N", 1, 4])
    s = helper.make_tensor_value_info("scores", TensorProto.FLOAT, ["N", 1])
    inits = [
        numpy_helper.from_array(np.array(box, np.float32).reshape(1, 1, 4), "box"),
        numpy_helper.from_array(np.array([-1, 1], np.int64), "shape_s"),
        numpy_helper.from_array(np.zeros((1, 1, 4), np.float32), "zero4"),
    ]
    nodes = [
        helper.make_node("ReduceMean", ["image"], ["m"], axes=[1, 2, 3], keepdims=1),
        helper.make_node("Reshape", ["m", "shape_s"], ["scores"]),
        helper.make_node("Unsqueeze", ["scores", "ax"], ["s3"]),
        helper.make_node("Mul", ["s3", "zero4"], ["z3"]),
        helper.make_node("Add", ["z3", "box"], ["boxes"]),
    ]
    inits.append(numpy_helper.from_array(np.array([2], np.int64), "ax"))
    return helper.make_graph(nodes, "detector", [x], [b, s], inits)


def lm_meta(z: int = Z, mc: bool = False, channel: str = "rgb") -> dict[str, str]:
    info = fm.ModelInfo(
        kind="landmarks",
        channel=channel,  # type: ignore[arg-type]
        target="toy",
        input_size=(SIZE, SIZE),
        num_landmarks=z,
        heatmap_stride=STRIDE,
        mc_dropout=mc,
        mc_samples=32,
        recipe="test",
        seed=1,
    )
    return info.to_metadata()


@pytest.fixture
def lm_path(tmp_path: Path) -> Path:
    return _save(landmark_graph(), tmp_path / "lm.onnx", lm_meta())


# --------------------------------------------------------------------------- contract


def test_metadata_round_trip(lm_path: Path) -> None:
    info = fm.read_info(lm_path)
    assert info.kind == "landmarks" and info.channel == "rgb" and info.target == "toy"
    assert info.num_landmarks == Z and info.input_size == (SIZE, SIZE)
    assert info.heatmap_stride == STRIDE and info.pad_value == 0 and info.seed == 1
    assert fm.ModelInfo.from_mapping(info.to_json()) == info
    without_pad = {k: v for k, v in info.to_json().items() if k != "pad_value"}
    ev = fm.ModelInfo.from_mapping({**without_pad, "channel": "event"})
    assert ev.pad_value == 127


def test_detector_metadata_leaves_out_heatmap_facts(tmp_path: Path) -> None:
    det = fm.ModelInfo(kind="detector", channel="event", target="toy", input_size=(64, 64))
    meta, side = det.to_metadata(), det.to_json()
    for k in fm.HEATMAP_FIELDS:
        assert fm.METADATA_PREFIX + k not in meta and k not in side
    assert fm.ModelInfo.from_mapping(meta) == det == fm.ModelInfo.from_mapping(side)
    # a detector file written with them (as earlier fresh did) reads the same
    legacy = {**meta, "fresh.heatmap_stride": "4", "fresh.refine": "quarter"}
    assert fm.ModelInfo.from_mapping(legacy) == det
    p = _save(detector_graph(), tmp_path / "det.onnx", meta)
    assert fm.read_info(p) == det


def test_missing_metadata_is_named(tmp_path: Path) -> None:
    p = _save(landmark_graph(), tmp_path / "bare.onnx", None)
    with pytest.raises(fm.ModelContractError, match="missing metadata"):
        fm.LandmarkRegressor(p, threads=1)


def test_missing_key_is_named(tmp_path: Path) -> None:
    meta = lm_meta()
    del meta["fresh.num_landmarks"]
    p = _save(landmark_graph(), tmp_path / "nokey.onnx", meta)
    with pytest.raises(fm.ModelContractError, match=r"fresh\.num_landmarks is missing"):
        fm.LandmarkRegressor(p, threads=1)


def test_sidecar_describes_a_bare_model(tmp_path: Path) -> None:
    p = _save(landmark_graph(), tmp_path / "bare.onnx", None)
    side = {k.removeprefix("fresh."): v for k, v in lm_meta().items()}
    (tmp_path / "bare.onnx.json").write_text(json.dumps(side))
    m = fm.LandmarkRegressor(p, threads=1)
    assert m.info.num_landmarks == Z


def test_wrong_input_rank(tmp_path: Path) -> None:
    p = _save(landmark_graph(rank=3), tmp_path / "rank3.onnx", lm_meta())
    with pytest.raises(fm.ModelContractError, match="rank 3"):
        fm.LandmarkRegressor(p, threads=1)


def test_wrong_landmark_count(tmp_path: Path) -> None:
    p = _save(landmark_graph(z=Z - 1), tmp_path / "z.onnx", lm_meta(z=Z))
    with pytest.raises(
        fm.ModelContractError, match=r"number of landmarks .* is 4 in the graph but 5"
    ):
        fm.LandmarkRegressor(p, threads=1)


def test_wrong_input_size(tmp_path: Path) -> None:
    p = _save(landmark_graph(size=2 * SIZE), tmp_path / "s.onnx", lm_meta())
    with pytest.raises(fm.ModelContractError, match="input height"):
        fm.LandmarkRegressor(p, threads=1)


def test_wrong_kind(lm_path: Path) -> None:
    with pytest.raises(fm.ModelContractError, match="expected 'detector'"):
        fm.Detector(lm_path, threads=1)


def test_bad_metadata_value(tmp_path: Path) -> None:
    meta = {**lm_meta(), "fresh.channel": "infrared"}
    p = _save(landmark_graph(), tmp_path / "c.onnx", meta)
    with pytest.raises(fm.ModelContractError, match="channel must be"):
        fm.read_info(p)


def test_model_declares_its_decoding(tmp_path: Path, rng: np.random.Generator) -> None:
    """fresh.refine: a regressor decodes the way its model declares unless told
    otherwise; a model that declares nothing gets the authors' quarter shift."""
    assert (
        fm.LandmarkRegressor(_save(landmark_graph(), tmp_path / "q.onnx", lm_meta())).refine
        == "quarter"
    )
    meta = {**lm_meta(), "fresh.refine": "local"}
    p = _save(landmark_graph(), tmp_path / "l.onnx", meta)
    info = fm.read_info(p)
    assert info.refine == "local" and info.to_metadata()["fresh.refine"] == "local"
    assert fm.ModelInfo.from_mapping(info.to_json()) == info
    m = fm.LandmarkRegressor(p, threads=1)
    assert m.refine == "local"
    assert fm.LandmarkRegressor(p, threads=1, refine="quarter").refine == "quarter"
    img = rng.integers(0, 256, (90, 100, 3), dtype=np.uint8)
    box = [20, 15, 70, 65]
    crop, A = m.preprocess(img, box)
    hm = m.heatmaps(crop[None])
    kp = m.predict(img, box).keypoints
    np.testing.assert_array_equal(kp, m.decode(hm, A, "local")[0][0])
    assert not np.array_equal(kp, m.decode(hm, A, "quarter")[0][0])
    with pytest.raises(fm.FreshValueError, match="refine: expected one of"):
        fm.LandmarkRegressor(p, refine="soft")  # type: ignore[arg-type]
    bad = _save(landmark_graph(), tmp_path / "b.onnx", {**lm_meta(), "fresh.refine": "soft"})
    with pytest.raises(fm.ModelContractError, match="bad metadata: refine: expected one of"):
        fm.read_info(bad)


def test_write_metadata_checks_before_it_writes(lm_path: Path) -> None:
    before = lm_path.read_bytes()
    with pytest.raises(fm.ModelContractError, match="bad metadata: refine: expected one of"):
        fm.write_metadata(lm_path, {"refine": "soft"})
    assert lm_path.read_bytes() == before  # refused: the file is as it was
    info = fm.write_metadata(lm_path, {"refine": "local", "fresh.accuracy": {"median_px": 1.5}})
    assert info.refine == "local" and info.accuracy == {"median_px": 1.5}
    again = fm.read_info(lm_path)
    assert again == info and again.seed == 1  # the other keys are kept
    assert not lm_path.with_name(lm_path.name + ".tmp").exists()
    with pytest.raises(fm.FreshValueError, match="no such model file"):
        fm.write_metadata(lm_path.with_name("absent.onnx"), {"refine": "local"})
    junk = lm_path.with_name("junk.onnx")
    junk.write_bytes(b"not a model")
    with pytest.raises(fm.ModelContractError, match="not an ONNX model"):
        fm.write_metadata(junk, {"refine": "local"})


# --------------------------------------------------------------------------- geometry


def test_square_box() -> None:
    sq = fm.square_box([10, 20, 30, 60], 1.2)
    np.testing.assert_allclose(sq, [20 - 24, 40 - 24, 20 + 24, 40 + 24])


def test_keypoint_round_trip_exact(rng: np.random.Generator) -> None:
    for _ in range(50):
        x1, y1 = rng.uniform(-100, 700, 2)
        box = [x1, y1, x1 + rng.uniform(5, 500), y1 + rng.uniform(5, 500)]
        size = int(rng.choice([128, 256, 512]))
        A = fm.crop_transform(box, size)
        kp = rng.uniform(-50, 850, (18, 2))
        back = fm.transform_points(fm.invert_affine(A), fm.transform_points(A, kp))
        assert np.abs(back - kp).max() < 1e-6


def test_crop_moves_pixels_with_the_transform() -> None:
    """A bright dot lands in the crop where the affine sends it (bilinear: within 0.5 px)."""
    img = np.zeros((720, 800, 3), np.uint8)
    img[300:303, 500:503] = 255  # centre (501, 301)
    crop, A = fm.prepare_crop(img, [400, 250, 600, 400], size=128, channel="rgb")
    want = fm.transform_points(A, [[501.0, 301.0]])[0]
    g = crop[..., 0].astype(np.float64)
    ys, xs = np.mgrid[0 : g.shape[0], 0 : g.shape[1]]
    got = np.array([(g * xs).sum() / g.sum(), (g * ys).sum() / g.sum()])
    assert np.abs(got - want).max() < 0.5


def test_event_crop_padding_and_fold() -> None:
    ev = np.full((100, 100), 127, np.uint8)
    ev[10, 10] = 0  # negative polarity folds to 254
    ev[20, 20] = 200
    f = fm.fold_polarity(ev)
    assert f[10, 10] == 254 and f[20, 20] == 200 and f[0, 0] == 127
    crop, _ = fm.prepare_crop(ev, [-50, -50, 50, 50], size=64, channel="event")
    assert crop.shape == (64, 64, 3) and crop[0, 0, 0] == 127  # padded with grey
    rgb, _ = fm.prepare_crop(
        np.full((100, 100, 3), 90, np.uint8), [-50, -50, 50, 50], size=64, channel="rgb"
    )
    assert rgb[0, 0, 0] == 0 and rgb[-1, -1, 0] == 90


def test_antialiased_event_crop_keeps_thin_edges() -> None:
    """At a 4× shrink a bilinear warp samples one column in four: a one-pixel edge on
    the skipped columns vanishes. The antialiased crop keeps it at full contrast, fades
    an isolated event, and leaves the transform (and so the keypoints) unchanged."""
    ev = np.full((720, 800), 127, np.uint8)
    ev[100:600, 401] = 255  # a vertical edge
    ev[600:, 100:] = 127
    ev[650, 200] = 0  # an isolated (negative) event
    box = [144, 144, 656, 656]  # side 512 × 1.2 → 128²: s = 4.8
    plain, A = fm.prepare_crop(ev, box, size=128, channel="event")
    aa, A2 = fm.prepare_crop(ev, box, size=128, channel="event", antialias=True)
    np.testing.assert_array_equal(A, A2)
    assert fm.shrink_factor(A) == pytest.approx(4.8)
    x = fm.transform_points(A, [[401.0, 300.0]])[0]
    col = int(np.rint(x[0]))
    assert plain[:, col - 1 : col + 2, 0].max() < 200  # the edge is mostly lost
    assert aa[30:90, col - 1 : col + 2, 0].max(axis=1).min() >= 200  # kept along its length
    dot = np.round(fm.transform_points(A, [[200.0, 650.0]])[0]).astype(int)
    assert aa[dot[1] - 1 : dot[1] + 2, dot[0] - 1 : dot[0] + 2, 0].max() < 160
    # off the image: the padding, whatever the pad value
    far = fm.warp_crop(
        ev, A + np.array([[0, 0, 5000], [0, 0, 0]]), 64, channel="event", antialias=True
    )
    assert (far == 127).all()
    pad0 = fm.warp_crop(
        ev,
        fm.crop_transform([-400, -400, 100, 100], 64),
        64,
        channel="event",
        pad_value=0,
        antialias=True,
    )
    assert pad0[0, 0, 0] == 0 and pad0[-1, -1, 0] == 127
    with pytest.raises(fm.FreshValueError, match="singular affine"):
        fm.warp_crop(ev, np.zeros((2, 3)), 64, channel="event", antialias=True)


def test_antialiased_rgb_crop_averages_fine_detail() -> None:
    """A one-pixel checkerboard aliases into a pattern in a shrinking bilinear crop and
    averages to flat grey in the antialiased one; crops that enlarge are unchanged."""
    y, x = np.mgrid[0:720, 0:800]
    img = np.repeat((((x + y) % 2) * 255).astype(np.uint8)[..., None], 3, axis=2)
    box = [100, 100, 600, 600]
    plain, _ = fm.prepare_crop(img, box, size=128, channel="rgb")
    aa, _ = fm.prepare_crop(img, box, size=128, channel="rgb", antialias=True)
    inner = (slice(20, 100), slice(20, 100), 0)
    assert plain[inner].std() > 40 and aa[inner].std() < 3
    assert abs(float(aa[inner].mean()) - 127.5) < 3
    small = [300, 300, 340, 340]  # 48 px → 128²: enlarged, no filter
    a, _ = fm.prepare_crop(img, small, size=128, channel="rgb")
    b, _ = fm.prepare_crop(img, small, size=128, channel="rgb", antialias=True)
    np.testing.assert_array_equal(a, b)
    info = fm.ModelInfo("landmarks", "rgb", "toy", (64, 64), num_landmarks=3, antialias=True)
    assert fm.ModelInfo.from_mapping(info.to_metadata()).antialias
    assert not fm.ModelInfo.from_mapping(
        {**info.to_metadata(), "fresh.antialias": "false"}
    ).antialias


# --------------------------------------------------------------------------- decoding


def test_decode_quarter_shift() -> None:
    hm = np.zeros((2, 8, 8))
    hm[0, 3, 4] = 1.0
    hm[0, 3, 5] = 0.5  # right neighbour higher → +0.25 in x
    hm[0, 2, 4] = 0.3  # upper neighbour higher → −0.25 in y
    hm[1, 0, 7] = 2.0  # on the border: no shift
    xy, conf = fm.decode_heatmaps(hm)
    np.testing.assert_allclose(xy, [[4.25, 2.75], [7.0, 0.0]])
    np.testing.assert_allclose(conf, [1.0, 2.0])
    q, _ = fm.decode_heatmaps(hm, refine="quadratic")
    assert 4.0 < q[0, 0] <= 4.5 and 2.5 <= q[0, 1] < 3.0


def test_decode_gaussian_subpixel() -> None:
    ys, xs = np.mgrid[0:32, 0:32]
    hm = np.exp(-((xs - 10.3) ** 2 + (ys - 20.6) ** 2) / (2 * 2.0**2))[None]
    q, _ = fm.decode_heatmaps(hm, refine="quadratic")
    np.testing.assert_allclose(q[0], [10.3, 20.6], atol=0.05)
    a, _ = fm.decode_heatmaps(hm, refine="quarter")
    np.testing.assert_allclose(a[0], [10.25, 20.75])
    # a narrow distribution (softmax-like): the local centre of mass is unbiased
    d = np.exp(-((xs - 10.3) ** 2 + (ys - 20.6) ** 2) / (2 * 0.8**2))
    d = (d / d.sum())[None]
    c, conf = fm.decode_heatmaps(d, refine="local")
    np.testing.assert_allclose(c[0], [10.3, 20.6], atol=0.02)
    assert 0 < conf[0] < 1
    # at the border the window is cut, never wrapped
    edge = np.zeros((1, 8, 8))
    edge[0, 0, 0], edge[0, 0, 1] = 1.0, 1.0
    e, _ = fm.decode_heatmaps(edge, refine="local")
    np.testing.assert_allclose(e[0], [0.5, 0.0])
    with pytest.raises(ValueError, match="local"):
        fm.decode_heatmaps(hm, refine="soft")  # type: ignore[arg-type]


def test_uncertainty() -> None:
    s = np.zeros((4, 3, 2))
    s[:, :, 0] = np.array([0.0, 2.0, 0.0, 2.0])[:, None]  # std 1 in x, 0 in y
    assert fm.mc_uncertainty(s, k_sigma=3.0) == pytest.approx(1.5)
    assert fm.mc_uncertainty(s, k_sigma=2.0, aggregation="median") == pytest.approx(1.0)
    # one definition: fresh.models and fresh.geometry agree, variant by variant
    s[:, 0, 1] = [0.0, 4.0, 0.0, 4.0]  # landmark 0: std 1 in x, 2 in y
    for k, agg in ((3.0, "mean"), (2.0, "median")):
        assert fm.mc_uncertainty(s, k, agg) == g.channel_uncertainty(  # type: ignore[arg-type]
            s,
            k_sigma=k,
            aggregation=agg,  # type: ignore[arg-type]
        )
    assert fm.mc_uncertainty(s) == pytest.approx(3.0 * (1.5 + 0.5 + 0.5) / 3)


# --------------------------------------------------------------------------- inference


def test_landmark_predict_maps_back(lm_path: Path) -> None:
    """A single bright pixel's heatmap peak comes back to the pixel (within a cell)."""
    m = fm.LandmarkRegressor(lm_path, threads=1)
    img = np.zeros((720, 800, 3), np.uint8)
    box = [380, 330, 420, 370]  # square ×1.2 → 48 px → 32 px crop, 1.5 image px per crop px
    img[350:354, 400:404] = 255
    out = m.predict(img, box)
    assert out.keypoints.shape == (Z, 2) and out.confidence.shape == (Z,)
    cell = STRIDE * 48 / SIZE
    assert np.abs(out.keypoints - [401.5, 351.5]).max() < cell
    assert np.all(out.confidence > 0)


def test_deterministic_is_bit_identical(lm_path: Path, rng: np.random.Generator) -> None:
    m = fm.LandmarkRegressor(lm_path, threads=1)
    crops = rng.integers(0, 256, (3, SIZE, SIZE, 3), dtype=np.uint8)
    a, b = m.heatmaps(crops), m.heatmaps(crops)
    assert a.tobytes() == b.tobytes()
    with pytest.raises(fm.ModelContractError, match="no MC dropout"):
        m.predict_mc(np.zeros((100, 100, 3), np.uint8), [10, 10, 60, 60])


def test_mc_samples_differ(tmp_path: Path, rng: np.random.Generator) -> None:
    p = _save(landmark_graph(mc=True), tmp_path / "mc.onnx", lm_meta(mc=True))
    m = fm.LandmarkRegressor(p, threads=1)
    img = rng.integers(0, 256, (200, 200, 3), dtype=np.uint8)
    out = m.predict_mc(img, [50, 50, 150, 150])
    assert out.samples.shape == (32, Z, 2)
    hm = m.heatmaps(np.repeat(m.preprocess(img, [50, 50, 150, 150])[0][None], 32, axis=0))
    assert len({h.tobytes() for h in hm}) == 32  # every sample differs
    assert float(hm.var(axis=0).max()) > 0
    assert out.uncertainty() > 0


def test_detector_box_maps_back(tmp_path: Path) -> None:
    meta = fm.ModelInfo(
        kind="detector", channel="event", target="toy", input_size=(64, 64)
    ).to_metadata()
    p = _save(detector_graph(), tmp_path / "det.onnx", meta)
    d = fm.Detector(p, threads=1)
    img = np.full((720, 800), 127, np.uint8)
    det = d.detect(img)
    # letterbox: k = 64/800 = 0.08, y offset (64 − 57.6)/2 = 3.2
    np.testing.assert_allclose(
        det.box, [8 / 0.08, (16 - 3.2) / 0.08, 40 / 0.08, (48 - 3.2) / 0.08], rtol=1e-6
    )
    assert 0 < det.score <= 1


def test_detector_nhwc_layout(tmp_path: Path) -> None:
    info = fm.ModelInfo(
        kind="detector", channel="rgb", target="toy", input_size=(64, 64), layout="NHWC"
    )
    p = _save(detector_graph(nhwc=True), tmp_path / "nhwc.onnx", info.to_metadata())
    d = fm.Detector(p, threads=1)
    x, _ = d.preprocess(np.full((720, 800, 3), 255, np.uint8))
    assert x.shape == (1, 64, 64, 3)
    assert d.detect(np.full((720, 800, 3), 255, np.uint8)).box is not None
    # the NCHW graph under NHWC metadata: the channel check names the dimension
    p2 = _save(detector_graph(), tmp_path / "nchw.onnx", info.to_metadata())
    with pytest.raises(fm.ModelContractError, match=r"input height \(dim 1\) is 3"):
        fm.Detector(p2, threads=1)


def test_detector_needs_boxes_and_scores(tmp_path: Path) -> None:
    meta = fm.ModelInfo(
        kind="detector", channel="rgb", target="toy", input_size=(SIZE, SIZE)
    ).to_metadata()
    p = _save(landmark_graph(), tmp_path / "notdet.onnx", meta)
    with pytest.raises(fm.ModelContractError, match="'boxes'"):
        fm.Detector(p, threads=1)


def test_load_default_unknown_names_what_ships() -> None:
    with pytest.raises(fm.FreshValueError, match="no shipped"):
        fm.load_default("no-such-target", "rgb", "landmarks")


def test_mc_samples_take_a_seed() -> None:
    m = fm.load_default("proc-satty", "event", "landmarks", True, threads=1)
    img = np.full((720, 800), 127, np.uint8)
    img[300:420, 330:470] = 255
    box = np.array([300.0, 280.0, 500.0, 440.0])
    a = m.predict_mc(img, box, 4, seed=11).samples
    b = m.predict_mc(img, box, 4, seed=11).samples
    c = m.predict_mc(img, box, 4, seed=12).samples
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_provider_problem_names_the_cpu_build_that_replaced_the_gpu_one(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``fresh[gpu]`` with the CPU build installed over it: the fix is named; without
    onnxruntime-gpu, or with its CUDA provider there, there is no problem."""
    from importlib import metadata

    real = metadata.version

    def version(name: str) -> str:
        if name == "onnxruntime-gpu":
            return "1.99.0"
        return real(name)

    monkeypatch.setattr(metadata, "version", version)
    monkeypatch.setattr(fm, "available_providers", lambda: ["CPUExecutionProvider"])
    problem = fm.provider_problem()
    assert problem is not None and "no CUDA provider" in problem
    assert "pip install --force-reinstall --no-deps onnxruntime-gpu==1.99.0" in problem
    monkeypatch.setattr(
        fm, "available_providers", lambda: ["CUDAExecutionProvider", "CPUExecutionProvider"]
    )
    assert fm.provider_problem() is None
    monkeypatch.setattr(metadata, "version", real)
    try:
        real("onnxruntime-gpu")
    except metadata.PackageNotFoundError:
        assert fm.provider_problem() is None
