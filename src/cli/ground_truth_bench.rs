//! `airway-booth bench ground-truth`: the worklist count and the time to open the Ground
//! truth screen on a store of many consultations (issue 10: 10,000).
//!
//! The store is real (a SQLite file in a temporary folder): every consultation has one
//! stored frame, a fraction of them an intubation record. "Open the screen" is what clicking
//! its tab does — the count, the worklist, its operators — plus the first frame of the whole
//! window laid out and tessellated headless (no GPU, as `bench ui`).

use std::io::Write;
use std::time::Instant;

use anyhow::Context;
use chrono::{Days, NaiveDate};

use crate::booth::BoothSettings;
use crate::domain::{
    BedsideAssessment, Consent, Consultation, CormackLehane, Identity, IntubationRecord,
    LaryngealPressure, LiftingForce, Patient, VocalCords,
};
use crate::store::captures::NewCapture;
use crate::store::worklist::WorklistFilter;
use crate::store::{DataDir, Store};
use crate::ui::BoothApp;

#[derive(Debug, clap::Args)]
pub struct BenchGroundTruthArgs {
    /// Consultations in the store (one patient and one stored frame each).
    #[arg(long, default_value_t = 10_000)]
    pub consultations: u32,
    /// Every n-th consultation already has its intubation record.
    #[arg(long, default_value_t = 3)]
    pub recorded_every: u32,
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &BenchGroundTruthArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let work = std::env::temp_dir().join(format!("airway-booth-bench-gt-{}", std::process::id()));
    let result = measure(args, &work, out);
    let removed = std::fs::remove_dir_all(&work);
    result?;
    removed.with_context(|| format!("cannot remove {}", work.display()))
}

