//! `airway-booth bench ground-truth`: the Ground truth screen on a site-sized store (issue 10:
//! "the worklist count and the time to open the screen on a store of 10,000 consultations").
//!
//! The thesis collected 2,725 patients over its study (section 4.3.3); a store of 10,000
//! consultations is a few years of a busy pre-operative clinic. The benchmark seeds a scratch
//! store through the store's own writer: `--consultations` visits spread over three years and
//! twelve operators, one patient per visit except every fifth patient who came twice, nine
//! stored frames per visit (the protocol's steps), and an intubation record for
//! `--recorded-percent` of the visits. It then checks that the worklist counts exactly the
//! visits it left without a record, and times what a clinician waits for:
//!
//! - `startup_count`: the tab's count, read when the window opens;
//! - `open`: clicking the tab (`BoothApp::open_ground_truth`: count, worklist, operators) plus
//!   the first frame of the screen (egui pass and tessellation; the worklist is drawn only
//!   where it is visible, `ScrollArea::show_rows`);
//! - `frame`: the screen's following frames while the worklist scrolls;
//! - `search`: one search by a patient's name.
//!
//! Each figure is the median and maximum over `--repeats` fresh windows on the same file.
//! GPU rasterisation is left out, as in `bench ui`.

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use chrono::{Duration, NaiveDate};

use crate::booth::BoothSettings;
use crate::domain::intubation::IntubationRecord;
use crate::domain::provenance::CaptureSource;
use crate::domain::{BedsideAssessment, Consent, Consultation, Identity, Patient, Sex};
use crate::store::captures::NewCapture;
use crate::store::worklist::WorklistFilter;
use crate::store::{DataDir, Store};
use crate::ui::BoothApp;

#[derive(Debug, clap::Args)]
pub struct BenchGroundTruthArgs {
    /// Consultations in the seeded store.
    #[arg(long, default_value_t = 10_000)]
    pub consultations: usize,
    /// Percentage of the consultations that already have their intubation record.
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u8).range(0..=100))]
    pub recorded_percent: u8,
    /// Fresh windows opened on the seeded store.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..))]
    pub repeats: u32,
    /// Print the figures as JSON.
    #[arg(long)]
    pub json: bool,
}

/// The protocol's nine steps: one stored frame each.
const STEPS: usize = 9;
/// Consultations written per transaction while seeding.
const BATCH: usize = 250;
/// Frames drawn after opening, scrolling the worklist.
const SCROLL_FRAMES: usize = 30;

pub fn run(args: &BenchGroundTruthArgs) -> anyhow::Result<()> {
    let work = std::env::temp_dir().join(format!(
        "airway-booth-bench-ground-truth-{}",
        std::process::id()
    ));
    std::fs::create_dir_all(&work).with_context(|| format!("cannot create {}", work.display()))?;
    let result = measure(args, &work);
    std::fs::remove_dir_all(&work).with_context(|| format!("cannot remove {}", work.display()))?;
    result
}

fn measure(args: &BenchGroundTruthArgs, work: &Path) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    let seeded = Instant::now();
    let awaiting = seed(work, args)?;
    let seed_s = seeded.elapsed().as_secs_f64();
    writeln!(
        stdout,
        "seeded {} consultations ({} awaiting ground truth) in {seed_s:.1} s",
        args.consultations, awaiting
    )?;

    let data_dir = DataDir::at(work);
    let mut startup = Vec::new();
    let mut open = Vec::new();
    let mut frames = Vec::new();
    let mut search = Vec::new();
    let mut counted = None;
    for _ in 0..args.repeats {
        let store = Store::open(&data_dir)?;
        let t0 = Instant::now();
        let count = store.ground_truth_worklist_count(&WorklistFilter::default())?;
        startup.push(ms(t0));
        if count != awaiting as u64 {
            anyhow::bail!(
                "the worklist counts {count} consultations awaiting ground truth, the seed left {awaiting}"
            );
        }
        counted = Some(count);

        let t0 = Instant::now();
        let _ = store.search_consultations("Patient 004217", 50)?;
        search.push(ms(t0));

        let mut app = BoothApp::new(store, "bench".into(), BoothSettings::demo()?);
        let mut window = Headless::default();
        window.frame(&mut app, 0.0);
        let t0 = Instant::now();
        app.open_ground_truth();
        window.frame(&mut app, 0.0);
        open.push(ms(t0));
        if app.ground_truth_count() != Some(count) {
            anyhow::bail!(
                "the Ground truth tab shows {:?}, the store counts {count}",
                app.ground_truth_count()
            );
        }
        for _ in 0..SCROLL_FRAMES {
            let t0 = Instant::now();
            window.frame(&mut app, -120.0);
            frames.push(ms(t0));
        }
    }

    let report = serde_json::json!({
        "consultations": args.consultations,
        "awaiting_ground_truth": counted,
        "seed_seconds": seed_s,
        "startup_count_ms": summary(&startup),
        "open_ms": summary(&open),
        "frame_ms": summary(&frames),
        "search_ms": summary(&search),
    });
    if args.json {
        writeln!(stdout, "{}", serde_json::to_string_pretty(&report)?)?;
    } else {
        for (name, key) in [
            ("tab count at start-up", "startup_count_ms"),
            ("open the screen (queries + first frame)", "open_ms"),
            ("frame while scrolling the worklist", "frame_ms"),
            ("search by name", "search_ms"),
        ] {
            writeln!(
                stdout,
                "{name}: median {:.1} ms, max {:.1} ms",
                report[key]["median"].as_f64().unwrap_or(f64::NAN),
                report[key]["max"].as_f64().unwrap_or(f64::NAN)
            )?;
        }
    }
    Ok(())
}

