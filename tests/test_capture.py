"""fresh.capture: push, replay, synthetic sources, MCAP recording and playback."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

import fresh.events as fe
from conftest import random_events
from fresh import _fresh
from fresh.capture import Session
from fresh.exceptions import CaptureWouldBlockError, FreshError, FreshValueError

W, H = 64, 48


def _frames(ev: np.ndarray, n: int, mode: str = "fresh") -> np.ndarray:
    return fe.frames(ev, width=W, height=H, mode=mode, t0_us=0, window_us=10_000, count=n).frames


def test_push_session_matches_frames_and_pairs_rgb(rng) -> None:
    ev = random_events(rng, 20_000, W, H, 0, 50_000)
    rgb = [np.full((H, W, 3), k, np.uint8) for k in range(6)]
    with Session(width=W, height=H, window_us=10_000, mode="fresh") as s:
        for k, f in enumerate(rgb):
            s.push_rgb(f, t_us=k * 10_000)
        s.push_events(ev[:5000])
        s.push_events(t=ev["t"][5000:], x=ev["x"][5000:], y=ev["y"][5000:], p=ev["p"][5000:])
        s.close()
        pairs = list(s)
        stats = s.stats()
    assert [p.t_us for p in pairs] == [10_000, 20_000, 30_000, 40_000, 50_000]
    assert pairs[1].window_us == (10_000, 20_000)
    expect = _frames(ev, 5)
    for i, p in enumerate(pairs):
        assert p.event_frame.dtype == np.uint8 and p.event_frame.shape == (H, W)
        assert np.array_equal(p.event_frame, expect[i])
        assert p.rgb is not None and p.rgb.shape == (H, W, 3)
    assert sum(p.event_count for p in pairs) == len(ev)
    assert stats.produced == stats.consumed == len(ev) and stats.dropped == 0
    with pytest.raises(FreshError, match="closed"):
        s.push_events(ev[:1])


def test_blocking_push_from_the_collecting_thread_raises_instead_of_hanging() -> None:
    n = 100_000
    ev = np.zeros(n, dtype=fe.EVENT_DTYPE)
    ev["t"] = np.arange(n)
    ev["x"] = np.arange(n) % W
    with Session(width=W, height=H, window_us=10, capacity=1 << 12, pair_queue=1) as s:
        with pytest.raises(TimeoutError):
            s.next_pair(timeout_s=0)  # this thread collects
        pos, refused, pairs = 0, 0, 0
        while pos < n:
            try:
                s.push_events(ev[pos : pos + 8192])
                pos = min(pos + 8192, n)
            except CaptureWouldBlockError as e:
                assert "next_pair" in str(e)
                pos += e.accepted
                refused += 1
                while True:
                    try:
                        if s.next_pair(timeout_s=0.001) is None:
                            break
                        pairs += 1
                    except TimeoutError:
                        break
        s.close()
        pairs += len(list(s))
        st = s.stats()
    assert refused > 0
    assert pairs == n // 10
    assert st.produced == st.consumed == n and st.dropped == 0


def test_session_without_rgb_and_bad_input() -> None:
    with Session(width=W, height=H, window_us=1000) as s:
        with pytest.raises(FreshValueError, match="outside"):
            s.push_events(fe.make_events([0], [W], [0], [1]))
        with pytest.raises(FreshValueError):
            s.push_events(np.zeros(3, np.int64))
        with pytest.raises(FreshValueError):
            s.push_rgb(np.zeros((4, 4, 3), np.float32), 0)
        s.push_events(fe.make_events([10, 2500], [1, 2], [1, 2], [1, 0]))
        s.close()
        pairs = list(s)
    assert [p.rgb for p in pairs] == [None, None, None]
    with pytest.raises(FreshValueError, match="full_policy"):
        Session(width=W, height=H, full_policy="never")  # type: ignore[arg-type]


def test_drop_policy_counts_what_it_drops(rng) -> None:
    ev = random_events(rng, 10_000, W, H, 0, 20_000)
    with Session(width=W, height=H, window_us=10_000, full_policy="drop", capacity=1024) as s:
        accepted, dropped = s.push_events(ev)
        s.close()
        pairs = list(s)
        st = s.stats()
    assert accepted + dropped == len(ev) and dropped > 0
    assert st.produced == st.consumed + st.dropped
    assert sum(p.dropped for p in pairs) == st.dropped
    assert sum(p.event_count for p in pairs) == st.consumed


def test_replay_from_file_and_rgb_folder(rng, tmp_path: Path) -> None:
    cv2 = pytest.importorskip("cv2")
    ev = random_events(rng, 30_000, W, H, 0, 100_000)
    path = tmp_path / "ev.npy"
    fe.write(path, ev, format="npy")
    seq = tmp_path / "seq"
    (seq / "frames").mkdir(parents=True)
    lines = []
    for k in range(3):
        img = np.zeros((H, W, 3), np.uint8)
        img[..., 0] = 10 * k + 1  # red channel
        cv2.imwrite(str(seq / "frames" / f"{k:05d}_rgb.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        lines.append(f"{k:05d}_rgb.png, {(k + 1) * 0.03:.6f}")
    (seq / "timestamps.txt").write_text("\n".join(lines) + "\n")
    # Real-time pace: an as-fast-as-possible source can publish several RGB frames before
    # the worker looks at the latest-value slot, which then pairs only the newest.
    with Session.replay(path, seq, realtime=True, width=W, height=H, window_us=30_000) as s:
        pairs = list(s)
    assert [p.t_us for p in pairs] == [30_000, 60_000, 90_000, 120_000]
    assert [p.rgb_t_us for p in pairs[:3]] == [30_000, 60_000, 90_000]
    assert pairs[2].rgb is not None and pairs[2].rgb[0, 0].tolist() == [21, 0, 0]
    expect = fe.frames(ev, width=W, height=H, t0_us=0, window_us=30_000, count=4).frames
    assert all(np.array_equal(p.event_frame, e) for p, e in zip(pairs, expect, strict=True))


def test_replay_with_rgb_video(rng, tmp_path: Path) -> None:
    cv2 = pytest.importorskip("cv2")
    from fresh.capture import load_rgb_video
    from fresh.dataset import DatasetError

    ev = random_events(rng, 20_000, W, H, 0, 200_000)
    video = tmp_path / "rgb.avi"
    out = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (W, H))
    assert out.isOpened()
    levels = [30, 90, 150, 210]
    for v in levels:
        out.write(np.full((H, W, 3), (0, 0, v), np.uint8))  # BGR: red = v
    out.release()
    frames, t_us = load_rgb_video(video)
    assert t_us == [0, 40_000, 80_000, 120_000]  # 25 fps presentation times
    assert all(abs(int(f[..., 0].mean()) - v) <= 3 for f, v in zip(frames, levels, strict=True))
    assert all(f[..., 2].mean() < 5 for f in frames)  # RGB order, not BGR
    # Times from a side file win over the container's; a wrong count is an error.
    (tmp_path / "rgb.txt").write_text("".join(f"{k}, {10_000 + k * 50_000}\n" for k in range(4)))
    with Session.replay(ev, video, realtime=True, width=W, height=H, window_us=50_000) as s:
        pairs = list(s)
    assert [p.rgb_t_us for p in pairs] == [10_000, 60_000, 110_000, 160_000]
    assert abs(int(pairs[2].rgb[..., 0].mean()) - 150) <= 3
    with pytest.raises(DatasetError, match="4 frames but 2 timestamps"):
        load_rgb_video(video, [0, 1])
    with pytest.raises(DatasetError, match="cannot open"):
        load_rgb_video(tmp_path / "missing.avi")


def test_realtime_replay_is_paced(rng) -> None:
    ev = random_events(rng, 40_000, W, H, 0, 200_000)  # 10 source batches
    t = time.perf_counter()
    with Session.replay(ev, realtime=True, speed=1.0, width=W, height=H, window_us=50_000) as s:
        pairs = list(s)
    assert len(pairs) == 4
    assert time.perf_counter() - t > 0.15
    assert all(p.latency_from_window_end for p in pairs)


def test_synthetic_session_is_deterministic() -> None:
    def run() -> list[np.ndarray]:
        with Session.synthetic(
            W,
            H,
            rate_hz=1_000_000,
            duration_us=100_000,
            seed=5,
            rgb_period_us=33_333,
            window_us=20_000,
        ) as s:
            out = list(s)
        assert len(out) == 5 and out[-1].rgb is not None
        assert sum(p.event_count for p in out) == 100_000
        return [p.event_frame for p in out]

    a, b = run(), run()
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def test_iteration_waits_without_the_gil_and_times_out() -> None:
    s = Session(width=W, height=H, window_us=1000)
    with pytest.raises(TimeoutError):
        s.next_pair(timeout_s=0.12)
    ticks: list[int] = []

    def tick() -> None:
        for i in range(10):
            time.sleep(0.01)
            ticks.append(i)

    th = threading.Thread(target=tick)
    th.start()
    with pytest.raises(TimeoutError):
        s.next_pair(timeout_s=0.2)
    during = len(ticks)  # before join: what the other thread did while we waited
    th.join()
    assert during >= 5, during
    s.stop()
    assert s.next_pair() is None


def test_keyboard_interrupt_stops_the_session() -> None:
    import _thread
    import signal

    # interrupt_main does nothing while SIGINT is ignored, which a process started in
    # the background by a non-interactive shell inherits (CI): handle it as Python does
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    s = Session(width=W, height=H, window_us=1000)
    timer = threading.Timer(0.2, _thread.interrupt_main)
    guard = threading.Timer(10.0, s.stop)  # no interrupt: the loop ends and the test fails
    timer.start()
    guard.start()
    t = time.perf_counter()
    try:
        with pytest.raises(KeyboardInterrupt):
            for _ in s:
                pass
    finally:
        guard.cancel()
        signal.signal(signal.SIGINT, previous)
    assert time.perf_counter() - t < 2.0
    assert s.next_pair() is None  # stopped, threads joined
    with pytest.raises(FreshError):
        s.push_events(fe.make_events([0], [0], [0], [0]))


def test_record_and_replay_mcap_bit_exact(tmp_path: Path) -> None:
    mcap_reader = pytest.importorskip("mcap.reader")
    path = tmp_path / "s.mcap"
    with Session.synthetic(
        W, H, rate_hz=500_000, duration_us=150_000, seed=9, rgb_period_us=33_333, record=path
    ) as s:
        live = list(s)
    assert len(live) >= 4
    with Session.replay_mcap(path) as r:
        back = list(r)
    assert len(back) == len(live)
    for a, b in zip(live, back, strict=True):
        assert (a.index, a.t_us, a.window_us, a.event_count, a.dropped, a.late) == (
            b.index,
            b.t_us,
            b.window_us,
            b.event_count,
            b.dropped,
            b.late,
        )
        assert a.latency_us == b.latency_us and a.rgb_t_us == b.rgb_t_us
        assert a.event_frame.dtype == b.event_frame.dtype
        assert np.array_equal(a.event_frame, b.event_frame)
        assert a.rgb is not None and b.rgb is not None and np.array_equal(a.rgb, b.rgb)
    assert r.recorded_events is not None and len(r.recorded_events) == 75_000
    assert r.recorded_config is not None and r.recorded_config["window_us"] == 33_333
    # The packets rebuild the recorded frames.
    rebuilt = fe.frames(r.recorded_events, width=W, height=H, count=len(back)).frames
    assert all(np.array_equal(p.event_frame, f) for p, f in zip(back, rebuilt, strict=True))
    # Any MCAP reader sees the channels.
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f)
        topics: dict[str, int] = {}
        packet_bytes = 0
        for schema, channel, message in reader.iter_messages():
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
            if channel.topic == "/events/packet":
                assert channel.message_encoding == "fresh.events.v1" and schema is None
                packet_bytes += len(message.data)
            if channel.topic == "/rgb/image":
                assert schema is not None and schema.name == "foxglove.RawImage"
    assert topics["/events/frame"] == len(live) == topics["/capture/window"]
    assert 1 <= topics["/rgb/image"] <= 5
    assert packet_bytes == 16 * 75_000
    with open(path, "rb") as f:
        data = b"".join(
            m.data
            for _, c, m in mcap_reader.make_reader(f).iter_messages()
            if c.topic == "/events/packet"
        )
    raw = np.frombuffer(data, dtype=fe.EVENT_DTYPE)
    assert np.array_equal(raw, r.recorded_events)


def test_calibration_warp_is_applied(tmp_path: Path) -> None:
    import json

    cal = {
        "schema": "fresh.calibration",
        "version": 1,
        "rgb": {"K": np.eye(3).tolist(), "dist": [0] * 5, "size": [2 * W, 2 * H], "rms_px": 0.1},
        "event": {"K": np.eye(3).tolist(), "dist": [0] * 5, "size": [W, H], "rms_px": 0.1},
        "event_to_rgb_warp": [[2, 0, 1], [0, 2, 3]],
        "warp_model": "scale_translation",
        "warp_rms_px": 0.0,
        "K": np.eye(3).tolist(),
        "rgb_size": [2 * W, 2 * H],
        "event_size": [W, H],
    }
    p = tmp_path / "c.json"
    p.write_text(json.dumps(cal))
    ev = fe.make_events([0, 10], [5, 7], [4, 9], [1, 1])
    with Session(width=W, height=H, window_us=1000, mode="count", calibration=p) as s:
        s.push_events(ev)
        s.close()
        (pair,) = list(s)
    assert pair.event_frame.shape == (2 * H, 2 * W)
    assert pair.event_frame[11, 11] == 1 and pair.event_frame[21, 15] == 1
    assert pair.event_frame.sum() == 2


def test_stub_lists_the_capture_names() -> None:
    for name in ("CaptureSession", "CaptureSettings", "read_capture_recording"):
        assert hasattr(_fresh, name)
