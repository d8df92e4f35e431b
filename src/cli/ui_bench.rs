//! `airway-booth bench ui`: the capture screen's frame time in two scenarios (issue targets:
//! under 33 ms per frame at the 99th percentile).
//!
//! - `two-cameras`: two colour replay streams at 30 fps plus live landmarking.
//! - `depth-save` (issue 12's worst case): two colour streams and a depth stream at 30 fps
//!   play while the 16 s clip of the `depth_scan` step is stored — about a thousand frames,
//!   the depth ones encoded as 16-bit PNG, each file fsynced. Besides the UI frame time during
//!   the save it reports the longest gap in the gate metrics the screen received (goal: none
//!   longer than 100 ms), sampled once per UI frame, so gaps are measured to within one
//!   frame interval (16.7 ms).
//!
//! The window is driven headless: each frame runs the whole egui pass of the application
//! (`BoothApp::ui`: reading the booth's state, uploading changed frames as textures, layout)
//! and its tessellation, which is the CPU work a frame costs on the UI thread. GPU
//! rasterisation is not included (this machine renders with a software rasteriser that says
//! nothing about a booth PC's graphics card).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;

use crate::booth::{BoothCommand, BoothSettings, StreamSource};
use crate::capture::devices::{demo_recording_dir, DEMO_DIR_ENV};
use crate::capture::recording::create_recording;
use crate::capture::{Frame, Recording, StreamRole};
use crate::domain::{BedsideAssessment, Consent, Consultation, Identity, Patient};
use crate::protocol::{Protocol, StepKind};
use crate::store::{DataDir, RowId, Store};
use crate::ui::BoothApp;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum UiScenario {
    /// Two colour streams at 30 fps with live landmarks.
    TwoCameras,
    /// Two colour streams and depth at 30 fps while the depth scan's clip is stored.
    DepthSave,
    /// Both, one after the other.
    All,
}

#[derive(Debug, clap::Args)]
pub struct BenchUiArgs {
    /// How long to run the capture screen in the two-cameras scenario.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    #[arg(long, value_enum, default_value_t = UiScenario::All)]
    pub scenario: UiScenario,
    /// Print the figures as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Frame interval of the booth's HD webcams.
const FRAME_NS: i64 = 33_333_333;
/// A 60 Hz display: the UI thread sleeps for the rest of the vsync interval.
const VSYNC: Duration = Duration::from_micros(16_667);
/// The step whose clip the depth-save scenario stores.
const DEPTH_SCAN_STEP: &str = "depth_scan";
/// How long the depth-save scenario waits for the save before giving up.
const SAVE_TIMEOUT: Duration = Duration::from_secs(180);

pub fn run(args: &BenchUiArgs) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    let work = tempfile_dir()?;
    let result = (|| {
        let mut reports = serde_json::Map::new();
        if matches!(args.scenario, UiScenario::TwoCameras | UiScenario::All) {
            reports.insert("two_cameras".into(), two_cameras(args, &work, &mut stdout)?);
        }
        if matches!(args.scenario, UiScenario::DepthSave | UiScenario::All) {
            reports.insert("depth_save".into(), depth_save(args, &work, &mut stdout)?);
        }
        if args.json {
            writeln!(stdout, "{}", serde_json::to_string_pretty(&reports)?)?;
        }
        Ok(())
    })();
    std::fs::remove_dir_all(&work).with_context(|| format!("cannot remove {}", work.display()))?;
    result
}

/// Frame times (ms) of the headless UI, and the booth state seen at each frame.
struct Driver {
    app: BoothApp,
    ctx: egui::Context,
    frame_ms: Vec<(Instant, f64)>,
}

impl Driver {
    fn new(app: BoothApp) -> Driver {
        Driver {
            app,
            ctx: egui::Context::default(),
            frame_ms: Vec::new(),
        }
    }