fn measure(
    args: &BenchGroundTruthArgs,
    work: &std::path::Path,
    out: &mut dyn Write,
) -> anyhow::Result<()> {
    let data_dir = DataDir::at(work);
    let mut store = Store::open(&data_dir)?;
    let t0 = Instant::now();
    populate(&mut store, args.consultations, args.recorded_every.max(1))?;
    let populate_s = t0.elapsed().as_secs_f64();

    let median_ms =
        |runs: usize, work: &mut dyn FnMut() -> anyhow::Result<()>| -> anyhow::Result<f64> {
            let mut times = Vec::with_capacity(runs);
            for _ in 0..runs {
                let t = Instant::now();
                work()?;
                times.push(t.elapsed().as_secs_f64() * 1e3);
            }
            times.sort_by(f64::total_cmp);
            Ok(times[times.len() / 2])
        };
    let all = WorklistFilter::default();
    let count = store.ground_truth_worklist_count(&all)?;
    let count_ms = median_ms(21, &mut || {
        Ok(store.ground_truth_worklist_count(&all).map(drop)?)
    })?;
    let worklist_ms = median_ms(11, &mut || {
        Ok(store.ground_truth_worklist(&all).map(drop)?)
    })?;
    let search_ms = median_ms(11, &mut || {
        Ok(store.search_consultations("patient 12", 200).map(drop)?)
    })?;

    let t = Instant::now();
    let mut app = BoothApp::new(store, "bench".into(), BoothSettings::demo()?);
    let app_start_ms = t.elapsed().as_secs_f64() * 1e3;
    let ctx = egui::Context::default();
    let screen = egui::Rect::from_min_size(egui::Pos2::ZERO, egui::vec2(1400.0, 900.0));
    let frame = |app: &mut BoothApp| {
        let input = egui::RawInput {
            screen_rect: Some(screen),
            ..Default::default()
        };
        let output = ctx.run_ui(input, |ui| app.ui(ui));
        let _ = ctx.tessellate(output.shapes, output.pixels_per_point);
    };
    frame(&mut app);
    let mut open_ms = Vec::new();
    for _ in 0..7 {
        let t = Instant::now();
        app.open_ground_truth();
        frame(&mut app);
        open_ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    open_ms.sort_by(f64::total_cmp);
    let mut frame_ms = Vec::new();
    for _ in 0..31 {
        let t = Instant::now();
        frame(&mut app);
        frame_ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    frame_ms.sort_by(f64::total_cmp);
    let report = serde_json::json!({
        "consultations": args.consultations,
        "worklist_count": count,
        "populate_s": populate_s,
        "count_query_median_ms": count_ms,
        "worklist_query_median_ms": worklist_ms,
        "search_query_median_ms": search_ms,
        "app_start_ms": app_start_ms,
        "open_screen_median_ms": open_ms[open_ms.len() / 2],
        "open_screen_max_ms": open_ms.last(),
        "frame_median_ms": frame_ms[frame_ms.len() / 2],
        "frame_max_ms": frame_ms.last(),
    });
    if args.json {
        writeln!(out, "{}", serde_json::to_string_pretty(&report)?)?;
    } else {
        writeln!(
            out,
            "{} consultations with captures ({populate_s:.1} s to build), worklist count {count}",
            args.consultations
        )?;
        writeln!(
            out,
            "count query {count_ms:.2} ms, worklist query {worklist_ms:.1} ms, search {search_ms:.1} ms (medians)"
        )?;
        writeln!(
            out,
            "open the Ground truth screen (count + worklist + operators + first frame): median {:.1} ms, max {:.1} ms; later frames median {:.2} ms",
            open_ms[open_ms.len() / 2],
            open_ms.last().copied().unwrap_or(0.0),
            frame_ms[frame_ms.len() / 2]
        )?;
        writeln!(
            out,
            "(application start, Patients screen included: {app_start_ms:.0} ms)"
        )?;
    }
    Ok(())
}

/// `n` patients with one consultation and one frame each; every `recorded_every`-th has its
/// intubation record. Written in transactions of 1,000 consultations.
fn populate(store: &mut Store, n: u32, recorded_every: u32) -> anyhow::Result<()> {
    let frame = frame_png()?;
    let first_visit = NaiveDate::from_ymd_opt(2012, 3, 1).context("bad start date")?;
    let operators = [
        "Dr Adnet",
        "Dr Cormack",
        "Dr Lehane",
        "Dr Mallampati",
        "Dr Wilson",
    ];
    let mut index = 0;
    while index < n {
        let end = (index + 1000).min(n);
        store.write("bench", |w| {
            let media = w.put_media(&frame, "image/png", None)?;
            for i in index..end {
                let patient = Patient {
                    study_id: w.new_study_id()?,
                    identity: Identity {
                        full_name: format!("Patient {i}"),
                        date_of_birth: None,
                        hospital_record_number: Some(format!("H{i:07}")),
                    },
                    sex: None,
                    consent: Consent::not_given(),
                };
                let patient = w.create_patient(&patient)?;
                let visit_date = first_visit
                    .checked_add_days(Days::new(u64::from(i % 730)))
                    .unwrap_or(first_visit);
                let consultation = w.add_consultation(
                    patient,
                    &Consultation {
                        visit_date,
                        operator: operators[i as usize % operators.len()].into(),
                        stated_age_years: Some(50),
                        dentures: None,
                        beard: None,
                        assessment: BedsideAssessment::default(),
                    },
                )?;
                w.add_capture(&NewCapture {
                    consultation_id: consultation,
                    protocol_step: "frontal_neutral".into(),
                    stream_role: "frontal".into(),
                    media,
                    frame_time_us: 0,
                    quality: serde_json::Map::new(),
                    step_outcome_id: None,
                    source: crate::domain::CaptureSource::Synthetic {
                        description: "bench ground-truth: generated worklist store".into(),
                    },
                })?;
                if i % recorded_every == 0 {
                    w.record_intubation(
                        consultation,
                        &IntubationRecord {
                            attempts: Some(1),
                            operators: Some(1),
                            alternative_techniques: Some(Vec::new()),
                            cormack_lehane_grade: Some(CormackLehane::Grade1),
                            lifting_force: Some(LiftingForce::Normal),
                            laryngeal_pressure: Some(LaryngealPressure::NotApplied),
                            vocal_cords: Some(VocalCords::Abducted),
                            ..IntubationRecord::default()
                        },
                    )?;
                }
            }
            Ok(())
        })?;
        index = end;
    }
    Ok(())
}

/// A small real PNG to stand for a stored frame.
fn frame_png() -> anyhow::Result<Vec<u8>> {
    let image = image::RgbImage::from_fn(64, 48, |x, y| image::Rgb([x as u8 * 4, y as u8 * 5, 90]));
    let mut bytes = Vec::new();
    image::DynamicImage::ImageRgb8(image)
        .write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .context("cannot encode the frame")?;
    Ok(bytes)
}
