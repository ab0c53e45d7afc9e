//! The `fresh-events` command line: `info`, `convert` (events → frames) and `transcode`
//! (events → another event format).
//!
//! The standalone binary and the `fresh-events` script of the Python wheel both call
//! [`run`], so they behave identically.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::{Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};

use crate::event::SensorSize;
use crate::frames::{self, Affine2, FrameMode, FrameSpec, Windows};
use crate::io::{self, ChunkBy, ChunkIter, Format, ReadOptions, WriteOptions};
use std::fmt::Write as _;

use crate::output::{self, McapFrameWriter, NpyStackWriter, OutputKind};

/// Event-camera files and event frames, fast.
///
/// Reads Prophesee EVT3/EVT2 `.raw` and DAT, iniVation AEDAT4, CSV (`t,x,y,p`, as the
/// FRESH dataset's `events/events.txt`) and NumPy `.npy`/`.npz` files; the format is
/// detected from the file's first bytes.
#[derive(Debug, Parser)]
#[command(name = "fresh-events", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Print format, sensor size, event count, duration and rate of an event file.
    ///
    /// Example: fresh-events info recording.raw
    Info {
        /// The event file.
        file: PathBuf,
        /// Sensor size WxH for files that do not declare one (CSV, NPY).
        #[arg(long, value_parser = parse_size)]
        size: Option<SensorSize>,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Turn events into one frame per time window.
    ///
    /// Windows are anchored to a clock, never to the first event: either
    /// [t0 + n·window, t0 + (n+1)·window) or, with --timestamps, [τ_n − window, τ_n) for
    /// the frame times τ_n of the RGB camera. Without --t0-us, t0 is the start of the
    /// clock window (a multiple of the window from time 0) that holds the first event,
    /// so a file with Unix-epoch times does not begin with millions of empty frames. The
    /// output kind follows --out: a folder gets FRESH-layout PNGs
    /// (frames/NNNNN_event.png), FILE.npy one array, FILE.mcap one foxglove.RawImage per
    /// frame. An output larger than --max-output-gb (uncompressed) is refused.
    ///
    /// Example: fresh-events convert events.txt --size 800x720 --out seq/ --mode fresh
    Convert {
        /// The event file.
        file: PathBuf,
        /// Destination: a folder, FILE.npy or FILE.mcap.
        #[arg(long)]
        out: PathBuf,
        /// Window length in microseconds (default 1/30 s).
        #[arg(long, default_value_t = frames::DEFAULT_WINDOW_US)]
        window_us: i64,
        /// Start of window 0 in microseconds on the sensor clock (default: the clock
        /// window of the first event).
        #[arg(long, allow_hyphen_values = true)]
        t0_us: Option<i64>,
        /// Largest output accepted, in GB of uncompressed frames (frames × width ×
        /// height × bytes per pixel); a larger one is refused before it is written.
        #[arg(long, default_value_t = 4.0)]
        max_output_gb: f64,
        /// Frame times file: one time per line, or "name, time" (the FRESH
        /// timestamps.txt); each frame's window ends at its time.
        #[arg(long, conflicts_with = "t0_us")]
        timestamps: Option<PathBuf>,
        /// Unit of the times in --timestamps.
        #[arg(long, value_enum, default_value_t = TimeUnit::Us)]
        timestamps_unit: TimeUnit,
        /// Pixel mode.
        #[arg(long, value_enum, default_value_t = ModeArg::Fresh)]
        mode: ModeArg,
        /// Grey-level step per net event in the fresh and folded modes.
        #[arg(long, default_value_t = frames::DEFAULT_CONTRAST)]
        contrast: u8,
        /// Normalized mode: clip at this percentile of the non-zero counts instead of
        /// dividing by the maximum.
        #[arg(long)]
        percentile: Option<f64>,
        /// Frame size WxH (default: the sensor size of the file).
        #[arg(long, value_parser = parse_size)]
        size: Option<SensorSize>,
        /// Event → frame affine warp a,b,c,d,e,f: x' = a·x + b·y + c, y' = d·x + e·y + f.
        #[arg(long, value_parser = parse_warp, allow_hyphen_values = true)]
        warp: Option<Affine2>,
        /// Calibration JSON of `fresh calibrate`: its `event_to_rgb_warp` and `rgb_size`
        /// are used as --warp and --size.
        #[arg(long, conflicts_with_all = ["warp", "size"])]
        calibration: Option<PathBuf>,
        /// Hide the progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Rewrite an event file in another format (lossless for CD events and triggers).
    ///
    /// Example: fresh-events transcode events.txt --size 800x720 --out events.raw --evt 3
    Transcode {
        /// The event file.
        file: PathBuf,
        /// Destination FILE.raw, FILE.csv or FILE.npy.
        #[arg(long)]
        out: PathBuf,
        /// EVT version for .raw output.
        #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u8).range(2..=3))]
        evt: u8,
        /// Sensor size WxH for input files that do not declare one.
        #[arg(long, value_parser = parse_size)]
        size: Option<SensorSize>,
        /// Hide the progress bar.
        #[arg(long)]
        quiet: bool,
    },
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum TimeUnit {
    Us,
    Ms,
    S,
    Ns,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum ModeArg {
    Fresh,
    Folded,
    Count,
    Count32,
    Normalized,
    Polarity,
}

fn parse_size(s: &str) -> Result<SensorSize, String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("expected WxH, e.g. 800x720, got {s:?}"))?;
    let w: u16 = w
        .trim()
        .parse()
        .map_err(|_| format!("bad width in {s:?}"))?;
    let h: u16 = h
        .trim()
        .parse()
        .map_err(|_| format!("bad height in {s:?}"))?;
    if w == 0 || h == 0 {
        return Err(format!("size must be positive, got {s:?}"));
    }
    Ok(SensorSize::new(w, h))
}

fn parse_warp(s: &str) -> Result<Affine2, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| {
            p.trim()
                .parse::<f64>()
                .map_err(|_| format!("bad number {p:?} in --warp"))
        })
        .collect::<Result<_, _>>()?;
    let m: [f64; 6] = v
        .try_into()
        .map_err(|v: Vec<f64>| format!("--warp takes 6 numbers a,b,c,d,e,f, got {}", v.len()))?;
    Affine2::new(m).map_err(|e| e.to_string())
}

