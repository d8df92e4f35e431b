//! `record`, `replay`, `import tum`, `devices`, `demo-build` and `bench capture`.

use std::io::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context};

use crate::capture::bench::run_capture_bench;
use crate::capture::calibration::IntrinsicsOrigin;
use crate::capture::demo::{build_demo, DemoOptions};
use crate::capture::devices::{record, start_stream, CameraMode, DeviceSpec};
use crate::capture::recording::{summarize, Recording};
use crate::capture::replay::{Pace, ReplaySource};
use crate::capture::source::{LiveStream, WhenFull};
use crate::capture::tum::{import_tum, TUM_DEFAULT_INTRINSICS};
use crate::capture::webcam::list_cameras;
use crate::capture::{Intrinsics, StreamRole};

/// Capture subcommands (flattened into the top-level command set).
#[derive(Debug, clap::Subcommand)]
pub enum CaptureCommand {
    /// Record a take from the booth's devices into a recording folder.
    Record(RecordArgs),
    /// Inspect, validate or replay a recording folder.
    Replay(ReplayArgs),
    /// Convert a public data set into a recording folder.
    #[command(subcommand)]
    Import(ImportCommand),
    /// List the cameras and depth sensors found.
    Devices,
    /// Rebuild the demo recording from the public-domain portrait (ui-assets/demo/README.md).
    DemoBuild(DemoBuildArgs),
}

/// `record`: each DEV is a webcam (V4L index, /dev/videoN or name), a recording folder,
/// `synthetic`, or `openni2[:URI]` for the depth sensor.
#[derive(Debug, clap::Args)]
pub struct RecordArgs {
    #[arg(long, value_name = "DEV")]
    pub frontal: Option<String>,
    #[arg(long, value_name = "DEV")]
    pub profile: Option<String>,
    #[arg(long, value_name = "DEV")]
    pub depth: Option<String>,
    /// Length of the take.
    #[arg(long, value_name = "N")]
    pub seconds: f64,
    /// Recording folder to create (must not exist or be empty).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Webcam resolution and rate.
    #[arg(long, default_value_t = 1280)]
    pub width: u32,
    #[arg(long, default_value_t = 720)]
    pub height: u32,
    #[arg(long, default_value_t = 30)]
    pub fps: u32,
    /// Seed of the synthetic sensor's noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Sign in to the data directory and write the booth calibration in force into the
    /// manifest (refused when the booth has none). Without it the recording is uncalibrated
    /// and its millimetres rest on nominal intrinsics.
    #[arg(long)]
    pub calibrated: bool,
}

/// `replay DIR`: without flags, plays the recording at its original pace and reports timing.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    pub dir: PathBuf,
    /// Print streams, frame counts, duration and gaps.
    #[arg(long)]
    pub info: bool,
    /// Decode every frame; fail naming the first bad file.
    #[arg(long)]
    pub validate: bool,
    /// Print --info as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Subcommand)]
pub enum ImportCommand {
    /// Import a TUM RGB-D sequence (rgb.txt, depth.txt, depth scaled by 5000).
    Tum(TumArgs),
}

#[derive(Debug, clap::Args)]
pub struct TumArgs {
    /// The TUM sequence folder.
    pub dir: PathBuf,
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Intrinsics "fx,fy,cx,cy" (default: 525,525,319.5,239.5, the TUM/ROS default).
    #[arg(long)]
    pub intrinsics: Option<String>,
}

#[derive(Debug, clap::Args)]
pub struct DemoBuildArgs {
    /// The portrait PNG (skimage/data/astronaut.png).
    #[arg(long)]
    pub portrait: PathBuf,
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
}

/// `bench capture`: recorder throughput and replay decode speed.
#[derive(Debug, clap::Args)]
pub struct BenchCaptureArgs {
    /// Frames written per stream.
    #[arg(long, default_value_t = 150)]
    pub frames: u64,
    /// Print the figures as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs a capture subcommand.
/// `data_dir` signs in when a command needs the store (`record --calibrated`).
pub fn run(
    command: CaptureCommand,
    data_dir: impl FnOnce() -> anyhow::Result<crate::store::DataDir>,
) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    match command {
        CaptureCommand::Record(args) => {
            let calibration = if args.calibrated {
                let store = crate::store::Store::open_existing(&data_dir()?)?;
                Some(store.calibration_in_force()?.ok_or_else(|| {
                    anyhow::anyhow!(
                        "--calibrated: the booth has no stored calibration (airway-booth calibrate --save)"
                    )
                })?)
            } else {
                None
            };
            run_record(&args, calibration.as_ref())
        }
        CaptureCommand::Replay(args) => run_replay(&args),
        CaptureCommand::Import(ImportCommand::Tum(args)) => run_import_tum(&args),
        CaptureCommand::Devices => run_devices(),
        CaptureCommand::DemoBuild(args) => {
            let summary = build_demo(&args.portrait, &args.out, &DemoOptions::default())?;
            writeln!(
                stdout,
                "demo recording written to {}: {} frontal frames, {} depth frames",
                args.out.display(),
                summary.frontal_frames,
                summary.depth_frames
            )?;
            Ok(())
        }
    }
}