/// Writes the benchmark's cohort; returns how many consultations await ground truth.
fn seed(dir: &Path, args: &BenchGroundTruthArgs) -> anyhow::Result<usize> {
    let data_dir = DataDir::at(dir);
    let mut store = Store::open(&data_dir)?;
    let operators: Vec<String> = (1..=12).map(|k| format!("Dr Operator {k:02}")).collect();
    let first_visit = NaiveDate::from_ymd_opt(2024, 1, 2).context("the first visit date")?;
    let frame = tiny_png()?;
    let media = store.write("bench", |w| w.put_media(&frame, "image/png", None))?;
    let mut awaiting = 0;
    let mut patient = None;
    for start in (0..args.consultations).step_by(BATCH) {
        let end = (start + BATCH).min(args.consultations);
        awaiting += store.write("bench", |w| {
            let mut awaiting = 0;
            for k in start..end {
                // Every fifth patient comes back for a second visit.
                let returning = k % 5 == 1 && patient.is_some();
                let patient_id = match (returning, patient) {
                    (true, Some(id)) => id,
                    _ => {
                        let new = Patient {
                            study_id: w.new_study_id()?,
                            identity: Identity {
                                full_name: format!("Patient {k:06}"),
                                date_of_birth: NaiveDate::from_ymd_opt(
                                    1940 + (k % 60) as i32,
                                    3,
                                    1,
                                ),
                                hospital_record_number: Some(format!("HRN{k:07}")),
                            },
                            sex: Some(if k % 2 == 0 { Sex::Female } else { Sex::Male }),
                            consent: Consent {
                                given: true,
                                date: Some(first_visit),
                                recorded_by: Some("bench".into()),
                            },
                        };
                        let id = w.create_patient(&new)?;
                        patient = Some(id);
                        id
                    }
                };
                // Three years of visits, in the order they were made.
                let day = (k * 3 * 365 / args.consultations.max(1)) as i64;
                let visit = Consultation {
                    visit_date: first_visit + Duration::days(day),
                    operator: operators[k % operators.len()].clone(),
                    stated_age_years: None,
                    dentures: None,
                    beard: None,
                    assessment: BedsideAssessment::default(),
                };
                let consultation = w.add_consultation(patient_id, &visit)?;
                for step in 0..STEPS {
                    w.add_capture(&NewCapture {
                        consultation_id: consultation,
                        protocol_step: format!("step_{step}"),
                        stream_role: "frontal".into(),
                        media,
                        frame_time_us: step as u64 * 1_000_000,
                        quality: serde_json::Map::new(),
                        step_outcome_id: None,
                        source: CaptureSource::Synthetic {
                            description: "bench ground-truth seed".into(),
                        },
                    })?;
                }
                if k % 100 < args.recorded_percent as usize {
                    w.record_intubation(consultation, &IntubationRecord::default())?;
                } else {
                    awaiting += 1;
                }
            }
            Ok(awaiting)
        })?;
    }
    Ok(awaiting)
}

/// A 4 × 4 grey PNG: every seeded capture points at this one media file (content addressing
/// stores it once), so seeding measures the rows, not image encoding.
fn tiny_png() -> anyhow::Result<Vec<u8>> {
    let mut bytes = Vec::new();
    image::GrayImage::from_pixel(4, 4, image::Luma([128]))
        .write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .context("cannot encode the seed frame")?;
    Ok(bytes)
}

/// A window without a GPU: each frame runs the application's egui pass and tessellation.
#[derive(Default)]
struct Headless {
    ctx: egui::Context,
}

impl Headless {
    /// One frame, with `scroll` points of mouse-wheel over the worklist.
    fn frame(&mut self, app: &mut BoothApp, scroll: f32) {
        let screen = egui::Rect::from_min_size(egui::Pos2::ZERO, egui::vec2(1400.0, 900.0));
        let pointer = egui::pos2(200.0, 600.0);
        let mut events = vec![egui::Event::PointerMoved(pointer)];
        if scroll != 0.0 {
            events.push(egui::Event::MouseWheel {
                unit: egui::MouseWheelUnit::Point,
                delta: egui::vec2(0.0, scroll),
                modifiers: egui::Modifiers::NONE,
                phase: egui::TouchPhase::Move,
                source: egui::MouseWheelSource::Wheel,
            });
        }
        let input = egui::RawInput {
            screen_rect: Some(screen),
            events,
            ..Default::default()
        };
        let mut output = self.ctx.run_ui(input, |ui| app.ui(ui));
        let _primitives = self.ctx.tessellate(output.shapes, output.pixels_per_point);
        // No GPU: the textures' upload is the renderer's work (see `bench ui`).
        output.textures_delta.clear();
    }
}

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}

/// Median and maximum of `samples` (ms).
fn summary(samples: &[f64]) -> serde_json::Value {
    let mut sorted = samples.to_vec();
    sorted.sort_by(f64::total_cmp);
    serde_json::json!({
        "samples": sorted.len(),
        "median": sorted.get(sorted.len() / 2),
        "max": sorted.last(),
    })
}
