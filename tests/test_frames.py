"""Event frames against a NumPy oracle, windows on an external clock, writers."""

from __future__ import annotations

import base64
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

import fresh.events as fe
from conftest import random_events
from fresh.exceptions import FreshValueError

W, H = 64, 48


def oracle_counts(ev: np.ndarray, start: int, end: int, polarity: int | None = None) -> np.ndarray:
    m = (ev["t"] >= start) & (ev["t"] < end)
    if polarity is not None:
        m &= ev["p"] == polarity
    idx = ev["y"][m].astype(np.int64) * W + ev["x"][m]
    return np.bincount(idx, minlength=W * H).reshape(H, W)


def test_count_frames_match_bincount_and_windows_start_at_t0(rng: np.random.Generator) -> None:
    # The stream starts 10 s after the sensor clock's zero: windows still start at t0.
    ev = random_events(rng, 20_000, W, H, 10_000_000, 10_500_000)
    fr = fe.frames(ev, width=W, height=H, mode="count", t0_us=0, window_us=33_333)
    assert fr.windows_us[0].tolist() == [0, 33_333]
    assert fr.windows_us[-1, 1] > ev["t"][-1] >= fr.windows_us[-1, 0]
    assert (fr.windows_us[:, 1] - fr.windows_us[:, 0] == 33_333).all()
    assert fr.events_per_frame.sum() == len(ev)
    for i in range(len(fr)):
        s, e = fr.windows_us[i]
        np.testing.assert_array_equal(fr.frames[i], oracle_counts(ev, s, e))


def test_timestamps_windows_end_at_each_frame_time(rng: np.random.Generator) -> None:
    ev = random_events(rng, 10_000, W, H, 0, 1_000_000)
    taus = np.array([100_000, 150_000, 150_000, 900_000])
    fr = fe.frames(ev, width=W, height=H, mode="count32", timestamps_us=taus, window_us=40_000)
    assert fr.frames.dtype == np.uint32
    for i, tau in enumerate(taus):
        np.testing.assert_array_equal(fr.frames[i], oracle_counts(ev, tau - 40_000, tau))


def test_fresh_folded_polarity_normalized_modes(rng: np.random.Generator) -> None:
    ev = random_events(rng, 5_000, W, H, 0, 100_000)
    on = oracle_counts(ev, 0, 100_000, 1)
    off = oracle_counts(ev, 0, 100_000, 0)
    net = on - off
    kw = {"width": W, "height": H, "count": 1, "window_us": 100_000}
    fresh = fe.frames(ev, mode="fresh", contrast=40, **kw).frames[0]
    np.testing.assert_array_equal(fresh, np.clip(127 + 40 * net, 0, 255).astype(np.uint8))
    folded = fe.frames(ev, mode="folded", contrast=40, **kw).frames[0]
    np.testing.assert_array_equal(folded, np.clip(127 + 40 * np.abs(net), 127, 255))
    pol = fe.frames(ev, mode="polarity", **kw).frames
    assert pol.shape == (1, 2, H, W)
    np.testing.assert_array_equal(pol[0, 0], off)
    np.testing.assert_array_equal(pol[0, 1], on)
    norm = fe.frames(ev, mode="normalized", **kw).frames[0]
    total = on + off
    np.testing.assert_allclose(norm, total / total.max(), rtol=1e-6)
    clipped = fe.frames(ev, mode="normalized", percentile=50, **kw).frames[0]
    assert clipped.max() == 1.0 and (clipped >= norm - 1e-6).all()


