//! Recording a capture session to MCAP, and reading the recording back.
//!
//! Channels (one per stream, each message stamped with its own time, log time =
//! publish time, in nanoseconds on the sensor clock):
//!
//! | topic            | schema                         | message encoding   | log time           |
//! |------------------|--------------------------------|--------------------|--------------------|
//! | `/rgb/image`     | `foxglove.RawImage` (JSON)     | `json`             | frame τ            |
//! | `/events/packet` | none (schema id 0)             | `fresh.events.v1`  | first event's time |
//! | `/events/frame`  | `foxglove.RawImage` (JSON)     | `json`             | window end τ_n     |
//! | `/capture/window`| `fresh.capture.Window` (JSON)  | `json`             | window end τ_n     |
//!
//! `fresh.events.v1` is a packed array of 16-byte little-endian records
//! `t_us: i64, x: u16, y: u16, p: u8, 3 zero bytes` — the layout of
//! `fresh.events.EVENT_DTYPE`. Event packets hold the events the ring accepted, in
//! arrival order. An RGB frame is written once, when the first pair carrying it is
//! delivered; `/capture/window` messages carry the window statistics and the time of
//! the RGB frame paired with the window (`rgb_t_us`, `null` without RGB). A metadata
//! record `fresh.capture` holds the session settings as JSON (key `config`).
//!
//! Reading a recording back ([`read_recording`]) yields the very pairs that were
//! delivered, bit for bit, plus the event packets and the RGB frames.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use base64::Engine;

use super::error::{CaptureError, CaptureResult};
use super::session::{Pair, WindowStats};
use super::{CaptureConfig, RgbFrame};
use crate::error::EventError;
use crate::event::Event;
use crate::frames::{FrameData, FrameMode, Frames, Normalization};
use crate::output::RAW_IMAGE_SCHEMA;

/// Message encoding of `/events/packet`.
pub const EVENTS_ENCODING: &str = "fresh.events.v1";
/// Bytes per event record of `/events/packet`.
pub const EVENT_RECORD_BYTES: usize = 16;

const WINDOW_SCHEMA: &str = r#"{"title":"fresh.capture.Window","type":"object","properties":{"index":{"type":"integer"},"start_us":{"type":"integer"},"end_us":{"type":"integer"},"event_count":{"type":"integer"},"dropped":{"type":"integer"},"late":{"type":"integer"},"late_dropped":{"type":"integer"},"latency_us":{"type":"number"},"latency_from_window_end":{"type":"boolean"},"rgb_t_us":{"type":["integer","null"]},"frame_events":{"type":"integer"},"dropped_outside":{"type":"integer"}}}"#;

fn io_error(path: &Path, msg: impl std::fmt::Display) -> CaptureError {
    CaptureError::Event(EventError::io(path, std::io::Error::other(msg.to_string())))
}

fn ns(t_us: i64) -> u64 {
    // MCAP times are unsigned: times before the sensor epoch are clamped to 0.
    (t_us.max(0) as u64).saturating_mul(1000)
}

/// The name `fresh.events.frames` uses for a frame mode.
pub fn mode_name(mode: FrameMode) -> &'static str {
    match mode {
        FrameMode::Count { wide: false } => "count",
        FrameMode::Count { wide: true } => "count32",
        FrameMode::Fresh { .. } => "fresh",
        FrameMode::Folded { .. } => "folded",
        FrameMode::Normalized(_) => "normalized",
        FrameMode::Polarity => "polarity",
    }
}

fn config_json(c: &CaptureConfig) -> String {
    let (contrast, percentile) = match c.mode {
        FrameMode::Fresh { contrast } | FrameMode::Folded { contrast } => (Some(contrast), None),
        FrameMode::Normalized(Normalization::Percentile(p)) => (None, Some(p)),
        _ => (None, None),
    };
    let f = c.frame_size();
    serde_json::json!({
        "format_version": 1,
        "sensor_width": c.sensor.width,
        "sensor_height": c.sensor.height,
        "frame_width": f.width,
        "frame_height": f.height,
        "mode": mode_name(c.mode),
        "contrast": contrast,
        "percentile": percentile,
        "warp": c.warp.map(|w| w.m.to_vec()),
        "t0_us": c.t0_us,
        "window_us": c.window_us,
    })
    .to_string()
}