/// Parses a frame-times file: one time per line, or `name, time` / `name time`.
pub fn read_timestamps(path: &Path, unit_to_us: f64) -> anyhow::Result<Vec<i64>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = vec![];
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let field = line
            .rsplit([',', ' ', '\t'])
            .find(|f| !f.is_empty())
            .unwrap_or(line);
        match field.trim().parse::<f64>() {
            Ok(v) if v.is_finite() => out.push((v * unit_to_us).round() as i64),
            _ if out.is_empty() && i == 0 => continue, // a header line
            _ => bail!(
                "{}: line {}: cannot read a time from {line:?}",
                path.display(),
                i + 1
            ),
        }
    }
    if out.is_empty() {
        bail!("{}: no frame times found", path.display());
    }
    Ok(out)
}

fn progress(quiet: bool, what: &str) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::new_spinner();
    if let Ok(style) = ProgressStyle::with_template("{spinner} {elapsed_precise} {msg}") {
        pb.set_style(style);
    }
    pb.set_message(what.to_string());
    pb
}

/// Frame sink for the three output kinds.
enum Sink {
    Png(PathBuf, Option<output::WindowIndexWriter>),
    Npy(Option<Box<NpyStackWriter>>, PathBuf),
    Mcap(Option<Box<McapFrameWriter>>, PathBuf),
}

impl Sink {
    fn new(out: &Path) -> anyhow::Result<Self> {
        Ok(match OutputKind::from_path(out)? {
            OutputKind::PngDir => Sink::Png(out.to_path_buf(), None),
            OutputKind::Npy => Sink::Npy(None, out.to_path_buf()),
            OutputKind::Mcap => Sink::Mcap(None, out.to_path_buf()),
        })
    }