fn run_record(
    args: &RecordArgs,
    calibration: Option<&crate::capture::calibration::CalibrationInForce>,
) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    let mode = CameraMode {
        width: args.width,
        height: args.height,
        fps: args.fps,
    };
    let chosen = [
        (StreamRole::Frontal, &args.frontal),
        (StreamRole::Profile, &args.profile),
        (StreamRole::Depth, &args.depth),
    ];
    let mut streams = Vec::new();
    for (role, device) in chosen {
        if let Some(device) = device {
            let stream = start_stream(
                role,
                &DeviceSpec::parse(device),
                mode,
                Some(args.seconds),
                args.seed,
            )
            .with_context(|| format!("cannot open the {role} device '{device}'"))?;
            writeln!(stdout, "{role}: {}", stream.info().device)?;
            streams.push(stream);
        }
    }
    if streams.is_empty() {
        bail!("nothing to record: give at least one of --frontal, --profile, --depth");
    }
    let summaries = record(streams, args.seconds, &args.out, calibration)?;
    writeln!(
        stdout,
        "recorded {} ({})",
        args.out.display(),
        IntrinsicsOrigin::of(calibration).label()
    )?;
    for s in summaries {
        writeln!(
            stdout,
            "  {}: {} frames written, {} produced, {} dropped",
            s.info.role, s.frames_written, s.counters.produced, s.counters.dropped
        )?;
    }
    Ok(())
}

fn run_replay(args: &ReplayArgs) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    let recording = Recording::open(&args.dir)?;
    if args.info {
        print_info(&recording, args.json)?;
    }
    if args.validate {
        let checked = recording.validate()?;
        writeln!(
            stdout,
            "{}: all {checked} frames decode",
            args.dir.display()
        )?;
    }
    if args.info || args.validate {
        return Ok(());
    }
    let started = Instant::now();
    let sources = ReplaySource::open_all(&args.dir, Pace::Original, false)?;
    let streams: Vec<LiveStream> = sources
        .into_iter()
        .map(|source| LiveStream::start(move || Ok(source), 8, WhenFull::DropNewest))
        .collect::<Result<_, _>>()?;
    let handles: Vec<_> = streams
        .into_iter()
        .map(|stream| {
            std::thread::spawn(move || {
                let mut received = 0u64;
                while stream.recv().is_some() {
                    received += 1;
                }
                let role = stream.info().role;
                (role, received, stream.finish())
            })
        })
        .collect();
    for handle in handles {
        let (role, received, outcome) = handle
            .join()
            .map_err(|_| anyhow::anyhow!("replay thread panicked"))?;
        let counters = outcome?;
        writeln!(
            stdout,
            "{role}: {received} frames delivered, {} dropped",
            counters.dropped
        )?;
    }
    let (first, last) = recording.time_span_ns();
    writeln!(
        stdout,
        "replayed {:.2} s of recording in {:.2} s",
        (last - first) as f64 * 1e-9,
        started.elapsed().as_secs_f64()
    )?;
    Ok(())
}

fn print_info(recording: &Recording, json: bool) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    let summaries = summarize(recording);
    if json {
        writeln!(stdout, "{}", serde_json::to_string_pretty(&summaries)?)?;
        return Ok(());
    }
    let manifest = recording.manifest();
    writeln!(
        stdout,
        "{}: format version {}, created {}, {}",
        recording.dir().display(),
        manifest.format_version,
        manifest.created,
        manifest.origin
    )?;
    match &manifest.calibration {
        Some(c) => writeln!(
            stdout,
            "  calibration v{} of {} by {}",
            c.version, c.created_at, c.created_by
        )?,
        None => writeln!(stdout, "  uncalibrated: nominal intrinsics")?,
    }
    for s in summaries {
        writeln!(
            stdout,
            "  {}: {}x{} {:?}, {} frames, {:.3} s, {:.2} fps measured, {} frame indices missing, {} gaps",
            s.role,
            s.width,
            s.height,
            s.pixel_format,
            s.frames,
            s.duration_s,
            s.measured_fps,
            s.missing_indices,
            s.gaps.len()
        )?;
        writeln!(stdout, "    device: {}", s.device)?;
        for (after, seconds) in s.gaps.iter().take(10) {
            writeln!(stdout, "    gap of {:.3} s after frame {after}", seconds)?;
        }
    }
    Ok(())
}

