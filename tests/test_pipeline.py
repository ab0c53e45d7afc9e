"""End to end: a tiny synthetic sequence through the shipped models and all four methods,
then the evaluation, tables, figures and overlays."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from fresh import synth
from fresh.cli import main
from fresh.evaluation import evaluate_run, load_run, write_report
from fresh.exceptions import DatasetError, FreshValueError
from fresh.models import Detection
from fresh.overlays import write_overlays
from fresh.pipeline import (
    DEFAULT_METHODS,
    TRACKED,
    FrameInputs,
    FrameRecord,
    Pipeline,
    PipelineModels,
    PipelineOptions,
)
from fresh.runner import run_sequence

FRAMES = 6


@pytest.fixture(scope="module")
def tiny_sequence(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("synth")
    spec = synth.plan_test("proc-satty", 2, "close", frames=FRAMES, seed=5)
    synth.make_sequence(root, spec, progress=False)
    return root / "proc-satty-2-close"


@pytest.fixture(scope="module")
def models() -> PipelineModels:
    return PipelineModels.default("proc-satty", threads=1)


def test_every_method_gives_a_record_per_frame(
    tiny_sequence: Path, models: PipelineModels, tmp_path: Path
) -> None:
    run = run_sequence(
        tiny_sequence,
        tmp_path / "run",
        models=models,
        options=PipelineOptions(preset="fast", mc_samples=8),
        progress=False,
    )
    manifest, records = load_run(run)
    assert manifest["target"] == "proc-satty" and manifest["frames"] == FRAMES
    assert manifest["options"]["alpha"] == 0.2 and manifest["options"]["k_sigma"] == 3.0
    for method in DEFAULT_METHODS:
        frames = sorted(r["frame"] for r in records if r["method"] == method)
        assert frames == list(range(FRAMES))
    for method in TRACKED:  # the tracker's state: a pose on every frame once started
        recs = sorted((r for r in records if r["method"] == method), key=lambda r: r["frame"])
        start = next(i for i, r in enumerate(recs) if r["success"])
        assert recs[start]["status"] == "initialised" and recs[start]["track_measured"]
        for r in recs[start:]:
            assert r["success"] and r["status"] == r["track_event"]
            assert r["status"] in ("initialised", "updated", "rejected", "coasted")
            assert len(r["track_covariance"]) == 36
        for r in recs[:start]:  # before: the per-frame method's failure
            assert r["track_event"] == "uninitialised" and r["status"] == "unsupported"
    for r in records:
        if not r["method"].endswith("-track"):
            assert r["status"] in ("success", "too_few_inliers", "degenerate", "unsupported")
            assert r["success"] == (r["status"] == "success")
        if r["success"]:
            assert np.isfinite(r["translation"]).all() and len(r["rotation"]) == 9
        else:
            assert r["translation"] is None
        assert len(r["bbox"]) == 4 and r["box_source"] in (
            "initial",
            "accepted",
            "reused",
            "fallback",
        )
        assert set(r["times_s"]) >= {"detection", "landmarks", "mc_sampling", "fusion"}
        if r["method"] == "ransac-fusion":
            assert r["branch"] in ("both", "rgb", "event") and r["reason"]
            assert r["u_rgb"] is not None and r["u_event"] is not None
    result = evaluate_run(manifest, records)
    assert set(result.methods) == set(DEFAULT_METHODS)
    assert result.methods["ransac-fusion-track"].omega_3sigma is not None
    paths = write_report([result], tmp_path / "report")
    assert paths["table2.md"].read_text().count("proc-satty-2-close") >= 2
    assert paths["figure:proc-satty-2-close"].is_file()
    ov = write_overlays(tiny_sequence, records, tmp_path / "overlays")
    assert len(list((tmp_path / "overlays").glob("*.png"))) == FRAMES
    assert ov["video"].suffix in (".mp4", ".webm") and ov["video"].stat().st_size > 0
    assert ov["mcap"] == tmp_path / "overlays" / "overlay.mcap" and ov["mcap"].is_file()
    assert main(["eval", str(run), "--out", str(tmp_path / "r")]) == 0


def test_parallel_frames_give_the_sequential_records(
    tiny_sequence: Path, models: PipelineModels, tmp_path: Path
) -> None:
    """Detection and gating stay sequential; the rest runs on two threads, in order. Every
    method gives the same records bit for bit, ransac-fusion included: its MC masks are
    drawn from (mc_seed, frame, channel). Another mc_seed gives other uncertainties."""
    runs = [
        run_sequence(
            tiny_sequence,
            tmp_path / f"w{w}-s{seed}",
            models=models,
            options=PipelineOptions(mc_samples=8, mc_seed=seed),
            progress=False,
            workers=w,
        )
        for w, seed in ((1, 0), (2, 0), (1, 1))
    ]
    (_, r1), (m2, r2), (_, r3) = (load_run(r) for r in runs)
    assert m2["workers"] == 2 and len(r1) == len(r2) == FRAMES * len(DEFAULT_METHODS)
    for a, b in zip(r1, r2, strict=True):
        assert {k: v for k, v in a.items() if k != "times_s"} == {
            k: v for k, v in b.items() if k != "times_s"
        }
    u = [[r["u_rgb"] for r in rs if r["method"] == "ransac-fusion"] for rs in (r1, r3)]
    assert u[0] != u[1]
    with pytest.raises(FreshValueError, match="workers"):
        K = np.array([[1289.07, 0, 400], [0, 1289.07, 360], [0, 0, 1]])
        next(Pipeline(models, synth_landmarks(), K).run([], workers=0))


def test_one_pass_of_the_head_twins_gives_the_records_of_two(
    tiny_sequence: Path, models: PipelineModels
) -> None:
    """With MC on every frame and the head twins (the deterministic nets with a mask
    input), each channel's keypoints and samples come from one run of its twin: the
    records are those of a run of each net, bit for bit."""
    from fresh.dataset import Sequence

    seq = Sequence(tiny_sequence)
    frames = [FrameInputs(seq.rgb(i), seq.event(i), index=i) for i in range(FRAMES)]
    K = seq.labels.K
    options = PipelineOptions(mc_samples=8)
    one = Pipeline(models, synth_landmarks(), K, options=options)
    assert one.one_pass == (True, True)
    two = Pipeline(models, synth_landmarks(), K, options=options)
    two.one_pass = (False, False)
    for a, b in zip(one.run(frames), two.run(frames), strict=True):
        for method in a:
            ra, rb = a[method].to_json(), b[method].to_json()
            ra.pop("times_s"), rb.pop("times_s")
            assert ra == rb, method
    # MC only where the channels disagree: keypoints first, so a run of each net
    lazy = PipelineOptions(mc_samples=8, mc="on_disagreement")
    assert Pipeline(models, synth_landmarks(), K, options=lazy).one_pass == (False, False)
    trained = PipelineModels.default("proc-satty", threads=1, mc_dropout="trained")
    assert Pipeline(trained, synth_landmarks(), K, options=options).one_pass == (False, False)


def test_live_on_a_capture_session_matches_the_offline_run(
    tiny_sequence: Path, models: PipelineModels
) -> None:
    """The same pipeline fed by a capture session replaying the sequence's events and
    RGB frames: its event frames are the dataset's, so the records are the offline ones."""
    from fresh.capture import Session
    from fresh.dataset import Sequence

    seq = Sequence(tiny_sequence)
    methods = ["rgb-only", "ransac-fusion-prime"]
    opts = PipelineOptions(preset="fast")

    def pipe() -> Pipeline:
        return Pipeline(
            models, seq.labels.landmarks_3d, seq.labels.K, options=opts, methods=methods
        )

    offline = list(
        pipe().run(FrameInputs(seq.rgb(i), seq.event(i), index=i) for i in range(FRAMES))
    )
    events = tiny_sequence / "events" / "events.txt"
    with Session.replay(events, tiny_sequence, width=800, height=720, window_us=33_333) as s:
        live = list(pipe().run_live(s, workers=2))
    assert len(live) >= FRAMES  # plus the window after the last RGB frame
    for i in range(FRAMES):
        for m in methods:
            a, b = offline[i][m], live[i][m]
            assert b.frame == i and b.t_us == 33_333 * (i + 1)
            assert (a.status, a.rotation, a.translation, a.bbox) == (
                b.status,
                b.rotation,
                b.translation,
                b.bbox,
            )
    no_rgb = type("P", (), {"rgb": None, "index": 3, "t_us": 5, "event_frame": None})()
    with pytest.raises(FreshValueError, match="no RGB frame"):
        FrameInputs.from_pair(no_rgb)