    fn push(&mut self, f: &frames::Frames, first_index: usize) -> anyhow::Result<()> {
        match self {
            Sink::Png(dir, index) => {
                output::write_png_frames(dir, f, first_index)?;
                if index.is_none() {
                    *index = Some(output::WindowIndexWriter::create(dir)?);
                }
                if let Some(index) = index {
                    index.append(f, first_index)?;
                }
            }
            Sink::Npy(w, path) => {
                if w.is_none() {
                    *w = Some(Box::new(NpyStackWriter::create(path, f)?));
                }
                if let Some(w) = w {
                    w.append(f)?;
                }
            }
            Sink::Mcap(w, path) => {
                if w.is_none() {
                    *w = Some(Box::new(McapFrameWriter::create(path, f.channels)?));
                }
                if let Some(w) = w {
                    w.append(f)?;
                }
            }
        }
        Ok(())
    }

    fn finish(self) -> anyhow::Result<()> {
        match self {
            Sink::Png(_, index) => {
                if let Some(index) = index {
                    index.finish()?;
                }
            }
            Sink::Npy(w, _) => {
                if let Some(w) = w {
                    w.finish()?;
                }
            }
            Sink::Mcap(w, _) => {
                if let Some(w) = w {
                    w.finish()?;
                }
            }
        }
        Ok(())
    }
}

/// Windows converted per batch when streaming a file.
const WINDOWS_PER_BATCH: i64 = 32;

/// Reads `event_to_rgb_warp` (2×3) and `rgb_size` ([width, height]) of a calibration
/// JSON written by `fresh calibrate` (docs/calibration.md).
pub fn read_calibration(path: &Path) -> anyhow::Result<(Affine2, SensorSize)> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the calibration {}", path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))?;
    let rows = v["event_to_rgb_warp"]
        .as_array()
        .filter(|r| r.len() == 2)
        .with_context(|| format!("{}: event_to_rgb_warp must be a 2x3 matrix", path.display()))?;
    let mut m = [0.0; 6];
    for (i, row) in rows.iter().enumerate() {
        let row = row.as_array().filter(|r| r.len() == 3).with_context(|| {
            format!("{}: event_to_rgb_warp must be a 2x3 matrix", path.display())
        })?;
        for (j, x) in row.iter().enumerate() {
            m[i * 3 + j] = x.as_f64().with_context(|| {
                format!("{}: event_to_rgb_warp holds a non-number", path.display())
            })?;
        }
    }
    let size = v["rgb_size"]
        .as_array()
        .filter(|s| s.len() == 2)
        .and_then(|s| Some((s[0].as_u64()?, s[1].as_u64()?)))
        .filter(|&(w, h)| (1..=65535).contains(&w) && (1..=65535).contains(&h))
        .with_context(|| format!("{}: rgb_size must be [width, height]", path.display()))?;
    let warp = Affine2::new(m).with_context(|| format!("{}: unusable warp", path.display()))?;
    Ok((warp, SensorSize::new(size.0 as u16, size.1 as u16)))
}

/// What `convert` writes besides the frames' source.
struct ConvertOptions {
    window_us: i64,
    t0_us: Option<i64>,
    timestamps: Option<(PathBuf, f64)>,
    mode: FrameMode,
    size: Option<SensorSize>,
    warp: Option<Affine2>,
    max_output_bytes: f64,
    quiet: bool,
}

/// The start of the clock window that holds the file's first event (0 for a file
/// without events): `floor(t_first / window) · window`.
fn first_window_start_us(
    file: &Path,
    options: &ReadOptions,
    window_us: i64,
) -> anyhow::Result<i64> {
    let mut decoder = io::open(file, options)?;
    let mut chunk = io::Chunk::default();
    while chunk.events.is_empty() && decoder.decode(1024, &mut chunk)? {}
    Ok(chunk
        .events
        .first()
        .map_or(0, |e| e.t_us.div_euclid(window_us) * window_us))
}