fn parse_intrinsics(text: &str) -> anyhow::Result<Intrinsics> {
    let values: Vec<f64> = text
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--intrinsics '{text}': expected four numbers fx,fy,cx,cy"))?;
    let [fx, fy, cx, cy] = values[..] else {
        bail!("--intrinsics '{text}': expected four numbers fx,fy,cx,cy");
    };
    Ok(Intrinsics { fx, fy, cx, cy })
}

fn run_import_tum(args: &TumArgs) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    let intrinsics = match &args.intrinsics {
        Some(text) => parse_intrinsics(text)?,
        None => TUM_DEFAULT_INTRINSICS,
    };
    let summary = import_tum(&args.dir, &args.out, intrinsics)?;
    writeln!(
        stdout,
        "imported {} colour and {} depth frames into {}",
        summary.colour_frames,
        summary.depth_frames,
        args.out.display()
    )?;
    Ok(())
}

fn run_devices() -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    match list_cameras() {
        Ok(cameras) if cameras.is_empty() => writeln!(stdout, "cameras: no cameras found")?,
        Ok(cameras) => {
            writeln!(stdout, "cameras:")?;
            for camera in cameras {
                writeln!(stdout, "  {camera}")?;
            }
        }
        Err(e) => writeln!(stdout, "cameras: no cameras found ({e})")?,
    }
    print_depth_sensors(&mut stdout)?;
    writeln!(
        stdout,
        "also available: 'synthetic' (any role) and recording folders (replayed)"
    )?;
    Ok(())
}

#[cfg(feature = "openni2")]
fn print_depth_sensors(stdout: &mut dyn std::io::Write) -> std::io::Result<()> {
    match crate::capture::openni2::list_depth_sensors() {
        Ok(sensors) if sensors.is_empty() => {
            writeln!(stdout, "depth sensors: no OpenNI depth sensors found")?
        }
        Ok(sensors) => {
            writeln!(stdout, "depth sensors:")?;
            for s in sensors {
                writeln!(stdout, "  openni2:{} ({} {})", s.uri, s.vendor, s.name)?;
            }
        }
        Err(e) => writeln!(stdout, "depth sensors: none ({e})")?,
    }
    Ok(())
}

#[cfg(not(feature = "openni2"))]
fn print_depth_sensors(stdout: &mut dyn std::io::Write) -> std::io::Result<()> {
    writeln!(
        stdout,
        "depth sensors: not searched (built without the 'openni2' feature)"
    )
}

/// Runs `bench capture`.
pub fn run_bench(args: &BenchCaptureArgs) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    let report = run_capture_bench(args.frames)?;
    if args.json {
        writeln!(stdout, "{}", serde_json::to_string_pretty(&report)?)?;
        return Ok(());
    }
    writeln!(
        stdout,
        "16-bit PNG settings on 640x480 noisy head depth maps:"
    )?;
    for c in &report.png_depth_settings {
        writeln!(
            stdout,
            "  {:>12} / {:<8}  {:6.2} ms/frame  {:7.1} KiB/frame",
            c.compression, c.filter, c.encode_ms_per_frame, c.kib_per_frame
        )?;
    }
    let w = &report.writer_booth;
    writeln!(
            stdout,
        "{}: {} frames, {:.0} frames/s, {:.2} ms CPU/frame, {:.0} KiB/frame, {:.1}x the booth's 90 frames/s",
        w.what, w.frames, w.frames_per_s, w.cpu_ms_per_frame, w.kib_per_frame, report.writer_realtime_factor
    )?;
    for t in &report.replay_decode {
        writeln!(
            stdout,
            "{}: {} frames, {:.0} frames/s, {:.2} ms CPU/frame, {:.0} KiB/frame",
            t.what, t.frames, t.frames_per_s, t.cpu_ms_per_frame, t.kib_per_frame
        )?;
    }
    Ok(())
}