def test_the_cli_runs_one_method(tiny_sequence: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    code = main(
        [
            "run",
            str(tiny_sequence),
            "--out",
            str(out),
            "--method",
            "event-only",
            "--quiet",
            "--max-frames",
            "2",
        ]
    )
    assert code == 0
    lines = [json.loads(x) for x in (out / "predictions.jsonl").read_text().splitlines()]
    assert [x["method"] for x in lines] == ["event-only", "event-only"]


def test_pipeline_checks_its_inputs(models: PipelineModels) -> None:
    K = np.array([[1289.07, 0, 400], [0, 1289.07, 360], [0, 0, 1]])
    with pytest.raises(FreshValueError, match="landmarks"):
        Pipeline(models, np.zeros((5, 3)), K)
    with pytest.raises(FreshValueError, match="unknown methods"):
        Pipeline(models, np.zeros((18, 3)), K, methods=["bogus"])
    p = Pipeline(models, synth_landmarks(), K, methods=["event-only"])
    black = FrameInputs(np.zeros((720, 800, 3), np.uint8), np.full((720, 800), 127, np.uint8))
    rec = p.process(black)["event-only"]
    # No target: keypoints of nothing never make a pose (the paper's OpenCV rule took
    # their chance inliers for one).
    assert not rec.success and rec.status in ("too_few_inliers", "degenerate", "unsupported")


def synth_landmarks() -> np.ndarray:
    return np.asarray(synth.get_target("proc-satty").landmarks_mm)


class _FindsNothing:
    """A detector that never finds the target."""

    def __init__(self, info: object) -> None:
        self.info = info

    def detect(self, image: np.ndarray, color_order: str = "rgb") -> Detection:
        return Detection(np.zeros((0, 4)), np.zeros(0))


def test_no_detection_is_a_failed_record(models: PipelineModels) -> None:
    blind = PipelineModels(
        detector_event=_FindsNothing(models.detector_event.info),
        landmarks_rgb=models.landmarks_rgb,
        landmarks_event=models.landmarks_event,
        detector_rgb=_FindsNothing(models.detector_event.info),
        landmarks_rgb_mc=models.landmarks_rgb_mc,
        landmarks_event_mc=models.landmarks_event_mc,
    )
    K = np.array([[1000.0, 0, 400], [0, 1000.0, 360], [0, 0, 1]])
    p = Pipeline(blind, synth_landmarks(), K)
    frame = FrameInputs(np.zeros((720, 800, 3), np.uint8), np.full((720, 800), 127, np.uint8))
    for rec in p.process(frame).values():
        assert not rec.success and rec.status == "no_detection"
        assert rec.rotation is None and rec.bbox == [] and rec.event_bbox_raw is None


def test_missing_frames_leave_no_run_folder(
    tiny_sequence: Path, models: PipelineModels, tmp_path: Path
) -> None:
    seq = tmp_path / "proc-satty-2-close"
    shutil.copytree(tiny_sequence, seq)
    (seq / "frames" / "00003_event.png").unlink()
    out = tmp_path / "run"
    with pytest.raises(DatasetError, match="1 of the 12 frame files are missing"):
        run_sequence(seq, out, models=models, progress=False)
    assert not out.exists()


def test_run_exposes_every_choice_and_the_paper_switch(tiny_sequence: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    argv = ["run", str(tiny_sequence), "--out", str(run), "--quiet", "--max-frames", "3"]
    argv += ["--paper", "--alpha", "0.3", "--mc", "on-disagreement", "--mc-samples", "4"]
    argv += ["--no-rgb-fallback", "--rgb-only-box", "rgb", "--method", "rgb-only"]
    assert main(argv) == 0
    manifest, records = load_run(run)
    o = manifest["options"]
    assert o == dict(
        PipelineOptions.paper().to_dict(),
        alpha=0.3,
        mc="on_disagreement",
        mc_samples=4,
        rgb_fallback=False,
        rgb_only_box="rgb",
    )
    assert o["preset"] == "paper" and o["k_sigma"] == 3.0
    # --paper samples MC through the nets where they were trained with dropout
    assert manifest["models"]["landmarks_rgb_mc"].endswith("-landmarks-mc.onnx")
    assert {r["box_source"] for r in records} <= {"rgb-detector", "initial", "accepted", "reused"}
    # the defaults: the paper's hyperparameters with the fast preset
    assert PipelineOptions().preset == "fast" and PipelineOptions.paper().preset == "paper"
    with pytest.raises(FreshValueError, match="rgb_only_box"):
        PipelineOptions(rgb_only_box="event")  # type: ignore[arg-type]
    # fresh eval takes the 3-frame run
    assert main(["eval", str(run), "--out", str(tmp_path / "r")]) == 0


@pytest.fixture(scope="module")
def clean_sequence(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("synth-clean")
    spec = synth.plan_test("proc-satty", 1, "close", frames=48, seed=7)
    synth.make_sequence(root, spec, progress=False)
    return root / "proc-satty-1-close"


def test_the_method_takes_the_channel_that_glare_spares(
    clean_sequence: Path, models: PipelineModels
) -> None:
    """The paper's decision, end to end with the shipped models: on a clean pair the
    channels agree and both are fused; over-exposure ruins the RGB frame, U_rgb rises
    far above U_event and the event branch gives the pose; a blank event frame (no
    motion) sends it to RGB."""
    from fresh.dataset import Sequence

    seq = Sequence(clean_sequence)
    n = seq.labels.num_frames
    calm = ~seq.periods.mask("harsh_lighting", n) & ~seq.periods.mask("low_motion", n)
    i = int(np.flatnonzero(calm)[1])
    rgb, ev = seq.rgb(i), seq.event(i)
    cases = {
        "clean": (rgb, ev),
        "glare": (np.clip(rgb.astype(np.float64) * 8 + 150, 0, 255).astype(np.uint8), ev),
        "no motion": (rgb, np.full_like(ev, 127)),
    }
    got = {}
    for name, (r, e) in cases.items():
        p = Pipeline(models, seq.labels.landmarks_3d, seq.labels.K, methods=["ransac-fusion"])
        p.process(FrameInputs(rgb, ev, index=i))  # the gate's first, clean box
        got[name] = p.process(FrameInputs(r, e, index=i))["ransac-fusion"]
    for name, rec in got.items():
        assert rec.success, (name, rec.status)
        err = np.linalg.norm(np.asarray(rec.translation) - seq.labels.translation[i])
        assert err < 10.0, (name, err)
    assert got["clean"].branch == "both"
    assert got["clean"].cmkd_px < got["clean"].cmkd_threshold_px
    g, m = got["glare"], got["no motion"]
    assert g.branch == "event" and g.u_rgb > 5 * g.u_event, (g.u_rgb, g.u_event)
    assert m.branch == "rgb" and m.u_event > 5 * m.u_rgb, (m.u_rgb, m.u_event)


def _event_record(frame: int, keypoints: np.ndarray, pnp: object) -> FrameRecord:
    """An event-only record as :meth:`Pipeline.estimate` writes it, for given keypoints."""
    return FrameRecord(
        frame=frame,
        method="event-only",
        success=bool(pnp.success),  # type: ignore[attr-defined]
        status=str(pnp.status),  # type: ignore[attr-defined]
        rotation=None,
        translation=None,
        inliers_rgb=0,
        inliers_event=0,
        rmse_px=None,
        bbox=[0.0, 0.0, 800.0, 720.0],
        score=1.0,
        box_source="accepted",
        branch="event",
        keypoints_event=keypoints.reshape(-1).tolist(),
        keypoints_rgb=None,
    )


def test_the_tracker_carries_the_pose_through_frames_whose_keypoints_are_garbage(
    models: PipelineModels,
) -> None:
    """The tracked stage on its own, fed event-only records of a known trajectory: 1-px
    keypoint noise, then 15 frames (a pause with hardly any events) whose keypoints are
    random; the tracker predicts through them and its error stays within its 3σ and
    under 10 mm, and the poses of the per-frame method there are failures or far off."""
    from fresh import geometry
    from fresh.dataset import project

    rng = np.random.default_rng(8)
    K = np.array([[1000.0, 0, 400], [0, 1000.0, 360], [0, 0, 1]])
    lm = synth_landmarks()
    p = Pipeline(models, lm, K, methods=["event-only", "event-only-track"])
    w, v = np.array([0.0, 0.2, 0.05]), np.array([8.0, -4.0, 0.0])  # rad/s, mm/s
    r0, _ = cv2.Rodrigues(np.array([0.3, -0.4, 0.2]))
    t0 = np.array([10.0, -5.0, 600.0])
    errors, garbage_ok = [], 0
    for i in range(60):
        dt = i / 30
        r_true = cv2.Rodrigues(w * dt)[0] @ r0
        t_true = t0 + v * dt
        uv = project(lm, np.column_stack([r_true, t_true]), K)
        garbage = 30 <= i < 45
        kp = (
            rng.uniform([0, 0], [800, 720], uv.shape)
            if garbage
            else uv + rng.normal(0, 1, uv.shape)
        )
        pnp = geometry.ransac_pnp(kp, lm, K, preset="fast", seed=i)
        garbage_ok += garbage and pnp.success
        out = p.track({"event-only": _event_record(i, kp, pnp)})
        rec = out["event-only-track"]
        assert rec.success and (rec.track_event == "initialised") == (i == 0)
        assert rec.track_event != "reinitialised"
        cov = np.reshape(rec.track_covariance, (6, 6))
        err = float(np.linalg.norm(np.asarray(rec.translation) - t_true))
        assert err < 3.0 * np.sqrt(np.trace(cov[3:, 3:])) + 1.0, (i, err)
        if garbage:
            assert rec.track_event in ("coasted", "rejected") and not rec.track_measured
        errors.append(err)
    assert garbage_ok <= 1  # the a-contrario test fails random keypoints
    assert max(errors[30:45]) < 10.0 and np.median(errors[5:30]) < 3.0


def test_a_track_coasting_behind_the_camera_does_not_stop_the_run(
    models: PipelineModels,
) -> None:
    """The target approaches at 360 mm/s, then its keypoints turn to garbage: the
    tracker coasts on that velocity until its prediction puts landmarks behind the
    camera. That is no track: it is dropped (no pose) instead of raising, and the
    next good measurement starts a new one."""
    from fresh import geometry
    from fresh.dataset import project

    rng = np.random.default_rng(1)
    K = np.array([[1000.0, 0, 400], [0, 1000.0, 360], [0, 0, 1]])
    lm = synth_landmarks()
    p = Pipeline(models, lm, K, methods=["event-only", "event-only-track"])
    r0, _ = cv2.Rodrigues(np.array([0.3, -0.4, 0.2]))
    z, events = [], []
    for i in range(80):
        if i < 35 or i >= 75:
            kp = project(lm, np.column_stack([r0, [0.0, 0.0, 650.0 - 12 * min(i, 35)]]), K)
        else:
            kp = rng.uniform([0, 0], [800, 720], (len(lm), 2))
        pnp = geometry.ransac_pnp(kp, lm, K, preset="fast", seed=i)
        rec = p.track({"event-only": _event_record(i, kp, pnp)})["event-only-track"]
        z.append(np.nan if rec.translation is None else rec.translation[2])
        events.append(rec.track_event)
    lost = [i for i in range(35, 75) if np.isnan(z[i])]
    assert lost, "the track coasting behind the camera is dropped"
    assert np.nanmin(z) > 0.0  # no pose ever behind the camera
    assert np.all(np.isnan(z[lost[0] : 75]))  # no track without a measurement
    assert events[75] == "initialised" and abs(z[75] - 230.0) < 1.0


def test_smooth_reports_the_smoothers_poses_and_keeps_the_last_frames(
    tiny_sequence: Path, models: PipelineModels, tmp_path: Path
) -> None:
    """``run_sequence(smooth=True)``: the tracked records carry the smoothed poses; the
    Rauch-Tung-Striebel pass leaves the last frame's state as the filter had it.
    RANSAC-fusion's track: the one whose measurements the filter takes on this short
    fixture (the event channel alone, degraded by the glare at the pause, gives poses
    that the gate rejects after the first)."""
    methods = ["ransac-fusion", "ransac-fusion-track"]
    runs = {
        smooth: load_run(
            run_sequence(
                tiny_sequence,
                tmp_path / f"run-{smooth}",
                models=models,
                methods=methods,
                progress=False,
                smooth=smooth,
            )
        )
        for smooth in (False, True)
    }
    (m0, r0), (m1, r1) = runs[False], runs[True]
    assert m1["smooth"] is True and m0["smooth"] is False
    causal = {r["frame"]: r for r in r0 if r["method"] == "ransac-fusion-track"}
    smoothed = {r["frame"]: r for r in r1 if r["method"] == "ransac-fusion-track"}
    assert sorted(smoothed) == list(range(FRAMES))
    last = FRAMES - 1
    assert smoothed[last]["track_smoothed"] and causal[last]["track_smoothed"] is None
    np.testing.assert_allclose(smoothed[last]["translation"], causal[last]["translation"])
    moved = [
        f
        for f in range(last)
        if smoothed[f]["success"]
        and not np.allclose(smoothed[f]["translation"], causal[f]["translation"])
    ]
    assert moved, "the smoother changed no earlier pose"

    # the per-frame method's records are the same either way (but for their timings)
    def plain(recs: list[dict[str, object]]) -> list[dict[str, object]]:
        return [{**r, "times_s": None} for r in recs if r["method"] == "ransac-fusion"]

    assert plain(r0) == plain(r1)