/// Refuses `frames` frames of `bytes_per_frame` beyond `limit` bytes, with the numbers.
fn check_output_size(frames: usize, bytes_per_frame: f64, limit: f64) -> anyhow::Result<()> {
    let total = frames as f64 * bytes_per_frame;
    if total > limit {
        bail!(
            "the output would hold {frames} frames, {:.2} GB uncompressed, more than \
             --max-output-gb {:.2}: check --window-us and --t0-us (or --timestamps), or \
             raise the limit",
            total / 1e9,
            limit / 1e9
        );
    }
    Ok(())
}

fn convert(file: &Path, out: &Path, o: ConvertOptions) -> anyhow::Result<()> {
    let ConvertOptions {
        window_us,
        t0_us,
        timestamps,
        mode,
        size,
        warp,
        max_output_bytes,
        quiet,
    } = o;
    if window_us <= 0 {
        bail!("--window-us must be positive, got {window_us}");
    }
    if !(max_output_bytes.is_finite() && max_output_bytes > 0.0) {
        bail!("--max-output-gb must be positive");
    }
    let options = ReadOptions::with_sensor(size);
    let mut sink = Sink::new(out)?;
    let t0_us = match t0_us {
        Some(t) => t,
        None if timestamps.is_some() => 0,
        None => {
            let t = first_window_start_us(file, &options, window_us)?;
            if t != 0 {
                eprintln!(
                    "fresh-events: windows start at t0 = {t} us, the clock window of the \
                     first event (--t0-us sets another start)"
                );
            }
            t
        }
    };
    let decoder = io::open(file, &options)?;
    let sensor = size.or(decoder.sensor()).with_context(|| {
        format!(
            "{} does not declare its sensor size: pass --size WxH",
            file.display()
        )
    })?;
    let pb = progress(quiet, "converting");
    let bytes_per_frame =
        f64::from(sensor.width) * f64::from(sensor.height) * mode.bytes_per_pixel() as f64;
    let mut written = 0usize;
    let mut events_total = 0u64;
    let mut dropped = 0u64;
    let spec_for = |windows| FrameSpec {
        width: sensor.width,
        height: sensor.height,
        windows,
        mode,
        warp,
    };
    if let Some((ts_path, unit)) = timestamps {
        // Frame times may overlap or leave gaps: read the stream, then cut.
        let ends_us = read_timestamps(&ts_path, unit)?;
        check_output_size(ends_us.len(), bytes_per_frame, max_output_bytes)?;
        let mut chunk = io::Chunk::default();
        let mut decoder = decoder;
        while decoder.decode(1 << 20, &mut chunk)? {
            pb.set_message(format!("read {} events", chunk.events.len()));
        }
        // Frame times cover the stream by batches so the frame memory stays bounded.
        for (b, ends) in ends_us.chunks(WINDOWS_PER_BATCH as usize).enumerate() {
            let f = frames::build(
                &chunk.events,
                &spec_for(Windows::EndTimes {
                    ends_us: ends.to_vec(),
                    window_us,
                }),
            )?;
            events_total += f.events_per_frame.iter().sum::<u64>();
            dropped += f.dropped_outside;
            sink.push(&f, b * WINDOWS_PER_BATCH as usize)?;
            written += f.count;
            pb.set_message(format!("{written} frames"));
        }
    } else {
        let iter = ChunkIter::new(
            decoder,
            ChunkBy::Time {
                t0_us,
                window_us: window_us * WINDOWS_PER_BATCH,
            },
        )?;
        let mut before_t0 = 0u64;
        let mut next_index = 0usize;
        let mut pending: Option<io::TimedChunk> = None;
        // Builds and writes the windows from `first` (an index on the t0 clock): first
        // any empty windows since the last batch, so that frame n is always window n.
        let mut emit = |events: &[crate::event::Event],
                        first: usize,
                        count: Option<usize>,
                        next_index: &mut usize|
         -> anyhow::Result<()> {
            let f = frames::build(
                events,
                &spec_for(Windows::Regular {
                    t0_us: t0_us + first as i64 * window_us,
                    window_us,
                    count,
                }),
            )?;
            // The frames up to this batch's end, counted before any of them is written.
            check_output_size(first + f.count, bytes_per_frame, max_output_bytes)?;
            while *next_index < first {
                let gap = (first - *next_index).min(WINDOWS_PER_BATCH as usize);
                let g = frames::build(
                    &[],
                    &spec_for(Windows::Regular {
                        t0_us: t0_us + *next_index as i64 * window_us,
                        window_us,
                        count: Some(gap),
                    }),
                )?;
                sink.push(&g, *next_index)?;
                *next_index += gap;
            }
            events_total += f.events_per_frame.iter().sum::<u64>();
            dropped += f.dropped_outside;
            sink.push(&f, first)?;
            *next_index = first + f.count;
            pb.set_message(format!("{} frames", *next_index));
            Ok(())
        };
        for chunk in iter {
            let chunk = chunk?;
            if chunk.t_end_us <= t0_us {
                before_t0 += chunk.chunk.events.len() as u64;
                continue;
            }
            // Keep one batch back: the last batch is cut at the last event, not at the
            // end of its windows.
            if let Some(prev) = pending.replace(chunk) {
                let first = ((prev.t_start_us - t0_us) / window_us) as usize;
                emit(
                    &prev.chunk.events,
                    first,
                    Some(WINDOWS_PER_BATCH as usize),
                    &mut next_index,
                )?;
            }
        }
        if let Some(last) = pending {
            let first = ((last.t_start_us - t0_us) / window_us) as usize;
            emit(&last.chunk.events, first, None, &mut next_index)?;
        }
        written = next_index;
        if before_t0 > 0 {
            eprintln!("fresh-events: {before_t0} events before t0 = {t0_us} us were not binned");
        }
    }
    sink.finish()?;
    pb.finish_and_clear();
    let warped = if warp.is_some() {
        format!(", {dropped} warped outside the frame")
    } else {
        String::new()
    };
    eprintln!(
        "fresh-events: wrote {written} frames ({events_total} events{warped}) to {}",
        out.display()
    );
    Ok(())
}

