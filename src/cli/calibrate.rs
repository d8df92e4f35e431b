//! `airway-booth calibrate`: one camera's intrinsics and distortion from a folder of chessboard
//! images (issue 14; Zhang's method as OpenCV's `calibrateCamera`, see
//! `capture::calibration`). With `--save` the camera becomes the given stream's in a new
//! version of the booth calibration (`store::calibrations`; signed in, `Action::Calibrate`).

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::Context;
use serde::Serialize;

use crate::capture::calibration::{
    calibrate_camera, calibrate_stereo, find_chessboard_corners, Board, BoothCalibration,
    CalibrationOptions, CameraCalibration, Coverage, CoverageReport, DetectOptions, GreyImage,
    StreamCalibration, StreamExtrinsics,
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
    /// A second camera's folder, taken at the same moments as --images: images of the same
    /// file name show the board at the same pose. Both cameras are calibrated and the
    /// extrinsics between them are solved from the views both found (stereo).
    #[arg(long, value_name = "DIR")]
    pub images_b: Option<PathBuf>,
    /// Which booth stream the --images-b images come from.
    #[arg(long, value_name = "ROLE", default_value = "profile", value_parser = parse_role)]
    pub stream_b: StreamRole,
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

#[derive(Serialize, Clone)]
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
    /// The second camera and the extrinsics (with --images-b).
    stereo: Option<StereoOutput>,
}

#[derive(Serialize)]
struct StereoOutput {
    stream: StreamRole,
    calibration: CameraCalibration,
    per_image: Vec<ImageOutcome>,
    extrinsics: StreamExtrinsics,
}

/// One folder's images and the board found in them.
struct FolderViews {
    files: usize,
    size: (u32, u32),
    names: Vec<String>,
    views: Vec<Vec<nalgebra::Point2<f64>>>,
    /// The view of each image, where the board was found.
    view_of_image: Vec<Option<usize>>,
    outcomes: Vec<ImageOutcome>,
}

impl FolderViews {
    fn solve(&self, board: &Board, dir: &std::path::Path) -> anyhow::Result<CameraCalibration> {
        calibrate_camera(
            board,
            &self.views,
            self.size.0,
            self.size.1,
            &CalibrationOptions::default(),
        )
        .with_context(|| format!("cannot calibrate from {}", dir.display()))
    }

    fn mark(&self, outcomes: &mut [ImageOutcome], cal: &CameraCalibration) {
        for (outcome, v) in outcomes.iter_mut().zip(&self.view_of_image) {
            if let Some(v) = v {
                outcome.rms_px = Some(cal.views[*v].rms_px);
                outcome.used = cal.views[*v].used;
            }
        }
    }

    /// (file name, view index) of every image where the board was found.
    fn by_name(&self) -> Vec<(&str, usize)> {
        self.names
            .iter()
            .zip(&self.view_of_image)
            .filter_map(|(name, v)| Some((name.as_str(), (*v)?)))
            .collect()
    }
}

