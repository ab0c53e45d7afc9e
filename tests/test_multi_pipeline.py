"""MultiPipeline: RANSAC-fusion over any number of aligned cameras. With an RGB and an
event camera it must give Pipeline's ransac-fusion records; more cameras join the fused
group when they agree and are left out when they do not."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fresh import synth
from fresh.dataset import Sequence
from fresh.exceptions import FreshValueError
from fresh.models import Detection
from fresh.pipeline import (
    Camera,
    FrameInputs,
    MultiPipeline,
    MultiRecord,
    Pipeline,
    PipelineModels,
    PipelineOptions,
)

FRAMES = 8
OPTIONS = PipelineOptions(mc_samples=8)


@pytest.fixture(scope="module")
def sequence(tmp_path_factory: pytest.TempPathFactory) -> Sequence:
    root = tmp_path_factory.mktemp("synth")
    spec = synth.plan_test("proc-satty", 2, "close", frames=FRAMES, seed=5)
    synth.make_sequence(root, spec, progress=False)
    return Sequence(Path(root) / "proc-satty-2-close")


@pytest.fixture(scope="module")
def models() -> PipelineModels:
    return PipelineModels.default("proc-satty", threads=1)


def rgb_camera(m: PipelineModels, name: str = "rgb") -> Camera:
    return Camera(name, "rgb", m.landmarks_rgb, m.landmarks_rgb_mc)


def event_camera(m: PipelineModels, name: str = "event") -> Camera:
    return Camera(name, "event", m.landmarks_event, m.landmarks_event_mc)


def multi(m: PipelineModels, cameras: list[Camera], seq: Sequence, **kw: object) -> MultiPipeline:
    args: dict = dict(
        detector=m.detector_event,
        detector_camera="event",
        fallback_detector=m.detector_rgb,
        fallback_camera="rgb",
        options=OPTIONS,
    )
    args.update(kw)
    return MultiPipeline(cameras, seq.labels.landmarks_3d, seq.labels.K, **args)


@pytest.fixture(scope="module")
def two_camera_runs(sequence: Sequence, models: PipelineModels):
    """Per frame: Pipeline's ransac-fusion record, and MultiPipeline's records with
    [rgb, event], [rgb, event, a second event camera on the same frame] and [rgb, event,
    an event camera seeing nothing]."""
    seq = sequence
    single = Pipeline(
        models, seq.labels.landmarks_3d, seq.labels.K, methods=["ransac-fusion"], options=OPTIONS
    )
    pipes = {
        "pair": multi(models, [rgb_camera(models), event_camera(models)], seq),
        "twin": multi(
            models,
            [rgb_camera(models), event_camera(models), event_camera(models, "event2")],
            seq,
        ),
        "blank": multi(
            models,
            [rgb_camera(models), event_camera(models), event_camera(models, "blank")],
            seq,
        ),
    }
    # MC on every frame, the head twins: one run of each twin per camera, in both
    assert single.one_pass == (True, True) and pipes["pair"].one_pass == (True, True)
    out = []
    for i in range(seq.labels.num_frames):
        rgb, ev = seq.rgb(i), seq.event(i)
        images = {
            "pair": {"rgb": rgb, "event": ev},
            "twin": {"rgb": rgb, "event": ev, "event2": ev.copy()},
            "blank": {"rgb": rgb, "event": ev, "blank": np.full_like(ev, 127)},
        }
        row = {"ransac-fusion": single.process(FrameInputs(rgb, ev, index=i))["ransac-fusion"]}
        for key, p in pipes.items():
            row[key] = p.process(images[key], i)
        out.append(row)
    return out


GROUP = {"both": ["rgb", "event"], "rgb": ["rgb"], "event": ["event"]}


def test_two_cameras_give_the_ransac_fusion_records(two_camera_runs) -> None:
    branches = set()
    for row in two_camera_runs:
        want, got = row["ransac-fusion"], row["pair"]
        assert isinstance(got, MultiRecord) and got.cameras == ["rgb", "event"]
        assert got.frame == want.frame and got.bbox == want.bbox
        assert got.box_source == want.box_source and got.score == want.score
        assert got.detector_bbox_raw == want.event_bbox_raw
        assert got.keypoints == {"rgb": want.keypoints_rgb, "event": want.keypoints_event}
        assert got.uncertainties == {"rgb": want.u_rgb, "event": want.u_event}
        assert got.cmkd_px[0][1] == want.cmkd_px and got.cmkd_threshold_px == want.cmkd_threshold_px
        assert got.group == GROUP[want.branch], (want.reason, got.reason)
        assert got.success == want.success and got.status == want.status
        assert got.rotation == want.rotation and got.translation == want.translation
        assert got.rmse_px == want.rmse_px
        assert got.inliers == {"rgb": want.inliers_rgb, "event": want.inliers_event}
        assert set(got.times_s) == {"detection", "landmarks", "mc_sampling", "fusion"}
        json.dumps(got.to_json())
        branches.add(want.branch)
    # the sequence exercises the decision: the channels agree on some frames, not on others
    assert {"both", "event"} <= branches, branches


def test_sampling_on_disagreement_and_the_paper_preset_match_too(
    sequence: Sequence, models: PipelineModels
) -> None:
    """MC sampling only where a pair disagrees, and OpenCV's RANSAC: the same records."""
    seq = sequence
    o = PipelineOptions.paper(mc_samples=4, mc="on_disagreement", mc_seed=3)
    single = Pipeline(
        models, seq.labels.landmarks_3d, seq.labels.K, methods=["ransac-fusion"], options=o
    )
    p = multi(models, [rgb_camera(models), event_camera(models)], seq, options=o)
    sampled = 0
    for i in range(4):
        rgb, ev = seq.rgb(i), seq.event(i)
        want = single.process(FrameInputs(rgb, ev, index=i))["ransac-fusion"]
        got = p.process({"rgb": rgb, "event": ev}, i)
        assert got.uncertainties == {"rgb": want.u_rgb, "event": want.u_event}
        assert got.group == GROUP[want.branch] and got.status == want.status
        assert got.rotation == want.rotation and got.translation == want.translation
        sampled += want.u_rgb is not None
        assert (want.u_rgb is None) == (want.branch == "both")
    assert 0 < sampled < 4