fn transcode(
    file: &Path,
    out: &Path,
    evt: u8,
    size: Option<SensorSize>,
    quiet: bool,
) -> anyhow::Result<()> {
    let ext = out
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default();
    let format = match ext.as_str() {
        "raw" if evt == 2 => Format::Evt2,
        "raw" => Format::Evt3,
        "csv" | "txt" => Format::Csv,
        "npy" => Format::Npy,
        other => bail!("cannot write .{other} files: use .raw (EVT2/EVT3), .csv or .npy"),
    };
    let mut decoder = io::open(file, &ReadOptions::with_sensor(size))?;
    let sensor = size.or(decoder.sensor());
    if matches!(format, Format::Evt2 | Format::Evt3) && sensor.is_none() {
        bail!(
            "{} does not declare its sensor size, which a .raw header needs: pass --size WxH",
            file.display()
        );
    }
    let mut enc = io::create(out, format, &WriteOptions::with_sensor(sensor))?;
    let pb = progress(quiet, "transcoding");
    let mut chunk = io::Chunk::default();
    let (mut n, mut nt) = (0u64, 0u64);
    loop {
        chunk.clear();
        let more = decoder.decode(1 << 20, &mut chunk)?;
        enc.write_events(&chunk.events)?;
        if !chunk.triggers.is_empty() {
            enc.write_triggers(&chunk.triggers)?;
        }
        n += chunk.events.len() as u64;
        nt += chunk.triggers.len() as u64;
        pb.set_message(format!("{n} events"));
        if !more {
            break;
        }
    }
    let keeps_triggers = enc.supports_triggers();
    enc.finish()?;
    pb.finish_and_clear();
    if nt > 0 && !keeps_triggers {
        eprintln!(
            "fresh-events: warning: {format} files cannot hold triggers; {nt} triggers were not written"
        );
    }
    eprintln!("fresh-events: wrote {n} events to {}", out.display());
    Ok(())
}

