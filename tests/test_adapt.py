"""``fresh adapt``: the paper's test-time-adapted baselines (RGB-UDA, Event-ζ) on a tiny
fixture, end to end through the command line. Skipped where torch is not installed
(CI installs it, so they run there)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fresh.cli import main

SHIPPED = Path(__file__).resolve().parents[1] / "python" / "fresh" / "default_models"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(test sequences, a synthetic training set) of proc-satty: 12 frames of trajectory
    1 under the training routine's light, and 24 domain-randomised training frames."""
    root = tmp_path_factory.mktemp("adapt")
    test, src = root / "test", root / "src"
    args = ["synth", "--no-progress", "--target", "proc-satty", "--distance", "close"]
    assert main([*args, "--out", str(test), "--kind", "test", "--trajectory", "1",
                 "--frames", "12", "--lighting", "routine", "--seed", "7"]) == 0  # fmt: skip
    assert main([*args, "--out", str(src), "--kind", "train", "--motion", "random",
                 "--frames", "24", "--seed", "8"]) == 0  # fmt: skip
    return test, src


def _log(run: Path) -> list[dict[str, object]]:
    return [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]


def test_rgb_uda_writes_an_adapted_model_with_its_record(
    tiny: tuple[Path, Path], tmp_path: Path
) -> None:
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnx")
    torch.set_num_threads(1)
    import fresh.models as fm

    test, src = tiny
    out = tmp_path / "adapted"
    code = main(["adapt", "rgb-uda", "--target", "proc-satty", "--data", str(test),
                 "--source", str(src), "--out", str(out), "--epochs", "1", "--quiet"])  # fmt: skip
    assert code == 0
    path = out / "proc-satty-rgb-landmarks-rgb-uda.onnx"
    info = fm.read_info(path)
    base = fm.read_info(SHIPPED / "proc-satty-rgb-landmarks.onnx")
    rec = json.loads(info.extra["adaptation"])
    assert rec["method"] == "rgb-uda" and rec["from"] == "proc-satty-rgb-landmarks.onnx"
    assert rec["data"] == ["test"] and rec["source"] == ["src"]
    assert rec["settings"]["batch"] == 4 and rec["settings"]["batch_source"] == 12
    # the same contract as the model it came from, and the same landmarks
    assert (info.kind, info.channel, info.target) == ("landmarks", "rgb", "proc-satty")
    assert info.input_size == base.input_size and info.refine == base.refine
    assert json.loads(info.extra["landmarks_3d"]) == json.loads(base.extra["landmarks_3d"])
    lineage = json.loads(info.extra["init_lineage"])
    assert lineage[-1]["run"] == "proc-satty-rgb-landmarks.onnx"
    listed = [m.path.name for m in fm.list_models(out) if m.path is not None]
    assert listed == [path.name]
    log = _log(out / "run-proc-satty-rgb-uda")
    labels = [e for e in log if e["event"] == "pseudo_labels"]
    assert labels and 0 < int(labels[0]["pseudo_labels"]) <= 12  # type: ignore[call-overload]
    epochs = [e for e in log if e["event"] == "epoch"]
    assert epochs[0]["steps"] >= 1 and epochs[0]["lr"] == pytest.approx(1e-3)
    # the adapted net runs through the deployed path and has moved off the original
    seq_rgb = fm.LandmarkRegressor(path)
    orig = fm.LandmarkRegressor(SHIPPED / "proc-satty-rgb-landmarks.onnx")
    from fresh.dataset import Sequence

    seq = Sequence(next(test.iterdir()))
    img, box = seq.rgb(3), seq.labels.bbox[3].astype(float)
    a, b = seq_rgb.predict(img, box).keypoints, orig.predict(img, box).keypoints
    assert a.shape == (18, 2) and np.all(np.isfinite(a))
    assert not np.array_equal(a, b)


def test_adapt_resume_equals_an_uninterrupted_run(tiny: tuple[Path, Path], tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnx")
    torch.set_num_threads(1)
    from fresh.train.adapt import adapt, default_config

    test, src = tiny
    model = str(SHIPPED / "proc-satty-rgb-landmarks.onnx")

    def cfg(out: Path, epochs: int):  # type: ignore[no-untyped-def]
        return default_config(
            "rgb-uda", target="proc-satty", model=model, data=[str(test)], source=[str(src)],
            out=str(out), epochs=epochs, batch=2, batch_source=2, max_frames=6,
        )  # fmt: skip

    full = adapt(cfg(tmp_path / "full", 2))
    adapt(cfg(tmp_path / "part", 1))
    part = adapt(cfg(tmp_path / "part", 2), resume=True)
    import onnx
    from onnx import numpy_helper

    def weights(p: Path) -> list[np.ndarray]:
        return [numpy_helper.to_array(t) for t in onnx.load(str(p)).graph.initializer]

    for x, y in zip(weights(full), weights(part), strict=True):
        np.testing.assert_array_equal(x, y)


def test_adapt_refuses_what_it_cannot_adapt(
    tiny: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("torch")
    pytest.importorskip("onnx")
    test, src = tiny
    common = ["--target", "proc-satty", "--data", str(test), "--out", str(tmp_path / "o")]
    # rgb-uda without its labelled synthetic data
    assert main(["adapt", "rgb-uda", *common, "--quiet"]) == 1
    assert "--source" in capsys.readouterr().err
    # the wrong channel's model
    ev = SHIPPED / "proc-satty-event-landmarks.onnx"
    assert main(["adapt", "rgb-uda", *common, "--source", str(src), "--model", str(ev)]) == 1
    assert "rgb channel" in capsys.readouterr().err
    # an MC twin
    mc = SHIPPED / "proc-satty-rgb-landmarks-mc.onnx"
    assert main(["adapt", "rgb-uda", *common, "--source", str(src), "--model", str(mc)]) == 1
    assert "deterministic" in capsys.readouterr().err
    # a bad learning-rate list
    assert main(["adapt", "event-zeta", *common, "--lr", "1e-4,x"]) == 1
    assert "--lr" in capsys.readouterr().err


def test_event_zeta_trains_on_certified_frames_with_the_paper_schedule(
    tiny: tuple[Path, Path], tmp_path: Path
) -> None:
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnx")
    torch.set_num_threads(1)
    import fresh.models as fm

    test, _ = tiny
    out = tmp_path / "adapted"
    code = main(["adapt", "event-zeta", "--target", "proc-satty", "--data", str(test),
                 "--out", str(out), "--epochs", "2", "--quiet"])  # fmt: skip
    assert code == 0
    path = out / "proc-satty-event-landmarks-event-zeta.onnx"
    info = fm.read_info(path)
    rec = json.loads(info.extra["adaptation"])
    assert rec["method"] == "event-zeta" and info.channel == "event"
    s = rec["settings"]
    assert s["noise_confidence"] == 0.96 and s["cert_threshold_px2"] == 100.0
    assert s["cert_factor"] == 0.975 and s["batch"] == 12
    log = _log(out / "run-proc-satty-event-zeta")
    labels = [e for e in log if e["event"] == "pseudo_labels"]
    assert [e["threshold_px2"] for e in labels] == pytest.approx([100.0, 97.5])
    # under the routine's light the shipped event net's keypoints certify on most frames
    assert all(int(e["pseudo_labels"]) >= 6 for e in labels)  # type: ignore[call-overload]
    assert rec["pseudo_labels"] == [e["pseudo_labels"] for e in labels]
    epochs = [e for e in log if e["event"] == "epoch"]
    assert [e["lr"] for e in epochs] == pytest.approx([1e-4, 1e-4])
    assert all(e["steps"] >= 1 for e in epochs)
