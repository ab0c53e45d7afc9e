"""fresh.calibration on boards rendered with a known event → RGB warp."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from fresh import calibration as calib  # noqa: E402
from fresh.exceptions import FreshError  # noqa: E402

RGB_SIZE = (800, 720)
EVENT_SIZE = (640, 480)
# Event pixel (x, y) -> RGB pixel (SX*x + TX, SY*y + TY).
SX, SY, TX, TY = 1.1, 1.3, 37.25, 52.5


def _board(square: int = 36) -> np.ndarray:
    cols, rows = calib.BOARD
    img = np.full(((rows + 3) * square, (cols + 3) * square), 255, np.uint8)
    for r in range(rows + 1):
        for c in range(cols + 1):
            if (r + c) % 2 == 0:
                y, x = (r + 1) * square, (c + 1) * square
                img[y : y + square, x : x + square] = 0
    return img


def _views() -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Views of the board seen by a pinhole RGB camera at several tilts; the event view
    is the RGB view through the known warp (an event camera with K_e = A⁻¹·K)."""
    board = _board()
    bh, bw = board.shape
    K = np.array([[900.0, 0, 400], [0, 900.0, 360], [0, 0, 1]])
    centre = np.array([[1, 0, -bw / 2], [0, 1, -bh / 2], [0, 0, 1]])
    warp = np.array([[SX, 0, TX], [0, SY, TY]], np.float64)
    rgb, ev = [], []
    tilts = [(0.35, 0, 0), (-0.35, 0.1, 0), (0, 0.4, 0), (0.25, -0.35, 0.1), (-0.3, -0.3, -0.1)]
    tilts += [(0.1, 0.35, 0.05), (0.4, 0.2, -0.05), (-0.2, 0.4, 0.1)]
    for k, rv in enumerate(tilts):
        R, _ = cv2.Rodrigues(np.array(rv, np.float64))
        t = np.array([10.0 * (k % 3 - 1), 8.0 * (k % 2), 1100.0])
        H = K @ np.column_stack([R[:, 0], R[:, 1], t]) @ centre
        img = cv2.warpPerspective(board, H, RGB_SIZE, borderValue=255, flags=cv2.INTER_LINEAR)
        img = cv2.GaussianBlur(img, (0, 0), 0.8)
        rgb.append(cv2.cvtColor(img, cv2.COLOR_GRAY2RGB))
        # The event view: event pixel p shows the RGB scene at warp(p).
        e = cv2.warpAffine(
            img, warp, EVENT_SIZE, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderValue=255
        )
        ev.append(cv2.GaussianBlur(e, (0, 0), 0.6))
    return rgb, ev


@pytest.fixture(scope="module")
def views() -> tuple[list[np.ndarray], list[np.ndarray]]:
    return _views()


def _corner_error(cal: calib.Calibration, event_corners: np.ndarray) -> float:
    truth = event_corners * [SX, SY] + [TX, TY]
    return float(np.abs(cal.warp_points(event_corners) - truth).max())


@pytest.mark.parametrize("model", ["scale_translation", "affine"])
def test_recovers_the_known_warp(views, model, tmp_path: Path) -> None:
    rgb, ev = views
    cal = calib.calibrate(rgb, ev, model=model)
    corners = calib.find_corners(ev[0])
    assert corners is not None and corners.shape == (66, 2)
    assert _corner_error(cal, corners) < 0.1
    assert cal.rgb.rms_px < 0.5 and cal.event.rms_px < 0.5
    if model == "scale_translation":
        assert cal.event_to_rgb_warp[0, 1] == 0 and cal.event_to_rgb_warp[1, 0] == 0
    path = tmp_path / "calibration.json"
    cal.save(path)
    back = calib.load(path)
    assert np.array_equal(back.event_to_rgb_warp, cal.event_to_rgb_warp)
    assert back.rgb_size == RGB_SIZE and back.event_size == EVENT_SIZE
    assert np.array_equal(back.K, cal.rgb.K) and np.array_equal(back.event.dist, cal.event.dist)
    doc = json.loads(path.read_text())
    assert doc["schema"] == "fresh.calibration" and len(doc["event_to_rgb_warp"]) == 2


