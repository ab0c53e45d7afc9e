"""The paper's test-time-adapted baselines, RGB-UDA (``rgb-uda``) and Event-ζ
(``event-zeta``): a folder of adapted landmark models, their roles, the pipeline's two
methods, ``fresh run --models-adapted`` and Table 2's columns.

The adapted models here are copies of the shipped landmark models with a
``fresh.adaptation`` record: the same weights, so ``rgb-uda`` must give ``rgb-only``'s
records and ``event-zeta`` ``event-only``'s, an independent check of the wiring.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fresh import jobs, models, synth
from fresh.cli import main
from fresh.exceptions import FreshValueError
from fresh.models import Detection, ModelContractError
from fresh.pipeline import (
    DEFAULT_METHODS,
    FrameInputs,
    Pipeline,
    PipelineModels,
    PipelineOptions,
)

pytest.importorskip("onnx")  # write_metadata

TARGET = "proc-satty"
FRAMES = 4
RGB = "proc-satty-rgb-landmarks.onnx"
EVENT = "proc-satty-event-landmarks.onnx"


def make_adapted(
    folder: Path, entries: dict[str, tuple[str, dict[str, Any]]], *, extra: Sequence[str] = ()
) -> Path:
    """A folder of adapted models: ``entries`` maps each new file to the shipped file it
    copies and its ``fresh.adaptation`` record; ``extra`` shipped files are copied as
    they are (not adapted). Writes the ``index.json``."""
    folder.mkdir(parents=True, exist_ok=True)
    index = []
    for name, (source, record) in entries.items():
        path = folder / name
        shutil.copyfile(models.DEFAULT_MODELS_DIR / source, path)
        info = models.write_metadata(path, {"adaptation": json.dumps(record)})
        index.append({"file": name, "metadata": info.to_json()})
    for name in extra:
        shutil.copyfile(models.DEFAULT_MODELS_DIR / name, folder / name)
        info = models.read_info(folder / name)
        index.append({"file": name, "metadata": info.to_json()})
    (folder / "index.json").write_text(json.dumps({"models": index}, indent=2))
    return folder


def record(method: str, source: str, **settings: Any) -> dict[str, Any]:
    return {"method": method, "from": source, "data": ["seq-a"], "settings": settings}


@pytest.fixture(scope="module")
def adapted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("adapted")
    return make_adapted(
        root / "models",
        {
            "proc-satty-rgb-landmarks-uda.onnx": (RGB, record("rgb-uda", RGB, steps=10)),
            "proc-satty-event-landmarks-zeta.onnx": (EVENT, record("event-zeta", EVENT)),
        },
    )


@pytest.fixture(scope="module")
def sequence(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("synth")
    spec = synth.plan_test(TARGET, 2, "close", frames=FRAMES, seed=5)
    synth.make_sequence(root, spec, progress=False)
    return root / "proc-satty-2-close"


@pytest.fixture(scope="module")
def loaded(adapted: Path) -> PipelineModels:
    return PipelineModels.load(None, TARGET, threads=1, adapted=adapted)


def test_load_fills_the_adapted_roles(adapted: Path, loaded: PipelineModels) -> None:
    assert loaded.landmarks_rgb_uda.path == adapted / "proc-satty-rgb-landmarks-uda.onnx"
    assert loaded.landmarks_event_zeta.path == adapted / "proc-satty-event-landmarks-zeta.onnx"
    assert loaded.landmarks_rgb_uda.info.adaptation == record("rgb-uda", RGB, steps=10)
    # the other roles are the shipped models'
    assert loaded.landmarks_rgb.path == models.DEFAULT_MODELS_DIR / RGB
    described = loaded.describe()
    assert described["landmarks_event_zeta"] == str(
        adapted / "proc-satty-event-landmarks-zeta.onnx"
    )
    # without adapted models a manifest lists the shipped roles only, as before
    plain = PipelineModels.default(TARGET, threads=1).describe()
    assert set(plain) == set(models.MODEL_ROLES)
    assert models.read_info(models.DEFAULT_MODELS_DIR / RGB).adaptation is None
    infos = models.list_models(adapted)
    roles = models.adapted_roles(infos, TARGET, where="here")
    assert {r: i.path for r, i in roles.items()} == {
        "landmarks_rgb_uda": adapted / "proc-satty-rgb-landmarks-uda.onnx",
        "landmarks_event_zeta": adapted / "proc-satty-event-landmarks-zeta.onnx",
    }
    # a models folder holding shipped and adapted models: the adapted ones serve their
    # own methods only, never rgb-only's or event-only's role
    mixed = models.model_roles([*infos, *models.list_default()], TARGET, where="mixed")
    assert mixed["landmarks_rgb"].path == models.DEFAULT_MODELS_DIR / RGB
    assert mixed["landmarks_event"].path == models.DEFAULT_MODELS_DIR / EVENT


def frames(seq: Path) -> list[FrameInputs]:
    from fresh.dataset import Sequence

    s = Sequence(seq)
    return [FrameInputs(s.rgb(i), s.event(i), index=i) for i in range(FRAMES)]


def run_pipeline(loaded: PipelineModels, seq: Path, **options: Any) -> list[dict[str, Any]]:
    from fresh.dataset import Sequence

    labels = Sequence(seq).labels
    pipe = Pipeline(
        loaded,
        labels.landmarks_3d,
        labels.K,
        options=PipelineOptions(**options),
        methods=["rgb-only", "rgb-uda", "event-only", "event-zeta"],
    )
    return [pipe.process(f) for f in frames(seq)]


def same_record(a: Any, b: Any) -> None:
    da, db = asdict(a), asdict(b)
    for d in (da, db):
        d.pop("method")
        d.pop("times_s")
    assert da == db


@pytest.mark.parametrize("rgb_only_box", ["gated", "rgb"])
def test_the_adapted_methods_mirror_the_synthetic_only_ones(
    loaded: PipelineModels, sequence: Path, rgb_only_box: str
) -> None:
    """Same weights: rgb-uda's records are rgb-only's (pose, keypoints, inliers, box:
    the RGB detector's with --rgb-only-box rgb) and event-zeta's are event-only's."""
    out = run_pipeline(loaded, sequence, rgb_only_box=rgb_only_box)
    assert any(r["event-zeta"].success for r in out)
    if rgb_only_box == "gated":
        assert any(r["rgb-uda"].success for r in out)
    else:  # the RGB detector's own box, where it found one
        assert any(r["rgb-uda"].box_source == "rgb-detector" for r in out)
    for recs in out:
        assert list(recs) == ["rgb-only", "rgb-uda", "event-only", "event-zeta"]
        same_record(recs["rgb-only"], recs["rgb-uda"])
        same_record(recs["event-only"], recs["event-zeta"])
        uda, zeta = recs["rgb-uda"], recs["event-zeta"]
        assert uda.method == "rgb-uda" and uda.branch == "rgb" and uda.inliers_event == 0
        assert zeta.method == "event-zeta" and zeta.branch == "event" and zeta.inliers_rgb == 0
        if zeta.success:
            assert zeta.inliers_event > 0
        assert "landmarks" in uda.times_s and "landmarks" in zeta.times_s
        if uda.box_source == "rgb-detector":
            assert rgb_only_box == "rgb" and uda.bbox == uda.rgb_bbox


class _Wrapped:
    """A landmark net whose keypoints are another's, shifted: the adapted net's own."""

    def __init__(self, net: Any, shift: float) -> None:
        self.net, self.shift, self.info, self.path = net, shift, net.info, net.path

    def predict(self, image: Any, box: Any) -> Any:
        lm = self.net.predict(image, box)
        return replace(lm, keypoints=lm.keypoints + self.shift)


def test_the_records_carry_the_adapted_nets_keypoints(
    loaded: PipelineModels, sequence: Path
) -> None:
    """Another net in the adapted role: its keypoints are the record's (what the overlays
    draw), the other channel's are the synthetic-only net's."""
    other = replace(
        loaded,
        landmarks_rgb_uda=_Wrapped(loaded.landmarks_rgb, 1.0),
        landmarks_event_zeta=_Wrapped(loaded.landmarks_event, -1.0),
    )
    recs = run_pipeline(other, sequence)[1]
    kp = {m: np.asarray(r.keypoints_rgb) for m, r in recs.items()}
    ke = {m: np.asarray(r.keypoints_event) for m, r in recs.items()}
    np.testing.assert_allclose(kp["rgb-uda"], kp["rgb-only"] + 1.0)
    np.testing.assert_allclose(ke["rgb-uda"], ke["rgb-only"])
    np.testing.assert_allclose(ke["event-zeta"], ke["event-only"] - 1.0)
    np.testing.assert_allclose(kp["event-zeta"], kp["event-only"])


class _FindsNothing:
    def __init__(self, info: object) -> None:
        self.info = info

    def detect(self, image: np.ndarray, color_order: str = "rgb") -> Detection:
        return Detection(np.zeros((0, 4)), np.zeros(0))


def test_no_detection_covers_the_adapted_methods(loaded: PipelineModels) -> None:
    blind = replace(
        loaded,
        detector_event=_FindsNothing(loaded.detector_event.info),
        detector_rgb=_FindsNothing(loaded.detector_event.info),
    )
    K = np.array([[1000.0, 0, 400], [0, 1000.0, 360], [0, 0, 1]])
    l3 = np.asarray(synth.get_target(TARGET).landmarks_mm)
    p = Pipeline(blind, l3, K, methods=["rgb-uda", "event-zeta"])
    frame = FrameInputs(np.zeros((720, 800, 3), np.uint8), np.full((720, 800), 127, np.uint8))
    recs = p.process(frame)
    assert list(recs) == ["rgb-uda", "event-zeta"]
    assert all(r.status == "no_detection" and not r.success for r in recs.values())


class _Info:
    """A stand-in net that only has metadata."""

    def __init__(self, info: object) -> None:
        self.info = info


def test_an_adapted_method_without_its_model_is_refused(loaded: PipelineModels) -> None:
    K = np.array([[1000.0, 0, 400], [0, 1000.0, 360], [0, 0, 1]])
    l3 = np.asarray(synth.get_target(TARGET).landmarks_mm)
    plain = PipelineModels.default(TARGET, threads=1)
    with pytest.raises(FreshValueError, match="rgb-uda needs an rgb landmark network") as e:
        Pipeline(plain, l3, K, methods=["rgb-only", "rgb-uda"])
    assert "fresh adapt rgb-uda" in str(e.value) and "--models-adapted DIR" in str(e.value)
    with pytest.raises(FreshValueError, match="event-zeta needs an event landmark network"):
        Pipeline(plain, l3, K, methods=["event-zeta"])
    # the default methods need no adapted models; with them, they stay the same
    assert Pipeline(plain, l3, K).methods == DEFAULT_METHODS
    assert Pipeline(loaded, l3, K).methods == DEFAULT_METHODS
    # the checks of the other landmark nets cover the adapted ones
    rgb_info = loaded.landmarks_rgb_uda.info
    fewer = replace(loaded, landmarks_rgb_uda=_Info(replace(rgb_info, num_landmarks=17)))
    with pytest.raises(FreshValueError, match="landmarks_rgb_uda predicts 17 landmarks"):
        Pipeline(fewer, l3, K, methods=["rgb-uda"])
    ev_info = loaded.landmarks_event_zeta.info
    moved = json.dumps((l3 + np.array([0.0, 0.0, 5.0])).tolist())
    elsewhere = replace(ev_info, extra=dict(ev_info.extra, landmarks_3d=moved))
    shifted = replace(loaded, landmarks_event_zeta=_Info(elsewhere))
    with pytest.raises(FreshValueError, match=r"landmarks_event_zeta .* other landmarks"):
        Pipeline(shifted, l3, K, methods=["event-zeta"])
    swapped = replace(loaded, landmarks_rgb_uda=loaded.landmarks_event_zeta)
    with pytest.raises(FreshValueError, match="landmarks_rgb_uda must be an rgb model"):
        Pipeline(swapped, l3, K, methods=["rgb-uda"])


def test_a_folder_of_wrong_adapted_models_is_refused(tmp_path: Path) -> None:
    wrong = make_adapted(
        tmp_path / "wrong", {"x.onnx": (RGB, record("event-zeta", RGB))}, extra=[EVENT]
    )
    with pytest.raises(ModelContractError, match=r"x\.onnx: adapted for event-zeta.*rgb model"):
        PipelineModels.load(None, TARGET, threads=1, adapted=wrong)
    # a folder with nothing adapted for the target names itself, the target and its models
    none = make_adapted(tmp_path / "none", {}, extra=[RGB])
    with pytest.raises(FreshValueError, match="no adapted landmark model") as e:
        PipelineModels.load(None, TARGET, adapted=none)
    assert str(none) in str(e.value) and RGB in str(e.value) and "not adapted" in str(e.value)
    good = make_adapted(tmp_path / "good", {"u.onnx": (RGB, record("rgb-uda", RGB))})
    with pytest.raises(FreshValueError, match=r"for target 'satty'.*u\.onnx"):
        models.adapted_roles(models.list_models(good), "satty", where=str(good))
    # a record that is not a JSON object, or names no method
    info = models.read_info(good / "u.onnx")
    bad = models.ModelInfo.from_mapping(
        dict(info.to_json(), adaptation="{not json"), path=good / "u.onnx"
    )
    with pytest.raises(ModelContractError, match=r"u\.onnx: .*adaptation is not JSON"):
        _ = bad.adaptation
    listed = models.ModelInfo.from_mapping(dict(info.to_json(), adaptation="[1]"), path=info.path)
    with pytest.raises(ModelContractError, match="must be a JSON object"):
        _ = listed.adaptation
    nameless = models.ModelInfo.from_mapping(dict(info.to_json(), adaptation="{}"), path=info.path)
    with pytest.raises(ModelContractError, match="names no method"):
        models.adapted_roles([nameless], TARGET)


def predictions(run: Path) -> list[dict[str, Any]]:
    return [json.loads(x) for x in (run / "predictions.jsonl").read_text().splitlines()]


def test_fresh_run_and_eval_with_adapted_models(
    adapted: Path, sequence: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    argv = ["run", str(sequence), "--out", str(out), "--method", "rgb-uda,event-zeta"]
    argv += ["--method", "rgb-only", "--models-adapted", str(adapted)]
    argv += ["--max-frames", "4", "--quiet", "--workers", "1"]
    assert main(argv) == 0
    recs = predictions(out)
    assert [r["method"] for r in recs[:3]] == ["rgb-uda", "event-zeta", "rgb-only"]
    assert len(recs) == 3 * 4
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["methods"] == ["rgb-uda", "event-zeta", "rgb-only"]
    assert manifest["models"]["landmarks_rgb_uda"].endswith("proc-satty-rgb-landmarks-uda.onnx")
    capsys.readouterr()
    assert main(argv) == 0
    assert "kept" in capsys.readouterr().out
    # other adapted models (other bytes, the same names): another job, run again
    other = make_adapted(
        tmp_path / "other",
        {
            "proc-satty-rgb-landmarks-uda.onnx": (RGB, record("rgb-uda", RGB, steps=20)),
            "proc-satty-event-landmarks-zeta.onnx": (EVENT, record("event-zeta", EVENT)),
        },
    )
    argv2 = [*argv[: argv.index("--models-adapted") + 1], str(other), *argv[-5:]]
    assert main(argv2) == 0
    assert "kept" not in capsys.readouterr().out
    assert json.loads((out / "manifest.json").read_text())["job"] != manifest["job"]
    # fresh eval: Table 2 in the paper's order, RGB-UDA first
    assert main(["eval", str(out), "--out", str(tmp_path / "report")]) == 0
    md = (tmp_path / "report" / "table2.md").read_text()
    assert md.startswith(
        "| metric | sequence | RGB-UDA | RGB-UDA Ψ | Event-ζ | Event-ζ Ψ | RGB-only |"
    )


def test_fresh_run_without_method_adds_the_adapted_ones_it_has(
    adapted: Path, sequence: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    only_rgb = make_adapted(
        tmp_path / "rgb", {"uda.onnx": (RGB, record("rgb-uda", RGB))}, extra=[EVENT]
    )
    out = tmp_path / "run"
    argv = ["run", str(sequence), "--out", str(out), "--models-adapted", str(only_rgb)]
    argv += ["--max-frames", "2", "--quiet", "--workers", "1", "--mc-samples", "2"]
    assert main(argv) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["methods"] == [*DEFAULT_METHODS, "rgb-uda"]
    assert "landmarks_event_zeta" not in manifest["models"]
    # asking for an adapted method the folder has no model for, or for one without
    # --models-adapted: refused before any work
    for extra in (["--models-adapted", str(only_rgb)], []):
        bad = ["run", str(sequence), "--out", str(tmp_path / "x"), "--method", "event-zeta"]
        assert main([*bad, *extra, "--quiet"]) == 1
        err = capsys.readouterr().err
        assert "event-zeta needs an event landmark network" in err and "--models-adapted" in err
        assert not (tmp_path / "x").exists()
    # an unknown method is the command line's error
    with pytest.raises(SystemExit) as e:
        main(["run", str(sequence), "--out", str(tmp_path / "y"), "--method", "rgb-uda,bogus"])
    assert e.value.code == 2
    assert "unknown method 'bogus'" in capsys.readouterr().err


def test_the_choices_of_method_are_the_pipelines() -> None:
    from fresh.commands.run import METHOD_CHOICES
    from fresh.pipeline import ALL_METHODS

    assert METHOD_CHOICES == (*ALL_METHODS, "all")


def test_a_job_with_adapted_models_gives_the_serial_records(
    adapted: Path, loaded: PipelineModels, sequence: Path, tmp_path: Path
) -> None:
    """The job path (detect, ranges, finish) loads the adapted models in its workers and
    its fingerprint covers them (finish checks it against the plan's)."""
    from fresh.runner import run_sequence

    methods = ("rgb-uda", "event-zeta", "event-only")
    serial = run_sequence(
        sequence, tmp_path / "serial", models=loaded, methods=methods, progress=False
    )
    job = jobs.RunJob(
        sequence, tmp_path / "job", TARGET, methods, PipelineOptions(), adapted_dir=adapted
    )
    tasks = jobs.plan_run(job, range_frames=2)
    with jobs.LocalExecutor(1) as ex:
        jobs.run_tasks(ex, tasks, progress=False)

    def strip(run: Path) -> list[dict[str, Any]]:
        return [{k: v for k, v in r.items() if k != "times_s"} for r in predictions(run)]

    assert strip(serial) == strip(job.out)
    a = json.loads((serial / "manifest.json").read_text())
    b = json.loads((job.out / "manifest.json").read_text())
    assert a["job"] == b["job"] and a["models"] == b["models"]
    assert jobs.plan_run(job, range_frames=2) == []
    # the adapted methods without an adapted folder: refused when planned
    with pytest.raises(FreshValueError, match="rgb-uda needs"):
        jobs.plan_run(jobs.RunJob(sequence, tmp_path / "no", TARGET, methods, PipelineOptions()))


def test_the_benchmark_runs_the_adapted_methods(adapted: Path, tmp_path: Path) -> None:
    bench = tmp_path / "bench"
    argv = ["benchmark", "--out", str(bench), "--frames", "4", "--trajectories", "1"]
    argv += ["--distances", "far", "--workers", "1", "--quiet", "--models-adapted", str(adapted)]
    assert main([*argv, "--method", "rgb-only,rgb-uda"]) == 0
    table = (bench / "report" / "table2.csv").read_text().splitlines()
    assert table[0].startswith("metric,sequence,RGB-UDA,RGB-UDA Ψ,RGB-only,RGB-only Ψ")
    manifest = json.loads((bench / "runs" / f"{TARGET}-1-far" / "manifest.json").read_text())
    assert manifest["methods"] == ["rgb-only", "rgb-uda"]
    # an adapted method without its folder: refused before any work
    bare = ["benchmark", "--out", str(tmp_path / "b2"), "--frames", "4", "--quiet"]
    assert main([*bare, "--method", "event-zeta"]) == 1
    assert not (tmp_path / "b2").exists()