fn info_cmd(file: &Path, size: Option<SensorSize>, json: bool) -> anyhow::Result<()> {
    let info = io::info(file, &ReadOptions::with_sensor(size))?;
    let sensor = info
        .sensor
        .map(|s| format!("{}x{}", s.width, s.height))
        .unwrap_or_else(|| "unknown".into());
    let positive = if info.event_count > 0 {
        100.0 * info.positive_count as f64 / info.event_count as f64
    } else {
        0.0
    };
    let text = if json {
        let opt = |v: Option<i64>| v.map_or("null".to_string(), |v| v.to_string());
        let mut text = format!(
            "{{\"path\": {:?}, \"format\": \"{}\", \"width\": {}, \"height\": {}, \"event_count\": {}, \"trigger_count\": {}, \"positive_fraction\": {}, \"t_first_us\": {}, \"t_last_us\": {}, \"duration_us\": {}, \"rate_per_s\": {}, \"file_bytes\": {}}}",
            file.display().to_string(),
            info.format,
            info.sensor.map_or("null".into(), |s| s.width.to_string()),
            info.sensor.map_or("null".into(), |s| s.height.to_string()),
            info.event_count,
            info.trigger_count,
            positive / 100.0,
            opt(info.t_first_us),
            opt(info.t_last_us),
            info.duration_us(),
            info.rate_per_s(),
            info.file_bytes
        );
        text.push('\n');
        text
    } else {
        let mut t = String::new();
        let _ = writeln!(t, "file:      {}", file.display());
        let _ = writeln!(t, "format:    {}", info.format);
        let _ = writeln!(t, "sensor:    {sensor}");
        let _ = writeln!(
            t,
            "events:    {} ({positive:.2} % positive)",
            info.event_count
        );
        let _ = writeln!(t, "triggers:  {}", info.trigger_count);
        match (info.t_first_us, info.t_last_us) {
            (Some(a), Some(b)) => {
                let _ = writeln!(t, "time:      {a} .. {b} us");
                let _ = writeln!(t, "duration:  {:.6} s", info.duration_us() as f64 * 1e-6);
                let _ = writeln!(t, "rate:      {:.3} M events/s", info.rate_per_s() * 1e-6);
            }
            _ => {
                let _ = writeln!(t, "time:      no events");
            }
        }
        let _ = writeln!(t, "size:      {} bytes", info.file_bytes);
        t
    };
    write_stdout(&text)
}

/// Writes `text` to standard output; a closed pipe (`fresh-events info F | head -1`)
/// ends the command quietly, as Unix tools do, instead of panicking in `println!`.
fn write_stdout(text: &str) -> anyhow::Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}

/// Runs the command line on `args` (the first one is the program name); returns the
/// process exit code (0 success, 1 failure, 2 usage error).
pub fn run<I, T>(args: I) -> i32
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let cli = match Cli::try_parse_from(args) {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return code;
        }
    };
    let result = match cli.command {
        Command::Info { file, size, json } => info_cmd(&file, size, json),
        Command::Convert {
            file,
            out,
            window_us,
            t0_us,
            timestamps,
            timestamps_unit,
            mode,
            contrast,
            percentile,
            size,
            warp,
            calibration,
            max_output_gb,
            quiet,
        } => {
            let calibrated = calibration.as_deref().map(read_calibration).transpose();
            let unit = match timestamps_unit {
                TimeUnit::Us => 1.0,
                TimeUnit::Ms => 1e3,
                TimeUnit::S => 1e6,
                TimeUnit::Ns => 1e-3,
            };
            let name = match mode {
                ModeArg::Fresh => "fresh",
                ModeArg::Folded => "folded",
                ModeArg::Count => "count",
                ModeArg::Count32 => "count32",
                ModeArg::Normalized => "normalized",
                ModeArg::Polarity => "polarity",
            };
            calibrated
                .and_then(|c| {
                    let (size, warp) = match c {
                        Some((w, s)) => (Some(s), Some(w)),
                        None => (size, warp),
                    };
                    Ok((
                        FrameMode::from_name(name, contrast, percentile)?,
                        size,
                        warp,
                    ))
                })
                .and_then(|(mode, size, warp)| {
                    convert(
                        &file,
                        &out,
                        ConvertOptions {
                            window_us,
                            t0_us,
                            timestamps: timestamps.map(|p| (p, unit)),
                            mode,
                            size,
                            warp,
                            max_output_bytes: max_output_gb * 1e9,
                            quiet,
                        },
                    )
                })
        }
        Command::Transcode {
            file,
            out,
            evt,
            size,
            quiet,
        } => transcode(&file, &out, evt, size, quiet),
    };
    match result {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("fresh-events: error: {e:#}");
            1
        }
    }
}

