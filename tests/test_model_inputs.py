"""What a model is given: RGB models take colour in their channel order (BGR converted
when said), event models the single-channel frame; anything else is refused with a
message naming the fix."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import fresh.models as fm
from fresh.dataset import Sequence
from fresh.exceptions import FreshValueError

FRAME = Path(__file__).resolve().parent / "golden" / "synth-proc-satty-close"


@pytest.fixture(scope="module")
def frame() -> Sequence:
    return Sequence(FRAME)


def test_bgr_is_converted_when_said_and_grey_is_refused(frame: Sequence) -> None:
    lm = fm.load_default("proc-satty", "rgb", "landmarks", threads=1)
    assert isinstance(lm, fm.LandmarkRegressor)
    rgb, box = frame.rgb(0), frame.labels.bbox[0]
    bgr = np.ascontiguousarray(rgb[..., ::-1])
    want = lm.predict(rgb, box).keypoints
    np.testing.assert_array_equal(lm.predict(bgr, box, color_order="bgr").keypoints, want)
    grey = rgb.mean(axis=2).astype(np.uint8)
    with pytest.raises(FreshValueError, match=r"greyscale .*np.repeat"):
        lm.predict(grey, box)
    with pytest.raises(FreshValueError, match="alpha"):
        lm.predict(np.dstack([rgb, np.full(rgb.shape[:2], 255, np.uint8)]), box)
    with pytest.raises(FreshValueError, match="color_order"):
        lm.predict(rgb, box, color_order="yuv")
    det = fm.load_default("proc-satty", "rgb", "detector", threads=1)
    assert isinstance(det, fm.Detector)
    np.testing.assert_array_equal(det.detect(bgr, color_order="bgr").boxes, det.detect(rgb).boxes)


def test_event_models_take_the_event_frame(frame: Sequence) -> None:
    lm = fm.load_default("proc-satty", "event", "landmarks", threads=1)
    assert isinstance(lm, fm.LandmarkRegressor)
    ev, box = frame.event(0), frame.labels.bbox[0]
    want = lm.predict(ev, box).keypoints
    np.testing.assert_array_equal(lm.predict(np.dstack([ev] * 3), box).keypoints, want)
    with pytest.raises(FreshValueError, match="event frame, not the RGB one"):
        lm.predict(frame.rgb(0), box)
