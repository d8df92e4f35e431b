//! `airway-booth landmarks train` and `landmarks test`: the ERT trainer and the landmark error
//! on dlib imglab XML data sets, with dlib's option names as flags, so the same files and
//! options can be given to dlib's `train_shape_predictor` / `test_shape_predictor`.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use anyhow::{bail, Context};
use image::GrayImage;
use serde::Serialize;

use crate::vision::ert::{dlib_gray, FittedShape, ShapePredictor};
use crate::vision::ert_cv::{self, CvReport};
use crate::vision::ert_train::{self, TrainOptions, TrainingImage, TrainingObject};
use crate::vision::imglab::Dataset;
use crate::vision::landmark_error::{ErrorAccumulator, ErrorReport, IBUG68_OUTER_EYE_CORNERS};

/// Largest image accepted in a data set (pixels).
const MAX_IMAGE_PIXELS: u64 = 64 * 1024 * 1024;

#[derive(Debug, clap::Subcommand)]
pub enum LandmarksModelCommand {
    /// Train an ERT shape predictor (Kazemi & Sullivan 2014, dlib's trainer) on an imglab XML.
    Train(TrainArgs),
    /// Mean landmark error of a model on the boxes of an imglab XML.
    Test(TestArgs),
    /// Validate a public corpus (.pts, .ljson, COCO keypoints) and write it as an imglab XML
    /// training set (files only: no patient records).
    Import(crate::cli::landmarks_exchange::ImportArgs),
    /// Write an imglab XML as .pts / .ljson files or a COCO keypoints file.
    Export(crate::cli::landmarks_exchange::ExportArgs),
}

/// dlib's `shape_predictor_training_options`, same names and defaults.
#[derive(Debug, Clone, clap::Args)]
pub struct TrainOptionArgs {
    #[arg(long, default_value_t = 10)]
    pub cascade_depth: u32,
    #[arg(long, default_value_t = 4)]
    pub tree_depth: u32,
    #[arg(long, default_value_t = 500)]
    pub num_trees_per_cascade_level: u32,
    #[arg(long, default_value_t = 0.1)]
    pub nu: f64,
    #[arg(long, default_value_t = 20)]
    pub oversampling_amount: u32,
    #[arg(long, default_value_t = 0.0)]
    pub oversampling_translation_jitter: f64,
    #[arg(long, default_value_t = 400)]
    pub feature_pool_size: u32,
    /// dlib's `lambda_param`.
    #[arg(long = "lambda", alias = "lambda-param", default_value_t = 0.1)]
    pub lambda: f64,
    #[arg(long, default_value_t = 20)]
    pub num_test_splits: u32,
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub feature_pool_region_padding: f64,
    /// dlib's `landmark_relative_padding_mode = False`.
    #[arg(long)]
    pub bounding_box_relative_padding: bool,
    #[arg(long, default_value = "")]
    pub random_seed: String,
    /// 0 or 1: train on one thread.
    #[arg(long, default_value_t = 0)]
    pub num_threads: usize,
}

impl TrainOptionArgs {
    pub fn options(&self) -> TrainOptions {
        TrainOptions {
            cascade_depth: self.cascade_depth,
            tree_depth: self.tree_depth,
            num_trees_per_cascade_level: self.num_trees_per_cascade_level,
            nu: self.nu,
            oversampling_amount: self.oversampling_amount,
            oversampling_translation_jitter: self.oversampling_translation_jitter,
            feature_pool_size: self.feature_pool_size,
            lambda: self.lambda,
            num_test_splits: self.num_test_splits,
            feature_pool_region_padding: self.feature_pool_region_padding,
            landmark_relative_padding_mode: !self.bounding_box_relative_padding,
            random_seed: self.random_seed.clone(),
            num_threads: self.num_threads,
        }
    }
}

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Training set (dlib imglab XML; image paths relative to its folder).
    #[arg(long)]
    pub xml: PathBuf,
    /// Where to write the model (this application's native format).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub options: TrainOptionArgs,
    /// Also write the model as a dlib `.dat` that dlib's `shape_predictor` loads.
    #[arg(long)]
    pub export_dat: Option<PathBuf>,
    /// Before the final training, K-fold cross-validation split by subject (0: none).
    #[arg(long, default_value_t = 0)]
    pub cv_folds: usize,
    /// Who an image shows, for the folds: its folder (`dir`) or its file name up to the first
    /// `_` (`prefix`).
    #[arg(long, value_enum, default_value = "dir")]
    pub subject_key: SubjectKey,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SubjectKey {
    Dir,
    Prefix,
}