def test_columns_equal_structured_array(rng: np.random.Generator) -> None:
    ev = random_events(rng, 3_000, W, H, 0, 70_000)
    a = fe.frames(ev, width=W, height=H, mode="fresh")
    b = fe.frames(t=ev["t"], x=ev["x"], y=ev["y"], p=ev["p"], width=W, height=H, mode="fresh")
    np.testing.assert_array_equal(a.frames, b.frames)
    packed = np.zeros(len(ev), dtype=[("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "u1")])
    for k in "txyp":
        packed[k] = ev[k]
    c = fe.frames(packed, width=W, height=H, mode="fresh")
    np.testing.assert_array_equal(a.frames, c.frames)


def test_warp_scales_and_translates_before_binning() -> None:
    ev = fe.make_events([0, 1, 2], [0, 10, 45], [0, 6, 30], [1, 1, 1])
    warp = [[1.5, 0, 2], [0, 1.5, 1]]
    fr = fe.frames(ev, width=W, height=H, mode="count", warp=warp, count=1)
    f = fr.frames[0]
    assert f[1, 2] == 1 and f[10, 17] == 1  # (10, 6) -> (17, 10)
    assert fr.dropped_outside == 1  # (45, 30) -> (69.5, 46) lies right of the frame
    assert f.sum() == 2


def test_bad_inputs_raise_clear_errors(rng: np.random.Generator) -> None:
    ev = random_events(rng, 100, W, H, 0, 1000)
    with pytest.raises(FreshValueError, match="earlier than the previous"):
        fe.frames(ev[::-1], width=W, height=H)
    with pytest.raises(FreshValueError, match="outside the 10x48 sensor"):
        fe.frames(ev, width=10, height=H)
    with pytest.raises(FreshValueError, match="mode must be one of"):
        fe.frames(ev, width=W, height=H, mode="bogus")
    with pytest.raises(FreshValueError, match="window_us"):
        fe.frames(ev, width=W, height=H, window_us=0)
    with pytest.raises(FreshValueError, match="warp"):
        fe.frames(ev, width=W, height=H, warp=[1, 2, 3])
    with pytest.raises(FreshValueError, match="singular"):
        fe.frames(ev, width=W, height=H, warp=[[0, 0, 0], [0, 0, 0]])
    with pytest.raises(FreshValueError, match="one length"):
        fe.make_events([0, 1], [0], [0, 1], [0, 1])
    with pytest.raises(FreshValueError, match="fields t, x, y, p"):
        fe.frames(np.zeros(3), width=W, height=H)
    with pytest.raises(FreshValueError, match="must not decrease"):
        fe.frames(ev, width=W, height=H, timestamps_us=[5, 4])


def test_png_npy_mcap_writers_round_trip(tmp_path: Path, rng: np.random.Generator) -> None:
    ev = random_events(rng, 4_000, W, H, 0, 100_000)
    fr = fe.frames(ev, width=W, height=H, mode="fresh", window_us=25_000)
    fe.save_frames(tmp_path / "seq", fr)
    for i in range(len(fr)):
        png = cv2.imread(
            str(tmp_path / "seq" / "frames" / f"{i:05d}_event.png"), cv2.IMREAD_UNCHANGED
        )
        np.testing.assert_array_equal(png, fr.frames[i])
    index = (tmp_path / "seq" / "event_windows.csv").read_text().splitlines()
    assert index[0] == "index,name,t_start_us,t_end_us,events"
    assert index[1].startswith("0,00000_event.png,0,25000,")

    counts = fe.frames(ev, width=W, height=H, mode="count", window_us=25_000)
    fe.save_frames(tmp_path / "c", counts)
    png16 = cv2.imread(str(tmp_path / "c" / "frames" / "00001_event.png"), cv2.IMREAD_UNCHANGED)
    assert png16.dtype == np.uint16
    np.testing.assert_array_equal(png16, counts.frames[1])

    fe.save_frames(tmp_path / "f.npy", fr)
    np.testing.assert_array_equal(np.load(tmp_path / "f.npy"), fr.frames)

    from mcap.reader import make_reader

    fe.save_frames(tmp_path / "f.mcap", fr)
    with open(tmp_path / "f.mcap", "rb") as f:
        msgs = list(make_reader(f).iter_messages())
    assert len(msgs) == len(fr)
    for i, (schema, channel, message) in enumerate(msgs):
        assert schema is not None and schema.name == "foxglove.RawImage"
        assert channel.topic == "/events/frame"
        assert message.log_time == int(fr.windows_us[i, 1]) * 1000
        body = json.loads(message.data)
        assert (body["width"], body["height"], body["encoding"]) == (W, H, "mono8")
        img = np.frombuffer(base64.b64decode(body["data"]), np.uint8).reshape(H, W)
        np.testing.assert_array_equal(img, fr.frames[i])


def test_png_refuses_two_channel_frames(tmp_path: Path, rng: np.random.Generator) -> None:
    ev = random_events(rng, 100, W, H, 0, 1000)
    fr = fe.frames(ev, width=W, height=H, mode="polarity")
    with pytest.raises(FreshValueError, match="one channel"):
        fe.save_frames(tmp_path / "x", fr)


def test_epoch_times_start_at_the_first_events_window_and_big_requests_are_refused():
    t0 = 1_605_537_493_718_345  # the AEDAT4 sample's first event, Unix epoch µs
    n = 100
    t = t0 + np.arange(n) * 1000
    ev = fe.make_events(t, np.arange(n) % W, np.arange(n) % H, np.arange(n) % 2)
    fr = fe.frames(ev, width=W, height=H, window_us=33_333)
    assert len(fr.frames) == 4
    assert fr.windows_us[0][0] == t0 // 33_333 * 33_333
    assert fr.events_per_frame.sum() == n
    # anchored at 0 explicitly: 48 million empty frames, refused before any memory is taken
    with pytest.raises(FreshValueError, match="more than max_output_bytes"):
        fe.frames(ev, width=W, height=H, window_us=33_333, t0_us=0)
    with pytest.raises(FreshValueError, match="raise the limit"):
        fe.frames(ev, width=W, height=H, window_us=1, max_output_bytes=1e3)


def _layouts(ev: np.ndarray) -> dict[str, np.ndarray]:
    """The same events in the layouts other libraries hand over."""
    out: dict[str, np.ndarray] = {}
    packed = np.zeros(len(ev), dtype=[("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "u1")])
    padded = np.zeros(
        len(ev),
        dtype=np.dtype(
            {
                "names": ["p", "x", "y", "t", "extra"],
                "formats": ["i1", "<i4", "<i2", "<i8", "<f4"],
                "offsets": [1, 4, 10, 12, 20],
                "itemsize": 24,
            }
        ),
    )
    # faery.EVENTS_DTYPE and dv-processing's EventStore.numpy() dtype.
    faery = np.zeros(len(ev), dtype=[("t", "<u8"), ("x", "<u2"), ("y", "<u2"), (("p", "on"), "?")])
    dv = np.zeros(
        len(ev),
        dtype=np.dtype(
            {
                "names": ["timestamp", "x", "y", "polarity"],
                "formats": ["<i8", "<i2", "<i2", "i1"],
                "offsets": [0, 8, 10, 12],
                "itemsize": 16,
            }
        ),
    )
    for arr, names in (
        (packed, "txyp"),
        (padded, "txyp"),
        (faery, ("t", "x", "y", "on")),
        (dv, ("timestamp", "x", "y", "polarity")),
    ):
        for src, dst in zip("txyp", names, strict=True):
            arr[dst] = ev[src]
    padded["p"] = np.where(ev["p"] > 0, 1, -1)
    out.update(packed=packed, padded=padded, faery=faery, dv=dv)
    out["strided native"] = np.repeat(ev, 2)[::2]
    return out


@pytest.mark.parametrize("mode", fe.MODES)
def test_every_layout_gives_the_frames_of_the_native_layout(
    rng: np.random.Generator, mode: str
) -> None:
    ev = random_events(rng, 5_000, W, H, 0, 200_000)
    kw = {"width": W, "height": H, "mode": mode, "window_us": 20_000, "t0_us": 0}
    native = fe.frames(ev, **kw)
    if mode == "count":
        for i in range(len(native)):
            s, e = native.windows_us[i]
            np.testing.assert_array_equal(native.frames[i], oracle_counts(ev, s, e))
    for name, arr in _layouts(ev).items():
        got = fe.frames(arr, **kw)
        np.testing.assert_array_equal(got.frames, native.frames, err_msg=name)
        np.testing.assert_array_equal(got.events_per_frame, native.events_per_frame)
    cols = fe.frames(
        t=ev["t"].astype(np.int32),
        x=ev["x"],
        y=ev["y"].astype(np.int64),
        p=ev["p"].astype(bool),
        **kw,
    )
    np.testing.assert_array_equal(cols.frames, native.frames)
    # Other widths and non-contiguous columns: every third event of longer columns.
    t3, x3 = np.repeat(ev["t"], 3).astype(np.uint64), np.repeat(ev["x"], 3).astype(np.uint8)
    y3, p3 = np.repeat(ev["y"], 3).astype(np.int16), np.repeat(ev["p"], 3).astype(np.int8)
    views = fe.frames(t=t3[1::3], x=x3[::3], y=y3[2::3], p=p3[::3] * 2 - 1, **kw)
    np.testing.assert_array_equal(views.frames, native.frames)
    # With a warp and frame end times.
    warp = [[1.1, 0.05, -2.0], [-0.03, 0.9, 1.5]]
    taus = [30_000, 30_000, 90_000, 199_000]
    kw2 = {"width": W, "height": H, "mode": mode, "window_us": 25_000, "timestamps_us": taus}
    ref = fe.frames(ev, warp=warp, **kw2)
    got = fe.frames(_layouts(ev)["packed"], warp=warp, **kw2)
    np.testing.assert_array_equal(got.frames, ref.frames)
    assert got.dropped_outside == ref.dropped_outside


def test_real_peer_arrays_give_the_native_frames(rng: np.random.Generator) -> None:
    ev = random_events(rng, 3_000, W, H, 0, 100_000)
    kw = {"width": W, "height": H, "mode": "fresh", "window_us": 20_000, "t0_us": 0}
    native = fe.frames(ev, **kw).frames
    try:
        import faery  # type: ignore[import-not-found]
    except ImportError:
        faery = None
    if faery is not None:
        arr = np.zeros(len(ev), dtype=faery.EVENTS_DTYPE)
        arr["t"], arr["x"], arr["y"], arr["on"] = ev["t"], ev["x"], ev["y"], ev["p"] == 1
        np.testing.assert_array_equal(fe.frames(arr, **kw).frames, native)
    try:
        import dv_processing as dv  # type: ignore[import-not-found]
    except ImportError:
        dv = None
    if dv is not None:
        store = dv.EventStore()
        for e in ev:
            store.push_back(int(e["t"]), int(e["x"]), int(e["y"]), bool(e["p"]))
        np.testing.assert_array_equal(fe.frames(store.numpy(), **kw).frames, native)
    if faery is None and dv is None:
        pytest.skip("neither faery nor dv-processing is installed")


def test_column_errors_are_clear(rng: np.random.Generator) -> None:
    ev = random_events(rng, 2_000, W, H, 0, 100_000)
    t, x, y, p = (ev[k] for k in "txyp")
    kw = {"width": W, "height": H}
    xi = x.astype(np.int32)
    xi[1500] = -1
    with pytest.raises(
        FreshValueError, match=r"`x`: must lie in \[0, 65535\]: event 1500 has x = -1"
    ):
        fe.frames(t=t, x=xi, y=y, p=p, **kw)
    xi[1500] = 70_000
    with pytest.raises(FreshValueError, match="event 1500 has x = 70000"):
        fe.frames(t=t, x=xi, y=y, p=p, **kw)
    with pytest.raises(FreshValueError, match="event 1500 has x = 70000"):
        fe.frames(t=t, x=xi, y=y, p=p, warp=[[1, 0, 0], [0, 1, 0]], **kw)
    with pytest.raises(FreshValueError, match="outside the 10x48 sensor"):
        fe.frames(t=t, x=x, y=y, p=p, width=10, height=H)
    with pytest.raises(FreshValueError, match="earlier than the previous"):
        fe.frames(t=t[::-1], x=x, y=y, p=p, **kw)
    packed = _layouts(ev)["packed"]
    with pytest.raises(FreshValueError, match="earlier than the previous"):
        fe.frames(packed[::-1], **kw)
    with pytest.raises(FreshValueError, match="x must be integers, got dtype float64"):
        fe.frames(t=t, x=x.astype(float), y=y, p=p, **kw)
    with pytest.raises(FreshValueError, match="t must be integers, got dtype bool"):
        fe.frames(t=t > 0, x=x, y=y, p=p, **kw)
    with pytest.raises(FreshValueError, match="one length"):
        fe.frames(t=t, x=x[:-1], y=y, p=p, **kw)
    with pytest.raises(FreshValueError, match="must be 1-D"):
        fe.frames(t=t.reshape(2, -1), x=x, y=y, p=p, **kw)
    floaty = np.zeros(3, dtype=[("t", "<f8"), ("x", "<u2"), ("y", "<u2"), ("p", "u1")])
    with pytest.raises(FreshValueError, match="t must be integers"):
        fe.frames(floaty, **kw)
    with pytest.raises(FreshValueError, match="t/timestamp, x, y, p/on/polarity"):
        fe.frames(np.zeros(3, dtype=[("t", "<i8"), ("x", "<u2")]), **kw)


def test_polarity_is_on_for_any_positive_value(rng: np.random.Generator) -> None:
    ev = random_events(rng, 1_000, W, H, 0, 10_000)
    kw = {"width": W, "height": H, "count": 1, "window_us": 10_000, "t0_us": 0}
    ref = fe.frames(ev, mode="polarity", **kw).frames
    odd = ev.copy()
    odd["p"] *= 7  # ON stored as 7: still ON, and never beyond the ON plane
    np.testing.assert_array_equal(fe.frames(odd, mode="polarity", **kw).frames, ref)
    big_endian = fe.frames(
        t=ev["t"].astype(">i8"), x=ev["x"], y=ev["y"], p=ev["p"], mode="polarity", **kw
    )
    np.testing.assert_array_equal(big_endian.frames, ref)