    /// Runs one UI frame and sleeps for the rest of the vsync interval.
    fn frame(&mut self) {
        let screen = egui::Rect::from_min_size(egui::Pos2::ZERO, egui::vec2(1400.0, 900.0));
        let input = egui::RawInput {
            screen_rect: Some(screen),
            ..Default::default()
        };
        let t0 = Instant::now();
        let app = &mut self.app;
        let mut output = self.ctx.run_ui(input, |ui| app.ui(ui));
        let _primitives = self.ctx.tessellate(output.shapes, output.pixels_per_point);
        // No GPU here: the new textures' pixels were prepared above, their upload is the
        // renderer's work, which this benchmark leaves out (see the module doc).
        output.textures_delta.clear();
        let spent = t0.elapsed();
        self.frame_ms.push((t0, spent.as_secs_f64() * 1e3));
        std::thread::sleep(VSYNC.saturating_sub(spent));
    }
}

/// Median, p99 and max of `samples` (ms).
fn summary(samples: &[f64]) -> serde_json::Value {
    let mut sorted = samples.to_vec();
    sorted.sort_by(f64::total_cmp);
    let quantile = |q: f64| {
        sorted
            .get(((sorted.len().max(1) - 1) as f64 * q).round() as usize)
            .copied()
    };
    serde_json::json!({
        "frames": sorted.len(),
        "median_ms": quantile(0.5),
        "p99_ms": quantile(0.99),
        "max_ms": sorted.last(),
    })
}

fn ms(v: &serde_json::Value, key: &str) -> String {
    v[key].as_f64().map_or("–".into(), |x| format!("{x:.2} ms"))
}

fn streams_json(view: &crate::booth::BoothView) -> Vec<serde_json::Value> {
    view.streams
        .iter()
        .map(|s| {
            serde_json::json!({
                "role": s.role.name(),
                "fps": s.fps,
                "frames_received": s.frames_received,
                "frames_dropped": s.frames_dropped,
                "landmark_latency_ms": s.latency_ms,
            })
        })
        .collect()
}

fn print_streams(out: &mut dyn Write, view: &crate::booth::BoothView) -> std::io::Result<()> {
    for s in &view.streams {
        writeln!(
            out,
            "  {}: {:.1} fps received, {} dropped, landmarks {} after capture",
            s.role.name(),
            s.fps,
            s.frames_dropped,
            s.latency_ms.map_or("–".into(), |ms| format!("{ms:.1} ms"))
        )?;
    }
    Ok(())
}

fn two_cameras(
    args: &BenchUiArgs,
    work: &Path,
    out: &mut dyn Write,
) -> anyhow::Result<serde_json::Value> {
    let recording = work.join("two-cameras-30fps");
    let count = ((args.seconds + 2.0) * 30.0).ceil() as usize;
    write_recording(
        &recording,
        &[StreamRole::Frontal, StreamRole::Profile],
        count,
    )?;
    let (store, consultation) = bench_store(&work.join("data-two-cameras"))?;
    let mut settings = BoothSettings::demo()?;
    let source = StreamSource::Device(recording.display().to_string());
    settings.frontal = source.clone();
    settings.profile = source;
    settings.depth = StreamSource::Off;
    let mut app = BoothApp::new(store, "bench".into(), settings);
    app.start_capture(consultation);
    let mut driver = Driver::new(app);
    let start = Instant::now();
    while start.elapsed().as_secs_f64() < args.seconds {
        driver.frame();
    }
    let view = driver.app.booth_view().context("the booth did not start")?;
    let frames: Vec<f64> = driver.frame_ms.iter().map(|f| f.1).collect();
    let mut report = summary(&frames);
    report["target_ms"] = 33.0.into();
    report["streams"] = streams_json(&view).into();
    if !args.json {
        writeln!(out,
            "capture screen, 2 colour streams at 30 fps + landmarks: {} frames, median {}, p99 {}, max {} (target < 33 ms)",
            frames.len(),
            ms(&report, "median_ms"),
            ms(&report, "p99_ms"),
            ms(&report, "max_ms"),
        )?;
        print_streams(out, &view)?;
    }
    Ok(report)
}

/// Restores the demo-recording variable when the scenario ends.
struct DemoDirOverride(Option<std::ffi::OsString>);