impl SubjectKey {
    /// The subject of an image file as written in the XML.
    pub fn subject(self, file: &str) -> String {
        let path = Path::new(file);
        match self {
            SubjectKey::Dir => path
                .parent()
                .map(|p| p.display().to_string())
                .unwrap_or_default(),
            SubjectKey::Prefix => {
                let name = path.file_name().unwrap_or_default().to_string_lossy();
                name.split('_').next().unwrap_or_default().to_string()
            }
        }
    }
}

#[derive(Debug, clap::Args)]
pub struct TestArgs {
    /// Model: native format or dlib `.dat`.
    #[arg(long)]
    pub model: PathBuf,
    /// Test set (dlib imglab XML).
    #[arg(long)]
    pub xml: PathBuf,
    /// Parts whose distance normalises the errors, `A,B` (default: 36,45, the outer eye
    /// corners, for 68-point models).
    #[arg(long, value_parser = parse_pair)]
    pub eye_parts: Option<(usize, usize)>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

fn parse_pair(text: &str) -> Result<(usize, usize), String> {
    let (a, b) = text
        .split_once(',')
        .ok_or_else(|| format!("`{text}` is not `A,B`"))?;
    let parse = |s: &str| s.trim().parse::<usize>().map_err(|e| format!("`{s}`: {e}"));
    Ok((parse(a)?, parse(b)?))
}

pub fn run(command: &LandmarksModelCommand) -> anyhow::Result<()> {
    match command {
        LandmarksModelCommand::Train(args) => run_train(args),
        LandmarksModelCommand::Test(args) => run_test(args),
        LandmarksModelCommand::Import(args) => crate::cli::landmarks_exchange::run(args),
        LandmarksModelCommand::Export(args) => crate::cli::landmarks_exchange::run_export(args),
    }
}

/// An imglab data set with its images loaded as dlib sees them (grey; colour converted with
/// dlib's integer mean), ignored boxes left out.
pub struct LoadedSet {
    pub part_names: Vec<String>,
    pub images: Vec<TrainingImage>,
}

/// Reads an imglab XML and its images; errors name the XML and the image file.
pub fn load_set(xml: &Path) -> anyhow::Result<LoadedSet> {
    let dataset = Dataset::read(xml)?;
    let base = xml.parent().unwrap_or(Path::new("."));
    let part_names = dataset.part_names();
    let mut images = Vec::with_capacity(dataset.images.len());
    for entry in &dataset.images {
        let boxes: Vec<_> = entry.boxes.iter().filter(|b| !b.ignore).collect();
        if boxes.is_empty() {
            continue;
        }
        let path = Dataset::image_path(base, entry);
        let image =
            load_grey(&path).with_context(|| format!("{}: image {}", xml.display(), entry.file))?;
        let objects = boxes
            .iter()
            .map(|b| TrainingObject {
                rect: b.rect,
                parts: b.shape(&part_names),
            })
            .collect();
        images.push(TrainingImage {
            name: entry.file.clone(),
            image,
            objects,
        });
    }
    Ok(LoadedSet { part_names, images })
}

/// An image as dlib's `load_image` into `array2d<unsigned char>` gives it.
pub fn load_grey(path: &Path) -> anyhow::Result<GrayImage> {
    let reader = image::ImageReader::open(path)
        .with_context(|| format!("cannot open {}", path.display()))?
        .with_guessed_format()
        .with_context(|| format!("cannot read {}", path.display()))?;
    let (w, h) = reader
        .into_dimensions()
        .with_context(|| format!("cannot decode {}", path.display()))?;
    if u64::from(w) * u64::from(h) > MAX_IMAGE_PIXELS {
        bail!("{} is {w}×{h}, larger than accepted", path.display());
    }
    let decoded = image::open(path).with_context(|| format!("cannot decode {}", path.display()))?;
    Ok(match decoded {
        image::DynamicImage::ImageLuma8(grey) => grey,
        other => dlib_gray(&other.to_rgb8()),
    })
}

#[derive(Debug, Serialize)]
struct TrainSummary {
    model: String,
    export_dat: Option<String>,
    images: usize,
    objects: usize,
    parts: usize,
    trees: usize,
    training_seconds: f64,
    options: TrainOptions,
    training_error: ErrorReport,
    cross_validation: Option<CvReport>,
}

fn run_train(args: &TrainArgs) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    let set = load_set(&args.xml)?;
    let options = args.options.options();
    let cross_validation = if args.cv_folds > 0 {
        let subjects: Vec<String> = set
            .images
            .iter()
            .map(|i| args.subject_key.subject(&i.name))
            .collect();
        let quiet = args.json;
        let report = ert_cv::cross_validate(
            &set.images,
            &subjects,
            args.cv_folds,
            0,
            default_eyes(set.part_names.len()),
            &options,
            &AtomicBool::new(false),
            &mut |fold, p| {
                if !quiet && p.trees_done == p.trees_total {
                    eprintln!("cross-validation fold {} trained", fold + 1);
                }
            },
        )
        .with_context(|| format!("cross-validating on {}", args.xml.display()))?;
        Some(report)
    } else {
        None
    };
    let start = Instant::now();
    let cancel = AtomicBool::new(false);
    let mut last_report = Instant::now();
    let quiet = args.json;
    let model = ert_train::train_with(&set.images, &options, &cancel, &mut |p| {
        if !quiet && last_report.elapsed().as_secs_f64() >= 2.0 {
            last_report = Instant::now();
            let left = p.remaining().map_or(String::new(), |d| {
                format!(", {:.0} s left", d.as_secs_f64())
            });
            eprintln!("trees {}/{}{left}", p.trees_done, p.trees_total);
        }
    })
    .with_context(|| format!("training on {}", args.xml.display()))?;
    let training_seconds = start.elapsed().as_secs_f64();
    model.save_native(&args.out)?;
    if let Some(dat) = &args.export_dat {
        std::fs::write(dat, model.to_dlib_bytes())
            .with_context(|| format!("cannot write {}", dat.display()))?;
    }
    let summary = TrainSummary {
        model: args.out.display().to_string(),
        export_dat: args.export_dat.as_ref().map(|p| p.display().to_string()),
        images: set.images.len(),
        objects: set.images.iter().map(|i| i.objects.len()).sum(),
        parts: model.num_parts(),
        trees: model.num_trees(),
        training_seconds,
        options,
        training_error: evaluate(&model, &set, default_eyes(model.num_parts())),
        cross_validation,
    };
    if args.json {
        writeln!(stdout, "{}", serde_json::to_string_pretty(&summary)?)?;
    } else {
        writeln!(
            stdout,
            "trained {} trees on {} objects ({} images) in {:.2} s → {}",
            summary.trees, summary.objects, summary.images, training_seconds, summary.model
        )?;
        print_error("training error", &summary.training_error)?;
        if let Some(cv) = &summary.cross_validation {
            print_error(
                &format!("{}-fold cross-validation by subject", cv.folds.len()),
                &cv.pooled,
            )?;
        }
    }
    Ok(())
}