def test_fit_warp_is_exact_on_exact_points() -> None:
    rng = np.random.default_rng(3)
    s = rng.uniform(0, 600, (20, 2))
    d = s * [SX, SY] + [TX, TY]
    w, rms = calib.fit_warp(s, d)
    assert np.allclose(w, [[SX, 0, TX], [0, SY, TY]]) and rms < 1e-9
    A = np.array([[1.1, 0.05, 3.0], [-0.02, 0.9, 4.0]])
    w, _ = calib.fit_warp(s, s @ A[:, :2].T + A[:, 2], "affine")
    assert np.allclose(w, A)
    # A shear cannot be explained by scale + translation.
    _, rms = calib.fit_warp(s, s @ A[:, :2].T + A[:, 2])
    assert rms > 1.0


def test_no_board_is_an_error() -> None:
    blank = np.full((100, 100), 255, np.uint8)
    with pytest.raises(calib.CalibrationError):
        calib.calibrate([blank] * 3, [blank] * 3)
    assert calib.find_corners(blank) is None


def test_load_rejects_bad_files(tmp_path: Path) -> None:
    p = tmp_path / "c.json"
    p.write_text('{"schema": "fresh.calibration", "event_to_rgb_warp": [[1, 0, 0]]}')
    with pytest.raises(FreshError, match="2×3"):
        calib.load(p)


def test_event_frame_from_flicker_events() -> None:
    import fresh.events as fe

    # Events only on the white squares of the board image (they flicker).
    board = _board(10)
    ys, xs = np.nonzero(board == 255)
    n = len(xs)
    t = np.sort(np.random.default_rng(0).integers(0, 10_000, 2 * n))
    ev = fe.make_events(t, np.tile(xs, 2), np.tile(ys, 2), np.arange(2 * n) % 2)
    img = calib.event_frame_from_events(ev, board.shape[1], board.shape[0], 0, 10_000)
    assert img.dtype == np.uint8
    assert (img[board == 0] == 0).all() and img[board == 255].min() > 0
    assert calib.find_corners(img) is not None


def test_cli_writes_a_calibration_that_convert_uses(views, tmp_path: Path) -> None:
    import fresh.events as fe
    from fresh import _fresh
    from fresh.cli import main

    rgb, ev = views
    (tmp_path / "rgb").mkdir()
    (tmp_path / "ev").mkdir()
    for i, (a, b) in enumerate(zip(rgb, ev, strict=True)):
        cv2.imwrite(str(tmp_path / "rgb" / f"{i:02d}.png"), cv2.cvtColor(a, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(tmp_path / "ev" / f"{i:02d}.png"), b)
    out = tmp_path / "cal.json"
    argv = ["calibrate", "--rgb", str(tmp_path / "rgb"), "--event", str(tmp_path / "ev")]
    assert main([*argv, "--out", str(out)]) == 0
    cal = calib.load(out)
    assert cal.rgb_size == RGB_SIZE and cal.warp_model == "scale_translation"
    # fresh-events convert --calibration bins through the warp into RGB-size frames.
    csv = tmp_path / "e.csv"
    fe.write(csv, fe.make_events([0, 10], [5, 7], [4, 9], [1, 1]), format="csv")
    npy = tmp_path / "f.npy"
    args = ["convert", str(csv), "--calibration", str(out), "--out", str(npy)]
    code = _fresh.fresh_events_cli(
        ["fresh-events", *args, "--mode", "count", "--window-us", "1000", "--quiet"]
    )
    assert code == 0
    frames = np.load(npy)
    assert frames.shape == (1, RGB_SIZE[1], RGB_SIZE[0])
    x, y = np.rint(cal.warp_points([[5, 4], [7, 9]])).astype(int).T
    assert frames[0, y, x].tolist() == [1, 1] and frames.sum() == 2