impl DemoDirOverride {
    /// Points the booth's demo source at `dir`. Called before the booth starts any thread.
    fn set(dir: &Path) -> DemoDirOverride {
        let previous = std::env::var_os(DEMO_DIR_ENV);
        std::env::set_var(DEMO_DIR_ENV, dir);
        DemoDirOverride(previous)
    }
}

impl Drop for DemoDirOverride {
    fn drop(&mut self) {
        match self.0.take() {
            Some(previous) => std::env::set_var(DEMO_DIR_ENV, previous),
            None => std::env::remove_var(DEMO_DIR_ENV),
        }
    }
}

fn depth_save(
    args: &BenchUiArgs,
    work: &Path,
    out: &mut dyn Write,
) -> anyhow::Result<serde_json::Value> {
    // Three seconds of three streams at 30 fps, replayed in a loop (timestamps keep
    // increasing), as the demo source does: the booth's rings see a continuous 30 fps feed.
    let recording = work.join("three-streams-30fps");
    write_recording(
        &recording,
        &[StreamRole::Frontal, StreamRole::Profile, StreamRole::Depth],
        90,
    )?;
    let (store, consultation) = bench_store(&work.join("data-depth-save"))?;
    let mut settings = BoothSettings::demo()?;
    let mut protocol: Protocol = settings.protocol.clone();
    let clip_seconds = protocol
        .step(DEPTH_SCAN_STEP)
        .and_then(|s| match s.kind {
            StepKind::Movement { clip_seconds } => Some(clip_seconds),
            StepKind::Still => None,
        })
        .context("the booth protocol has no depth_scan movement step")?;
    // The depth scan first, then a step whose gates the demo face holds, so that gate metrics
    // are due on screen while the clip is stored.
    protocol
        .steps
        .retain(|s| s.id == DEPTH_SCAN_STEP || s.id == "frontal_neutral");
    protocol
        .steps
        .sort_by_key(|s| (s.id != DEPTH_SCAN_STEP) as u8);
    settings.protocol = protocol;
    let _demo = DemoDirOverride::set(&recording);
    let mut app = BoothApp::new(store, "bench".into(), settings);
    app.start_capture(consultation);
    let mut driver = Driver::new(app);
    let view = |d: &Driver| d.app.booth_view().context("the booth did not start");

    // Let the step run long enough for its whole clip to be in the rings.
    let start = Instant::now();
    let mut analysing_since = None;
    loop {
        driver.frame();
        let v = view(&driver)?;
        if let Some(fatal) = v.fatal {
            anyhow::bail!("the booth stopped: {fatal}");
        }
        if v.gate_updates > 0 && analysing_since.is_none() {
            analysing_since = Some(Instant::now());
        }
        if analysing_since.is_some_and(|t| t.elapsed().as_secs_f64() > clip_seconds + 0.5) {
            break;
        }
        anyhow::ensure!(
            start.elapsed() < Duration::from_secs(120),
            "the booth never analysed the frontal stream: {v:?}"
        );
    }
    let before = view(&driver)?;
    let first_save_frame = driver.frame_ms.len();
    anyhow::ensure!(
        driver.app.send_booth_command(BoothCommand::ManualCapture {
            reason: "bench ui: depth scan".into(),
        }),
        "the capture screen is not open"
    );
    let save_start = Instant::now();
    let mut last_gate = (save_start, before.gate_updates);
    let mut longest_gap = Duration::ZERO;
    let mut gate_updates_during_save = 0u64;
    let save_end = loop {
        driver.frame();
        let v = view(&driver)?;
        let now = Instant::now();
        if v.gate_updates != last_gate.1 {
            longest_gap = longest_gap.max(now - last_gate.0);
            gate_updates_during_save += v.gate_updates.saturating_sub(last_gate.1);
            last_gate = (now, v.gate_updates);
        }
        if let Some(message) = v.message.as_deref().filter(|m| m.contains("not saved")) {
            anyhow::bail!("the depth scan was not saved: {message}");
        }
        if v.captures_stored > before.captures_stored {
            longest_gap = longest_gap.max(now - last_gate.0);
            break now;
        }
        anyhow::ensure!(
            save_start.elapsed() < SAVE_TIMEOUT,
            "the depth scan was not stored within {SAVE_TIMEOUT:?}: {v:?}"
        );
    };
    let during: Vec<f64> = driver.frame_ms[first_save_frame..]
        .iter()
        .map(|f| f.1)
        .collect();
    let after = view(&driver)?;
    let stored = after.captures_stored - before.captures_stored;
    let mut report = summary(&during);
    report["target_p99_ms"] = 33.0.into();
    report["save_seconds"] = (save_end - save_start).as_secs_f64().into();
    report["frames_stored"] = stored.into();
    report["clip_seconds"] = clip_seconds.into();
    report["longest_gate_gap_ms"] = (longest_gap.as_secs_f64() * 1e3).into();
    report["gate_gap_target_ms"] = 100.0.into();
    report["gate_updates_during_save"] = gate_updates_during_save.into();
    report["streams"] = streams_json(&after).into();
    if !args.json {
        writeln!(out,
            "capture screen while the {clip_seconds} s depth-scan clip is stored ({stored} frames, {:.1} s), 2 colour + depth at 30 fps: {} UI frames, median {}, p99 {}, max {} (target p99 < 33 ms); longest gap in the gate metrics {:.0} ms (target ≤ 100 ms), {gate_updates_during_save} gate updates during the save",
            (save_end - save_start).as_secs_f64(),
            during.len(),
            ms(&report, "median_ms"),
            ms(&report, "p99_ms"),
            ms(&report, "max_ms"),
            longest_gap.as_secs_f64() * 1e3,
        )?;
        print_streams(out, &after)?;
    }
    Ok(report)
}