def test_a_second_event_camera_on_the_same_frame_joins_the_group(two_camera_runs) -> None:
    """Its keypoints are the event camera's (CMKD 0): wherever the event camera is, so is
    it; RGB joins them where it agrees with the event camera."""
    for row in two_camera_runs:
        pair, got = row["pair"], row["twin"]
        assert got.cmkd_px[1][2] == 0.0
        assert {"event", "event2"} <= set(got.group), got.reason
        assert ("rgb" in got.group) == (pair.group == ["rgb", "event"])
        assert got.inliers["event"] == got.inliers["event2"]
        assert got.keypoints["event2"] == got.keypoints["event"]


def test_a_camera_that_sees_nothing_is_left_out(two_camera_runs) -> None:
    for row in two_camera_runs:
        pair, got = row["pair"], row["blank"]
        assert got.cmkd_px[2][0] > got.cmkd_threshold_px < got.cmkd_px[2][1]
        assert "blank" not in got.group and got.inliers["blank"] == 0, got.reason
        assert got.group == pair.group
        assert got.rotation == pair.rotation and got.translation == pair.translation


def test_one_camera(sequence: Sequence, models: PipelineModels) -> None:
    p = multi(
        models, [event_camera(models)], sequence, fallback_detector=None, fallback_camera=None
    )
    rec = p.process({"event": sequence.event(0)})
    assert rec.group == ["event"] and rec.success and rec.uncertainties["event"] is not None
    # no MC twin: a lone camera needs none
    lone = Camera("event", "event", models.landmarks_event)
    p = multi(models, [lone], sequence, fallback_detector=None, fallback_camera=None)
    rec = p.process({"event": sequence.event(0)})
    assert rec.group == ["event"] and rec.uncertainties == {"event": None}