/// [`run`] for a binary's `main`.
pub fn main_with_args<I, T>(args: I) -> ExitCode
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    ExitCode::from(run(args).clamp(0, 255) as u8)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `--help` opens with what the tool does (the doc comment), not the crate's
    /// description, and the command definition is consistent.
    #[test]
    fn help_says_what_the_tool_does() {
        use clap::CommandFactory;
        let cmd = Cli::command();
        cmd.clone().debug_assert();
        let about = cmd.get_about().map(|a| a.to_string()).unwrap_or_default();
        assert_eq!(about, "Event-camera files and event frames, fast");
        let long = cmd
            .get_long_about()
            .map(|a| a.to_string())
            .unwrap_or_default();
        assert!(
            long.contains("detected from the file's first bytes"),
            "{long}"
        );
    }

    #[test]
    fn calibration_files_give_warp_and_size() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.json");
        std::fs::write(
            &p,
            r#"{"schema":"fresh.calibration","event_to_rgb_warp":[[1.25,0,10.5],[0,1.5,-3]],"rgb_size":[800,720]}"#,
        )
        .unwrap();
        let (w, s) = read_calibration(&p).unwrap();
        assert_eq!(w.m, [1.25, 0.0, 10.5, 0.0, 1.5, -3.0]);
        assert_eq!(s, SensorSize::new(800, 720));
        std::fs::write(
            &p,
            r#"{"event_to_rgb_warp":[[1,0,0]],"rgb_size":[800,720]}"#,
        )
        .unwrap();
        assert!(format!("{:#}", read_calibration(&p).unwrap_err()).contains("2x3"));
        std::fs::write(
            &p,
            r#"{"event_to_rgb_warp":[[1,0,0],[0,1,0]],"rgb_size":[0,720]}"#,
        )
        .unwrap();
        assert!(format!("{:#}", read_calibration(&p).unwrap_err()).contains("rgb_size"));
    }

    #[test]
    fn sizes_and_warps_parse() {
        assert_eq!(parse_size("800x720"), Ok(SensorSize::new(800, 720)));
        assert!(parse_size("800").is_err());
        assert!(parse_size("0x5").is_err());
        assert!(parse_warp("1,0,2,0,1,-3").is_ok());
        assert!(parse_warp("1,0,2").is_err());
        assert!(parse_warp("0,0,0,0,0,0").is_err());
    }

    #[test]
    fn timestamps_files_parse_with_names_and_headers() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("timestamps.txt");
        std::fs::write(&p, "name, ts\n00000_rgb.png, 33333\n00001_rgb.png, 66666\n").unwrap();
        assert_eq!(read_timestamps(&p, 1.0).unwrap(), vec![33333, 66666]);
        std::fs::write(&p, "0.5\n1.0\n").unwrap();
        assert_eq!(read_timestamps(&p, 1e6).unwrap(), vec![500_000, 1_000_000]);
        std::fs::write(&p, "1\nbad\n").unwrap();
        assert!(read_timestamps(&p, 1.0).is_err());
    }
}