fn raw_image(
    t_us: i64,
    frame_id: &str,
    w: usize,
    h: usize,
    enc: &str,
    bpp: usize,
    data: &[u8],
) -> String {
    let t = ns(t_us);
    serde_json::json!({
        "timestamp": {"sec": t / 1_000_000_000, "nsec": t % 1_000_000_000},
        "frame_id": frame_id,
        "width": w,
        "height": h,
        "encoding": enc,
        "step": w * bpp,
        "data": base64::engine::general_purpose::STANDARD.encode(data),
    })
    .to_string()
}

fn rgb_encoding(channels: u32) -> Option<&'static str> {
    match channels {
        1 => Some("mono8"),
        3 => Some("rgb8"),
        4 => Some("rgba8"),
        _ => None,
    }
}

/// Encodes events as `fresh.events.v1` records.
pub fn encode_events(events: &[Event]) -> Vec<u8> {
    let mut out = Vec::with_capacity(events.len() * EVENT_RECORD_BYTES);
    for e in events {
        out.extend_from_slice(&e.t_us.to_le_bytes());
        out.extend_from_slice(&e.x.to_le_bytes());
        out.extend_from_slice(&e.y.to_le_bytes());
        out.extend_from_slice(&[e.p, 0, 0, 0]);
    }
    out
}

/// Decodes `fresh.events.v1` records.
pub fn decode_events(bytes: &[u8]) -> Option<Vec<Event>> {
    if bytes.len() % EVENT_RECORD_BYTES != 0 {
        return None;
    }
    Some(
        bytes
            .chunks_exact(EVENT_RECORD_BYTES)
            .map(|r| Event {
                t_us: i64::from_le_bytes(r[0..8].try_into().unwrap_or_default()),
                x: u16::from_le_bytes([r[8], r[9]]),
                y: u16::from_le_bytes([r[10], r[11]]),
                p: r[12],
                _pad: [0; 3],
            })
            .collect(),
    )
}

/// Writes one session's streams into an MCAP file.
pub struct Recorder {
    path: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    rgb: u16,
    packets: u16,
    frames: u16,
    windows: u16,
    seq: [u32; 4],
    last_rgb: Option<Arc<RgbFrame>>,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("path", &self.path)
            .field("seq", &self.seq)
            .finish_non_exhaustive()
    }
}

impl Recorder {
    /// Creates the file and writes the schemas, channels and the settings.
    pub fn create(path: &Path, config: &CaptureConfig) -> CaptureResult<Self> {
        if matches!(
            config.mode,
            FrameMode::Count { wide: true } | FrameMode::Polarity
        ) {
            return Err(CaptureError::config(
                "record",
                "count32 and polarity frames have no foxglove.RawImage encoding; record count, fresh, folded or normalized frames",
            ));
        }
        let err = |e: mcap::McapError| io_error(path, e);
        let file = File::create(path).map_err(|e| CaptureError::Event(EventError::io(path, e)))?;
        let mut w = mcap::Writer::with_options(
            BufWriter::with_capacity(1 << 20, file),
            mcap::WriteOptions::new()
                .profile("")
                .library(concat!("fresh-events ", env!("CARGO_PKG_VERSION"))),
        )
        .map_err(err)?;
        let image = w
            .add_schema(
                "foxglove.RawImage",
                "jsonschema",
                RAW_IMAGE_SCHEMA.as_bytes(),
            )
            .map_err(err)?;
        let window = w
            .add_schema(
                "fresh.capture.Window",
                "jsonschema",
                WINDOW_SCHEMA.as_bytes(),
            )
            .map_err(err)?;
        let none = BTreeMap::new();
        let layout = BTreeMap::from([(
            "layout".to_string(),
            "little-endian 16-byte records: t_us i64, x u16, y u16, p u8, 3 zero bytes".to_string(),
        )]);
        let rgb = w
            .add_channel(image, "/rgb/image", "json", &none)
            .map_err(err)?;
        let packets = w
            .add_channel(0, "/events/packet", EVENTS_ENCODING, &layout)
            .map_err(err)?;
        let frames = w
            .add_channel(image, "/events/frame", "json", &none)
            .map_err(err)?;
        let windows = w
            .add_channel(window, "/capture/window", "json", &none)
            .map_err(err)?;
        w.write_metadata(&mcap::records::Metadata {
            name: "fresh.capture".into(),
            metadata: BTreeMap::from([("config".to_string(), config_json(config))]),
        })
        .map_err(err)?;
        Ok(Self {
            path: path.to_path_buf(),
            writer: Some(w),
            rgb,
            packets,
            frames,
            windows,
            seq: [0; 4],
            last_rgb: None,
        })
    }