class _FindsNothing:
    def __init__(self, info: object) -> None:
        self.info = info

    def detect(self, image: np.ndarray, color_order: str = "rgb") -> Detection:
        return Detection(np.zeros((0, 4)), np.zeros(0))


def test_no_detection_is_a_failed_record(sequence: Sequence, models: PipelineModels) -> None:
    p = multi(
        models,
        [rgb_camera(models), event_camera(models)],
        sequence,
        detector=_FindsNothing(models.detector_event.info),
        fallback_detector=_FindsNothing(models.detector_rgb.info),
    )
    rec = p.process({"rgb": sequence.rgb(0), "event": sequence.event(0)}, 3, t_us=100)
    assert not rec.success and rec.status == "no_detection" and rec.group == []
    assert rec.frame == 3 and rec.t_us == 100 and rec.bbox == [] and rec.rotation is None


def test_bad_cameras_and_images_are_refused(sequence: Sequence, models: PipelineModels) -> None:
    m, seq = models, sequence
    pair = [rgb_camera(m), event_camera(m)]
    p = multi(m, pair, seq)
    rgb, ev = seq.rgb(0), seq.event(0)
    with pytest.raises(FreshValueError, match=r"no image for the cameras \['event'\]"):
        p.process({"rgb": rgb})
    with pytest.raises(FreshValueError, match=r"unknown cameras \['ir'\]"):
        p.process({"rgb": rgb, "event": ev, "ir": ev})
    cases = [
        (dict(cameras=[]), "at least 1"),
        (dict(cameras=[rgb_camera(m), event_camera(m, "rgb")]), "unique"),
        (
            dict(cameras=[rgb_camera(m), Camera("event", "rgb", m.landmarks_event)]),
            "camera 'event' landmarks is an event model, but the camera is an rgb one",
        ),
        (
            dict(cameras=[rgb_camera(m), Camera("event", "event", m.landmarks_event)]),
            "camera 'event': no landmarks_mc",
        ),
        (
            dict(
                cameras=[
                    rgb_camera(m),
                    Camera("event", "event", m.landmarks_event, m.landmarks_event),
                ]
            ),
            "carries no MC dropout",
        ),
        (dict(cameras=[rgb_camera(m), Camera("event", "sonar", m.landmarks_event)]), "kind"),
        (
            dict(landmarks_3d=seq.labels.landmarks_3d[:-1]),
            "predicts 18 landmarks but landmarks_3d has 17",
        ),
        (dict(landmarks_3d=seq.labels.landmarks_3d + 5.0), "trained for other landmarks"),
        (dict(detector_camera="ir"), "detector_camera: 'ir' is not one of the cameras"),
        (dict(detector_camera="rgb"), "detector_camera: camera 'rgb' is an rgb camera"),
        (dict(fallback_camera=None), "given together"),
        (dict(fallback_camera="event"), "fallback_camera: camera 'event' is an event camera"),
        (dict(K=np.eye(4)), "K must have shape"),
    ]
    for kw, match in cases:
        args: dict = dict(cameras=pair, landmarks_3d=seq.labels.landmarks_3d, K=seq.labels.K)
        args.update(kw)
        cams, l3, K = args.pop("cameras"), args.pop("landmarks_3d"), args.pop("K")
        opts: dict = dict(
            detector=m.detector_event,
            detector_camera="event",
            fallback_detector=m.detector_rgb,
            fallback_camera="rgb",
        )
        opts.update(args)
        with pytest.raises(FreshValueError, match=match):
            MultiPipeline(cams, l3, K, **opts)
    # the landmark check can be waived, as in Pipeline
    MultiPipeline(
        pair,
        seq.labels.landmarks_3d + 5.0,
        seq.labels.K,
        detector=m.detector_event,
        detector_camera="event",
        check_landmarks=False,
    )
