//! `airway-booth calibrate`: one camera's intrinsics and distortion from a folder of chessboard
//! images (issue 14; Zhang's method as OpenCV's `calibrateCamera`, see
//! `capture::calibration`). With `--save` the camera becomes the given stream's in a new
//! version of the booth calibration (`store::calibrations`; signed in, `Action::Calibrate`).

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::Context;
use serde::Serialize;

use crate::capture::calibration::{
    calibrate_camera, find_chessboard_corners, Board, BoothCalibration, CalibrationOptions,
    CameraCalibration, Coverage, CoverageReport, DetectOptions, GreyImage, StreamCalibration,
};

use crate::capture::StreamRole;
use crate::store::roles::Action;
use crate::store::{DataDir, Store};

/// Images larger than this are refused (a chessboard photo, not a panorama).
const MAX_PIXELS: usize = 40_000_000;

#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    /// Folder of board images (PNG or JPEG), one view each, from one camera.
    #[arg(long, value_name = "DIR")]
    pub images: PathBuf,
    /// Inner corners of the board, COLSxROWS (e.g. 9x6).
    #[arg(long, value_name = "COLSxROWS")]
    pub board: String,
    /// Side of one square, millimetres.
    #[arg(long, value_name = "S")]
    pub square_mm: f64,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Store the result as a new version of the booth calibration (signs in; clinicians and
    /// administrators). The other streams and the extrinsics between them are kept from the
    /// version in force; extrinsics involving this stream are dropped (they were solved with
    /// its old intrinsics).
    #[arg(long)]
    pub save: bool,
    /// Which booth stream the images come from (with --save).
    #[arg(long, value_name = "ROLE", default_value = "frontal", value_parser = parse_role)]
    pub stream: StreamRole,
    /// A note stored with the version (with --save), e.g. the board and room.
    #[arg(long, default_value = "")]
    pub note: String,
}

fn parse_role(text: &str) -> Result<StreamRole, String> {
    StreamRole::ALL
        .into_iter()
        .find(|r| r.name() == text)
        .ok_or_else(|| format!("'{text}': expected frontal, profile or depth"))
}

/// The calibration in force with `stream` replaced by `camera` (or added) and the extrinsics
/// that involve `stream` dropped.
pub fn with_stream(
    in_force: Option<&BoothCalibration>,
    stream: StreamCalibration,
) -> BoothCalibration {
    let mut next = in_force.cloned().unwrap_or_default();
    let role = stream.role;
    next.streams.retain(|s| s.role != role);
    next.extrinsics.retain(|e| e.from != role && e.to != role);
    next.streams.push(stream);
    next.streams.sort_by_key(|s| s.role);
    next
}

#[derive(Serialize)]
struct ImageOutcome {
    file: String,
    found: bool,
    /// Why the board was not found.
    reason: Option<String>,
    rms_px: Option<f64>,
    used: bool,
}

#[derive(Serialize)]
struct CalibrateOutput {
    images: usize,
    views_found: usize,
    calibration: CameraCalibration,
    coverage: CoverageReport,
    per_image: Vec<ImageOutcome>,
    /// The booth calibration version stored (with --save).
    saved_version: Option<u32>,
}