/// A data directory with one patient and one consultation.
fn bench_store(dir: &Path) -> anyhow::Result<(Store, RowId)> {
    let data_dir = DataDir::at(dir);
    let mut store = Store::open(&data_dir)?;
    let consultation = store.write("bench", |w| {
        let patient = Patient {
            study_id: w.new_study_id()?,
            identity: Identity {
                full_name: "Benchmark".into(),
                date_of_birth: None,
                hospital_record_number: None,
            },
            sex: None,
            consent: Consent::not_given(),
        };
        let patient = w.create_patient(&patient)?;
        let visit = Consultation {
            visit_date: chrono::Local::now().date_naive(),
            operator: "bench".into(),
            stated_age_years: Some(40),
            dentures: None,
            beard: None,
            assessment: BedsideAssessment::default(),
        };
        w.add_consultation(patient, &visit)
    })?;
    Ok((store, consultation))
}

fn tempfile_dir() -> anyhow::Result<PathBuf> {
    let dir = std::env::temp_dir().join(format!("airway-booth-bench-ui-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    Ok(dir)
}

/// A recording of `count` frames per stream at 30 fps: colour streams made of the demo's
/// frontal JPEGs (a real face the landmarker tracks), depth of the demo's depth frames.
fn write_recording(dir: &Path, roles: &[StreamRole], count: usize) -> anyhow::Result<()> {
    let demo = Recording::open(&demo_recording_dir(None))?;
    let mut sources = Vec::new();
    let mut infos = Vec::new();
    for &role in roles {
        let from = if role == StreamRole::Depth {
            StreamRole::Depth
        } else {
            StreamRole::Frontal
        };
        let source = demo
            .stream(from)
            .with_context(|| format!("the demo recording has no {} stream", from.name()))?;
        let frames = (0..source.frames.len())
            .map(|i| Ok(source.read_frame(i)?))
            .collect::<anyhow::Result<Vec<Frame>>>()?;
        let mut info = source.info.clone();
        info.role = role;
        info.nominal_fps = 30.0;
        info.device = "bench: demo frames at 30 fps".into();
        infos.push(info);
        sources.push(frames);
    }
    let mut writers = create_recording(dir, &infos, "airway-booth bench ui")?;
    for i in 0..count {
        for (writer, frames) in writers.iter_mut().zip(&sources) {
            let mut frame = frames[i % frames.len()].clone();
            frame.index = i as u64;
            frame.timestamp_ns = i as i64 * FRAME_NS;
            writer.write(&frame)?;
        }
    }
    for writer in writers {
        writer.finish()?;
    }
    Ok(())
}