fn default_eyes(num_parts: usize) -> Option<(usize, usize)> {
    (num_parts == 68).then_some(IBUG68_OUTER_EYE_CORNERS)
}

/// Fits every object from its box and compares dlib's rounded parts with the annotation, as
/// dlib's `test_shape_predictor` does.
pub fn evaluate(
    model: &ShapePredictor,
    set: &LoadedSet,
    eyes: Option<(usize, usize)>,
) -> ErrorReport {
    let mut acc = ErrorAccumulator::new(model.num_parts(), eyes);
    let mut objects = 0;
    for image in &set.images {
        for object in &image.objects {
            let fit = model.fit(&image.image, object.rect);
            if acc.add(&rounded(&fit), &object.parts) {
                objects += 1;
            }
        }
    }
    acc.report(objects)
}

fn rounded(fit: &FittedShape) -> Vec<[f64; 2]> {
    fit.rounded()
        .iter()
        .map(|p| [p[0] as f64, p[1] as f64])
        .collect()
}

fn print_error(what: &str, r: &ErrorReport) -> std::io::Result<()> {
    let mut stdout = std::io::stdout().lock();
    let norm = r
        .mean_error_interocular
        .map_or("n/a".to_string(), |e| format!("{e:.4}"));
    writeln!(
        stdout,
        "{what}: {:.3} px mean over {} points of {} objects; inter-ocular-normalised {norm}",
        r.mean_error_px, r.points, r.objects
    )
}

fn run_test(args: &TestArgs) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    let model = ShapePredictor::load(&args.model)?;
    let set = load_set(&args.xml)?;
    if set.part_names.len() != model.num_parts() {
        bail!(
            "{} annotates {} parts; the model {} predicts {}",
            args.xml.display(),
            set.part_names.len(),
            args.model.display(),
            model.num_parts()
        );
    }
    let eyes = args.eye_parts.or(default_eyes(model.num_parts()));
    let report = evaluate(&model, &set, eyes);
    if args.json {
        writeln!(stdout, "{}", serde_json::to_string_pretty(&report)?)?;
    } else {
        print_error("test error", &report)?;
    }
    Ok(())
}