/// Reads every PNG or JPEG of `dir` (one size, bounded) and finds the board in each.
fn detect_folder(dir: &std::path::Path, board: &Board) -> anyhow::Result<FolderViews> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        anyhow::bail!("{}: no PNG or JPEG images", dir.display());
    }
    let mut size: Option<(usize, usize, PathBuf)> = None;
    let mut out = FolderViews {
        files: files.len(),
        size: (0, 0),
        names: Vec::new(),
        views: Vec::new(),
        view_of_image: Vec::new(),
        outcomes: Vec::new(),
    };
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
        out.names.push(file.clone());
        match find_chessboard_corners(&img, board, &DetectOptions::default()) {
            Ok(corners) => {
                out.view_of_image.push(Some(out.views.len()));
                out.views.push(corners);
                out.outcomes.push(ImageOutcome {
                    file,
                    found: true,
                    reason: None,
                    rms_px: None,
                    used: false,
                });
            }
            Err(e) => {
                out.view_of_image.push(None);
                out.outcomes.push(ImageOutcome {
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
    out.size = (w as u32, h as u32);
    Ok(out)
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
    let first = detect_folder(&args.images, &board)?;
    let second = match &args.images_b {
        Some(dir) => {
            if args.stream_b == args.stream {
                anyhow::bail!(
                    "--stream and --stream-b are both '{}': the two folders are two cameras",
                    args.stream.name()
                );
            }
            Some(detect_folder(dir, &board)?)
        }
        None => None,
    };
    let cal = first.solve(&board, &args.images)?;
    let mut outcomes = first.outcomes.clone();
    first.mark(&mut outcomes, &cal);
    let (w, h) = first.size;
    let mut coverage = Coverage::new(w, h);
    for v in &first.views {
        coverage.add(v, &board, &cal.camera);
    }
    let stereo = match (&second, &args.images_b) {
        (Some(second), Some(dir)) => {
            let cal_b = second.solve(&board, dir)?;
            let mut outcomes_b = second.outcomes.clone();
            second.mark(&mut outcomes_b, &cal_b);
            // Views both cameras found, by file name, that neither solve rejected.
            let pairs: Vec<_> = first
                .by_name()
                .into_iter()
                .filter_map(|(name, a)| {
                    let (_, b) = second.by_name().into_iter().find(|(n, _)| *n == name)?;
                    (cal.views[a].used && cal_b.views[b].used)
                        .then(|| (first.views[a].clone(), second.views[b].clone()))
                })
                .collect();
            let solved = calibrate_stereo(&cal.camera, &cal_b.camera, &board, &pairs)
                .with_context(|| {
                    format!(
                        "cannot solve the {} → {} extrinsics from {} image pair(s) found in both folders",
                        args.stream.name(),
                        args.stream_b.name(),
                        pairs.len()
                    )
                })?;
            Some(StereoOutput {
                stream: args.stream_b,
                calibration: cal_b,
                per_image: outcomes_b,
                extrinsics: StreamExtrinsics::from_solve(args.stream, args.stream_b, &solved),
            })
        }
        _ => None,
    };
    let saved = match store.as_mut() {
        Some(store) => {
            let actor = store
                .session()
                .account_name()
                .unwrap_or(crate::store::audit::UNCLAIMED_ACTOR)
                .to_owned();
            let in_force = store.calibration_in_force()?;
            let mut next = with_stream(
                in_force.as_ref().map(|c| &c.calibration),
                StreamCalibration::from_solve(args.stream, &cal),
            );
            if let Some(stereo) = &stereo {
                next = with_stream(
                    Some(&next),
                    StreamCalibration::from_solve(stereo.stream, &stereo.calibration),
                );
                next.extrinsics.push(stereo.extrinsics.clone());
            }
            Some(store.save_calibration(&actor, &next, &args.note)?)
        }
        None => None,
    };
    let output = CalibrateOutput {
        images: first.files,
        views_found: first.views.len(),
        calibration: cal,
        coverage: coverage.report(),
        per_image: outcomes,
        saved_version: saved.as_ref().map(|c| c.version),
        stereo,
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
    if let Some(stereo) = &output.stereo {
        let c = &stereo.calibration.camera;
        let e = &stereo.extrinsics;
        let t = e.pose.translation();
        writeln!(
            stdout,
            "{}: fx {:.3} fy {:.3} cx {:.3} cy {:.3}, total RMS {:.4} px over {} of {} images",
            stereo.stream.name(),
            c.fx,
            c.fy,
            c.cx,
            c.cy,
            stereo.calibration.rms_px,
            stereo.calibration.views_used(),
            stereo.per_image.len()
        )?;
        writeln!(
            stdout,
            "{} → {}: translation ({:.2}, {:.2}, {:.2}) mm, rotation {:.3}°, RMS {:.4} px over {} pairs",
            e.from.name(),
            e.to.name(),
            t.x,
            t.y,
            t.z,
            e.pose.rotation().angle().to_degrees(),
            e.rms_px,
            e.views
        )?;
    }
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