    fn write(&mut self, which: usize, t_us: i64, data: &[u8]) -> CaptureResult<()> {
        let channel_id = [self.rgb, self.packets, self.frames, self.windows][which];
        let Some(w) = self.writer.as_mut() else {
            return Err(CaptureError::Closed);
        };
        let t = ns(t_us);
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                sequence: self.seq[which],
                log_time: t,
                publish_time: t,
            },
            data,
        )
        .map_err(|e| io_error(&self.path, e))?;
        self.seq[which] += 1;
        Ok(())
    }

    /// Writes one packet of accepted events.
    pub fn record_events(&mut self, events: &[Event]) -> CaptureResult<()> {
        let Some(first) = events.first() else {
            return Ok(());
        };
        self.write(1, first.t_us, &encode_events(events))
    }

    /// Writes a delivered pair: its RGB frame (if not written yet), event frame and window.
    pub fn record_pair(&mut self, pair: &Pair) -> CaptureResult<()> {
        if let Some(rgb) = &pair.rgb {
            let new = !self.last_rgb.as_ref().is_some_and(|l| Arc::ptr_eq(l, rgb));
            if new {
                let enc = rgb_encoding(rgb.channels).ok_or_else(|| {
                    CaptureError::config(
                        "record",
                        format!("RGB frames of {} channels", rgb.channels),
                    )
                })?;
                let msg = raw_image(
                    rgb.t_us,
                    "rgb_camera",
                    rgb.width as usize,
                    rgb.height as usize,
                    enc,
                    rgb.channels as usize,
                    &rgb.data,
                );
                self.write(0, rgb.t_us, msg.as_bytes())?;
                self.last_rgb = Some(rgb.clone());
            }
        }
        let f = &pair.event_frame;
        let (enc, bpp, bytes): (&str, usize, Vec<u8>) = match &f.data {
            FrameData::U8(d) => ("mono8", 1, d.clone()),
            FrameData::U16(d) => (
                "mono16",
                2,
                d.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ),
            FrameData::F32(d) => ("32FC1", 4, d.iter().flat_map(|v| v.to_le_bytes()).collect()),
            FrameData::U32(_) => return Err(CaptureError::config("record", "count32 frames")),
        };
        let msg = raw_image(
            pair.t_us,
            "event_camera",
            f.width,
            f.height,
            enc,
            bpp,
            &bytes,
        );
        self.write(2, pair.t_us, msg.as_bytes())?;
        let s = &pair.stats;
        let win = serde_json::json!({
            "index": s.index,
            "start_us": pair.window.0,
            "end_us": pair.window.1,
            "event_count": pair.event_count,
            "dropped": pair.dropped,
            "late": pair.late,
            "late_dropped": s.late_dropped,
            "latency_us": s.latency_us,
            "latency_from_window_end": s.latency_from_window_end,
            "rgb_t_us": pair.rgb.as_ref().map(|r| r.t_us),
            "frame_events": f.events_per_frame.first().copied().unwrap_or(0),
            "dropped_outside": f.dropped_outside,
        })
        .to_string();
        self.write(3, pair.t_us, win.as_bytes())
    }

    /// Writes the summary and closes the file (idempotent).
    pub fn finish(&mut self) -> CaptureResult<()> {
        if let Some(mut w) = self.writer.take() {
            w.finish().map_err(|e| io_error(&self.path, e))?;
        }
        Ok(())
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        let _ = self.finish();
    }
}

/// A recording read back.
#[derive(Debug, Default)]
pub struct Recording {
    /// The session settings as written (JSON), if present.
    pub config_json: Option<String>,
    /// All recorded events, in arrival order.
    pub events: Vec<Event>,
    /// Every recorded RGB frame, in file order.
    pub rgb: Vec<Arc<RgbFrame>>,
    /// The delivered pairs, in order.
    pub pairs: Vec<Pair>,
}

fn json_u64(v: &serde_json::Value, k: &str) -> Option<u64> {
    v.get(k)?.as_u64()
}

