//! `airway-booth bench ui`: the capture screen's frame time with two colour replay streams at
//! 30 fps plus live landmarking (issue target: under 33 ms per frame, median and p99).
//!
//! The window is driven headless: each frame runs the whole egui pass of the application
//! (`BoothApp::ui`: reading the booth's state, uploading changed frames as textures, layout)
//! and its tessellation, which is the CPU work a frame costs on the UI thread. GPU
//! rasterisation is not included (this machine renders with a software rasteriser that says
//! nothing about a booth PC's graphics card).

use std::io::Write as _;
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::Context;

use crate::booth::{BoothSettings, StreamSource};
use crate::capture::devices::demo_recording_dir;
use crate::capture::recording::create_recording;
use crate::capture::{Frame, Recording, StreamRole};
use crate::domain::{BedsideAssessment, Consent, Consultation, Identity, Patient};
use crate::store::{DataDir, Store};
use crate::ui::BoothApp;

#[derive(Debug, clap::Args)]
pub struct BenchUiArgs {
    /// How long to run the capture screen.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Print the figures as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Frame interval of the booth's HD webcams.
const FRAME_NS: i64 = 33_333_333;

pub fn run(args: &BenchUiArgs) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    let work = tempfile_dir()?;
    let recording = work.join("two-cameras-30fps");
    write_two_camera_recording(&recording, args.seconds + 2.0)?;
    let data_dir = DataDir::at(work.join("data"));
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
    let mut settings = BoothSettings::demo()?;
    let source = StreamSource::Device(recording.display().to_string());
    settings.frontal = source.clone();
    settings.profile = source;
    settings.depth = StreamSource::Off;
    let mut app = BoothApp::new(store, "bench".into(), settings);
    app.start_capture(consultation);
    let ctx = egui::Context::default();
    let screen = egui::Rect::from_min_size(egui::Pos2::ZERO, egui::vec2(1400.0, 900.0));
    let mut frame_ms = Vec::new();
    let start = Instant::now();
    while start.elapsed().as_secs_f64() < args.seconds {
        let input = egui::RawInput {
            screen_rect: Some(screen),
            ..Default::default()
        };
        let t0 = Instant::now();
        let mut output = ctx.run_ui(input, |ui| app.ui(ui));
        let _primitives = ctx.tessellate(output.shapes, output.pixels_per_point);
        // No GPU here: the new textures' pixels were prepared above, their upload is the
        // renderer's work, which this benchmark leaves out (see the module doc).
        output.textures_delta.clear();
        let spent = t0.elapsed();
        frame_ms.push(spent.as_secs_f64() * 1e3);
        // A 60 Hz display: the UI thread sleeps for the rest of the vsync interval.
        std::thread::sleep(Duration::from_micros(16_667).saturating_sub(spent));
    }
    let view = app.booth_view().context("the booth did not start")?;
    frame_ms.sort_by(f64::total_cmp);
    let quantile = |q: f64| frame_ms[((frame_ms.len() - 1) as f64 * q).round() as usize];
    let streams: Vec<serde_json::Value> = view
        .streams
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
        .collect();
    let report = serde_json::json!({
        "frames": frame_ms.len(),
        "median_ms": quantile(0.5),
        "p99_ms": quantile(0.99),
        "max_ms": frame_ms.last(),
        "target_ms": 33.0,
        "streams": streams,
    });
    if args.json {
        writeln!(stdout, "{}", serde_json::to_string_pretty(&report)?)?;
    } else {
        writeln!(
            stdout,
            "capture screen, 2 colour streams at 30 fps + landmarks: {} frames, median {:.2} ms, p99 {:.2} ms, max {:.2} ms (target < 33 ms)",
            frame_ms.len(),
            quantile(0.5),
            quantile(0.99),
            frame_ms.last().copied().unwrap_or(0.0)
        )?;
        for s in &view.streams {
            writeln!(
                stdout,
                "  {}: {:.1} fps received, {} dropped, landmarks {} after capture",
                s.role.name(),
                s.fps,
                s.frames_dropped,
                s.latency_ms.map_or("–".into(), |ms| format!("{ms:.1} ms"))
            )?;
        }
    }
    std::fs::remove_dir_all(&work).with_context(|| format!("cannot remove {}", work.display()))?;
    Ok(())
}

fn tempfile_dir() -> anyhow::Result<std::path::PathBuf> {
    let dir = std::env::temp_dir().join(format!("airway-booth-bench-ui-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    Ok(dir)
}

/// A frontal and a profile stream at 30 fps made of the demo's frontal JPEGs (a real face the
/// landmarker tracks), `seconds` long.
fn write_two_camera_recording(dir: &Path, seconds: f64) -> anyhow::Result<()> {
    let demo = Recording::open(&demo_recording_dir(None))?;
    let source = demo
        .stream(StreamRole::Frontal)
        .context("the demo recording has no frontal stream")?;
    let frames = (0..source.frames.len())
        .map(|i| demo_frame(&demo, i))
        .collect::<anyhow::Result<Vec<Frame>>>()?;
    let mut infos = Vec::new();
    for role in [StreamRole::Frontal, StreamRole::Profile] {
        let mut info = source.info.clone();
        info.role = role;
        info.nominal_fps = 30.0;
        info.device = "bench: demo frames at 30 fps".into();
        infos.push(info);
    }
    let mut writers = create_recording(dir, &infos, "airway-booth bench ui")?;
    let count = (seconds * 30.0).ceil() as usize;
    for i in 0..count {
        for writer in &mut writers {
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

fn demo_frame(demo: &Recording, position: usize) -> anyhow::Result<Frame> {
    let stream = demo
        .stream(StreamRole::Frontal)
        .context("no frontal stream")?;
    Ok(stream.read_frame(position)?)
}