/// `data_dir` signs in, only for `--save`.
pub fn run(
    args: &CalibrateArgs,
    data_dir: impl FnOnce() -> anyhow::Result<DataDir>,
) -> anyhow::Result<()> {
    // Signed in before the (slow) solve, so a refused role learns it at once.
    let mut store = if args.save {
        let store = Store::open_existing(&data_dir()?)?;
        store.authorize(Action::Calibrate)?;
        Some(store)
    } else {
        None
    };
    let board = Board::parse(&args.board, args.square_mm)?;
    let mut files: Vec<PathBuf> = std::fs::read_dir(&args.images)
        .with_context(|| format!("cannot read {}", args.images.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        anyhow::bail!("{}: no PNG or JPEG images", args.images.display());
    }
    let mut size: Option<(usize, usize, PathBuf)> = None;
    let mut outcomes = Vec::new();
    let mut views = Vec::new();
    let mut view_of_image = Vec::new();
    for path in &files {
        let (w, h) = image::image_dimensions(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        if (w as usize) * (h as usize) > MAX_PIXELS {
            anyhow::bail!(
                "{}: {w}×{h} pixels is larger than a calibration image can be",
                path.display()
            );
        }
        let img = GreyImage::open(path)?;
        if let Some((sw, sh, first)) = &size {
            if (img.width, img.height) != (*sw, *sh) {
                anyhow::bail!(
                    "{}: {}×{} pixels, but {} is {sw}×{sh}: one camera's images have one size",
                    path.display(),
                    img.width,
                    img.height,
                    first.display()
                );
            }
        } else {
            size = Some((img.width, img.height, path.clone()));
        }
        let file = path
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default();
        match find_chessboard_corners(&img, &board, &DetectOptions::default()) {
            Ok(corners) => {
                view_of_image.push(Some(views.len()));
                views.push(corners);
                outcomes.push(ImageOutcome {
                    file,
                    found: true,
                    reason: None,
                    rms_px: None,
                    used: false,
                });
            }
            Err(e) => {
                view_of_image.push(None);
                outcomes.push(ImageOutcome {
                    file,
                    found: false,
                    reason: Some(e.to_string()),
                    rms_px: None,
                    used: false,
                });
            }
        }
    }
    let (w, h, _) = size.context("no image")?;
    let (w, h) = (w as u32, h as u32);
    let cal = calibrate_camera(&board, &views, w, h, &CalibrationOptions::default())
        .with_context(|| format!("cannot calibrate from {}", args.images.display()))?;
    for (outcome, v) in outcomes.iter_mut().zip(&view_of_image) {
        if let Some(v) = v {
            outcome.rms_px = Some(cal.views[*v].rms_px);
            outcome.used = cal.views[*v].used;
        }
    }
    let mut coverage = Coverage::new(w, h);
    for v in &views {
        coverage.add(v, &board, &cal.camera);
    }
    let saved = match store.as_mut() {
        Some(store) => {
            let actor = store
                .session()
                .account_name()
                .unwrap_or(crate::store::audit::UNCLAIMED_ACTOR)
                .to_owned();
            let in_force = store.calibration_in_force()?;
            let next = with_stream(
                in_force.as_ref().map(|c| &c.calibration),
                StreamCalibration::from_solve(args.stream, &cal),
            );
            Some(store.save_calibration(&actor, &next, &args.note)?)
        }
        None => None,
    };
    let output = CalibrateOutput {
        images: files.len(),
        views_found: views.len(),
        calibration: cal,
        coverage: coverage.report(),
        per_image: outcomes,
        saved_version: saved.as_ref().map(|c| c.version),
    };
    let mut stdout = std::io::stdout().lock();
    if args.json {
        writeln!(stdout, "{}", serde_json::to_string_pretty(&output)?)?;
        return Ok(());
    }
    let c = &output.calibration.camera;
    let d = &c.distortion;
    writeln!(
        stdout,
        "board {}x{} inner corners, {} mm squares; {}×{} pixels",
        board.cols, board.rows, board.square_mm, w, h
    )?;
    writeln!(
        stdout,
        "intrinsics: fx {:.3} fy {:.3} cx {:.3} cy {:.3}",
        c.fx, c.fy, c.cx, c.cy
    )?;
    writeln!(
        stdout,
        "distortion: k1 {:.6} k2 {:.6} p1 {:.6} p2 {:.6} k3 {:.6}",
        d.k1, d.k2, d.p1, d.p2, d.k3
    )?;
    for o in &output.per_image {
        match (&o.reason, o.rms_px) {
            (Some(reason), _) => writeln!(stdout, "{}: not used, {reason}", o.file)?,
            (None, Some(rms)) if o.used => writeln!(stdout, "{}: RMS {rms:.4} px", o.file)?,
            (None, Some(rms)) => writeln!(stdout, "{}: rejected, RMS {rms:.4} px", o.file)?,
            (None, None) => {}
        }
    }
    writeln!(
        stdout,
        "total RMS {:.4} px over {} of {} images",
        output.calibration.rms_px,
        output.calibration.views_used(),
        output.images
    )?;
    if let Some(c) = &saved {
        writeln!(
            stdout,
            "saved as booth calibration v{} ({} stream) by {} at {}",
            c.version,
            args.stream.name(),
            c.created_by,
            c.created_at
        )?;
    }
    let cov = &output.coverage;
    if cov.complete() {
        writeln!(stdout, "coverage: every image region and tilt seen")?;
    } else {
        if !cov.missing_regions.is_empty() {
            writeln!(
                stdout,
                "coverage: no corners yet in {}",
                cov.missing_regions.join(", ")
            )?;
        }
        if !cov.missing_tilts.is_empty() {
            writeln!(
                stdout,
                "coverage: no board {}",
                cov.missing_tilts.join(", ")
            )?;
        }
    }
    Ok(())
}