fn decode_image(path: &Path, data: &[u8]) -> CaptureResult<(usize, usize, String, Vec<u8>)> {
    let bad = |what: &str| io_error(path, format!("malformed foxglove.RawImage message: {what}"));
    let v: serde_json::Value = serde_json::from_slice(data).map_err(|e| bad(&e.to_string()))?;
    let w = json_u64(&v, "width").ok_or_else(|| bad("width"))? as usize;
    let h = json_u64(&v, "height").ok_or_else(|| bad("height"))? as usize;
    let enc = v["encoding"]
        .as_str()
        .ok_or_else(|| bad("encoding"))?
        .to_string();
    let bytes = base64::engine::general_purpose::STANDARD
        .decode(v["data"].as_str().ok_or_else(|| bad("data"))?)
        .map_err(|e| bad(&e.to_string()))?;
    Ok((w, h, enc, bytes))
}

/// Reads a recording written by [`Recorder`].
pub fn read_recording(path: &Path) -> CaptureResult<Recording> {
    let bytes = std::fs::read(path).map_err(|e| CaptureError::Event(EventError::io(path, e)))?;
    let err = |e: mcap::McapError| io_error(path, e);
    let mut rec = Recording::default();
    for r in mcap::read::LinearReader::new(&bytes).map_err(err)? {
        if let mcap::records::Record::Metadata(m) = r.map_err(err)?
            && m.name == "fresh.capture"
        {
            rec.config_json = m.metadata.get("config").cloned();
        }
    }
    let mut rgb_by_t: HashMap<i64, Arc<RgbFrame>> = HashMap::new();
    let mut frames: Vec<(i64, Frames)> = vec![];
    let mut windows: Vec<serde_json::Value> = vec![];
    for m in mcap::MessageStream::new(&bytes).map_err(err)? {
        let m = m.map_err(err)?;
        let t_us = (m.log_time / 1000) as i64;
        match m.channel.topic.as_str() {
            "/events/packet" => {
                let ev = decode_events(&m.data)
                    .ok_or_else(|| io_error(path, "event packet length is not a multiple of 16"))?;
                rec.events.extend_from_slice(&ev);
            }
            "/rgb/image" => {
                let (w, h, enc, data) = decode_image(path, &m.data)?;
                let channels = match enc.as_str() {
                    "mono8" => 1,
                    "rgb8" => 3,
                    "rgba8" => 4,
                    other => return Err(io_error(path, format!("RGB encoding {other}"))),
                };
                let f = Arc::new(RgbFrame {
                    t_us,
                    width: w as u32,
                    height: h as u32,
                    channels,
                    data,
                });
                f.validate()?;
                rgb_by_t.insert(t_us, f.clone());
                rec.rgb.push(f);
            }
            "/events/frame" => {
                let (w, h, enc, data) = decode_image(path, &m.data)?;
                let data = match enc.as_str() {
                    "mono8" => FrameData::U8(data),
                    "mono16" => FrameData::U16(
                        data.chunks_exact(2)
                            .map(|b| u16::from_le_bytes([b[0], b[1]]))
                            .collect(),
                    ),
                    "32FC1" => FrameData::F32(
                        data.chunks_exact(4)
                            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                            .collect(),
                    ),
                    other => return Err(io_error(path, format!("event-frame encoding {other}"))),
                };
                frames.push((
                    t_us,
                    Frames {
                        data,
                        count: 1,
                        channels: 1,
                        height: h,
                        width: w,
                        windows_us: vec![],
                        events_per_frame: vec![],
                        dropped_outside: 0,
                    },
                ));
            }
            "/capture/window" => {
                let v: serde_json::Value = serde_json::from_slice(&m.data)
                    .map_err(|e| io_error(path, format!("malformed window message: {e}")))?;
                windows.push(v);
            }
            _ => {}
        }
    }
    if frames.len() != windows.len() {
        return Err(io_error(
            path,
            format!(
                "{} event frames but {} window records",
                frames.len(),
                windows.len()
            ),
        ));
    }
    for ((t_us, mut frame), v) in frames.into_iter().zip(windows) {
        let g = |k: &str| json_u64(&v, k).unwrap_or(0);
        let start = v["start_us"].as_i64().unwrap_or(t_us);
        let end = v["end_us"].as_i64().unwrap_or(t_us);
        let rgb = match v["rgb_t_us"].as_i64() {
            Some(t) => Some(rgb_by_t.get(&t).cloned().ok_or_else(|| {
                io_error(
                    path,
                    format!(
                        "window {} pairs RGB frame {t} us, which is not recorded",
                        g("index")
                    ),
                )
            })?),
            None => None,
        };
        frame.windows_us = vec![(start, end)];
        frame.events_per_frame = vec![g("frame_events")];
        frame.dropped_outside = g("dropped_outside");
        let stats = WindowStats {
            index: g("index"),
            events: g("event_count"),
            dropped: g("dropped"),
            late: g("late"),
            late_dropped: g("late_dropped"),
            latency_us: v["latency_us"].as_f64().unwrap_or(0.0),
            latency_from_window_end: v["latency_from_window_end"].as_bool().unwrap_or(false),
        };
        rec.pairs.push(Pair {
            t_us: end,
            window: (start, end),
            rgb,
            event_frame: frame,
            event_count: stats.events,
            dropped: stats.dropped,
            late: stats.late,
            stats,
        });
    }
    Ok(rec)
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;
    use crate::capture::{Pace, Session, SyntheticSensor};
    use crate::event::SensorSize;
    use crate::frames::{self, FrameSpec, Windows};

    #[test]
    fn events_codec_round_trips() {
        let ev = vec![Event::new(-5, 3, 65535, 1), Event::new(1 << 40, 0, 7, 0)];
        let bytes = encode_events(&ev);
        assert_eq!(bytes.len(), 32);
        assert_eq!(&bytes[0..8], &(-5i64).to_le_bytes());
        assert_eq!(decode_events(&bytes).unwrap(), ev);
        assert!(decode_events(&bytes[..31]).is_none());
    }

    #[test]
    fn recording_reads_back_the_delivered_pairs_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.mcap");
        let mut sensor = SyntheticSensor::new(64, 48, 2_000_000, 200_000, 11);
        sensor.rgb_period_us = Some(33_333);
        sensor.rgb_channels = 3;
        let mut cfg = CaptureConfig::new(SensorSize::new(64, 48));
        cfg.mode = FrameMode::Fresh { contrast: 40 };
        cfg.ring_capacity = 1 << 12;
        cfg.record = Some(path.clone());
        let session = Session::synthetic(cfg.clone(), sensor, Pace::AsFastAsPossible).unwrap();
        let mut live = vec![];
        while let Some(p) = session.next_pair(Duration::from_secs(10)).unwrap() {
            live.push(p);
        }
        let stats = session.stats();
        drop(session);
        assert!(live.len() >= 5, "{} pairs", live.len());
        let rec = read_recording(&path).unwrap();
        assert!(rec.config_json.unwrap().contains("\"window_us\":33333"));
        assert_eq!(rec.events.len() as u64, stats.consumed);
        assert_eq!(rec.pairs.len(), live.len());
        for (a, b) in live.iter().zip(&rec.pairs) {
            assert_eq!(a.t_us, b.t_us);
            assert_eq!(a.window, b.window);
            assert_eq!(a.event_frame, b.event_frame);
            assert_eq!(
                (a.event_count, a.dropped, a.late),
                (b.event_count, b.dropped, b.late)
            );
            assert_eq!(a.stats, b.stats);
            assert_eq!(a.rgb.as_deref(), b.rgb.as_deref());
        }
        assert!(rec.pairs.iter().any(|p| p.rgb.is_some()));
        // The packets rebuild the frames: the same histogramming over the same events.
        let spec = FrameSpec {
            width: 64,
            height: 48,
            windows: Windows::Regular {
                t0_us: 0,
                window_us: cfg.window_us,
                count: Some(live.len()),
            },
            mode: cfg.mode,
            warp: None,
        };
        let rebuilt = frames::build(&rec.events, &spec).unwrap();
        let plane = 64 * 48;
        let FrameData::U8(all) = &rebuilt.data else {
            panic!("fresh frames are u8")
        };
        for (i, p) in rec.pairs.iter().enumerate() {
            let FrameData::U8(one) = &p.event_frame.data else {
                panic!("u8")
            };
            assert_eq!(
                &all[i * plane..(i + 1) * plane],
                one.as_slice(),
                "window {i}"
            );
        }
    }

    #[test]
    fn count32_cannot_be_recorded() {
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = CaptureConfig::new(SensorSize::new(8, 8));
        cfg.mode = FrameMode::Count { wide: true };
        let e = Recorder::create(&dir.path().join("x.mcap"), &cfg).unwrap_err();
        assert!(e.to_string().contains("count32"), "{e}");
    }
}
