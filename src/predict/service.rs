//! Training and prediction on this site's own stored cohort (thesis 4.3–4.4 applied to the
//! store): gathers each consultation's landmarks and ground-truth label, runs the morphometry
//! feature pipeline, evaluates and trains the difficulty forest, stores the model as a
//! versioned artefact, and predicts for one consultation with the features that drove it.
//!
//! This is the one place where the store, the feature pipeline and the classifier meet; the
//! CLI (`train`, `predict`) and the Models screen and live panel are thin callers.

use std::collections::{BTreeMap, HashMap};

use chrono::NaiveDate;
use serde::{Deserialize, Serialize};

use super::cohort::{Cohort, DifficultyLabel, Scenario};
use super::demo_shapes::{DemoShapeSpec, DEMO_SHAPES_SOURCE};
use super::forest::{FeatureMatrix, ForestError};
use super::mallampati::{
    leave_one_subject_out, LosoReport, MallampatiClassifier, MallampatiConfig, MallampatiError,
    MallampatiSample,
};
use super::model::{DifficultyModel, FeatureContribution, ModelError, Prediction};
use super::protocol::{
    evaluate_with, ProtocolConfig, ProtocolError, ScenarioReport, ThresholdMethod,
};
use super::refit::RefittedFeatures;
use super::stored_depth::{registered_depth, CalibrationVersions, DepthProvenance};
use crate::domain::{BedsideScores, GroundTruthLabel};
use crate::morphometry::{
    bedside_estimates, BedsideEstimates, ConsultationShapes, ExtractorConfig, FeatureExtractor,
    FeatureSetId, FeatureVector, LandmarkedImage, MissingFeature, MorphometryError,
};
use crate::morphometry::{scheme_from_key, steps};
use crate::store::captures::CaptureRecord;
use crate::store::landmarks::{LandmarkSetRecord, LandmarkSource, Visibility};
use crate::store::models::{ModelFile, ModelRecord, NewModel, NewPrediction};
use crate::store::{RowId, Store, StoreError};
use crate::vision::scheme::BuiltinScheme;

/// `models.kind` of difficulty classifiers.
pub const DIFFICULTY_MODEL_KIND: &str = "difficulty_classifier";
/// `models.kind` of Mallampati classifiers.
pub const MALLAMPATI_MODEL_KIND: &str = "mallampati_classifier";

/// A feature is kept for training when at least this share of the usable consultations has
/// it; consultations lacking a kept feature are then left out (and counted). Without this, one
/// consultation that skipped the mouth-open step would remove the mouth features for everyone.
pub const FEATURE_COVERAGE: f64 = 0.8;

#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
    #[error(transparent)]
    Morphometry(#[from] MorphometryError),
    #[error(transparent)]
    Mallampati(#[from] MallampatiError),
    #[error("cannot assemble the training features: {0}")]
    Features(#[from] ForestError),
    #[error("consultation {0} does not exist")]
    UnknownConsultation(RowId),
    #[error("the image of capture {capture} (step {step}) cannot be decoded: {reason}")]
    Image {
        capture: RowId,
        step: String,
        reason: String,
    },
    #[error("model {kind} v{version} ({id}) cannot be read: {reason}")]
    ModelFile {
        kind: String,
        version: u32,
        id: RowId,
        reason: String,
    },
    #[error("not enough data to train: {0}")]
    NotEnoughData(String),
    #[error("training was cancelled; nothing was stored")]
    Cancelled,
}

/// What the stored cohort can train on.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CohortStatus {
    /// Consultations of consenting patients.
    pub consultations: usize,
    /// Consultations with a ground-truth label (thesis 4.3.3): easy, intermediate, difficult.
    pub labelled: [usize; 3],
    /// Labelled consultations whose captures carry the landmarks the features need.
    pub usable: [usize; 3],
    /// The feature set a model trained now would use.
    pub feature_set: Option<FeatureSetId>,
    /// Consultations left out, by reason.
    pub excluded: Vec<(String, usize)>,
}

/// Where the training patients come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum TrainingData {
    /// The consultations in the store with ground truth and landmarks.
    StoredCohort,
    /// Synthetic landmark shapes ([`super::demo_shapes`]) run through the real feature
    /// pipeline; the model and everything it predicts carry [`DEMO_BANNER`].
    Demo { seed: u64 },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainRequest {
    pub data: TrainingData,
    pub scenario: Scenario,
    /// R of the evaluation protocol (thesis: 100).
    pub partitions: usize,
    pub seed: u64,
    pub threshold: ThresholdMethod,
}

impl Default for TrainRequest {
    /// The thesis protocol on the stored cohort, for the real-world scenario (4.4.3: every
    /// patient the booth sees is either difficult or not) with the eq. 4.5 threshold.
    fn default() -> Self {
        Self {
            data: TrainingData::StoredCohort,
            scenario: Scenario::RealWorld,
            partitions: 100,
            seed: 1,
            threshold: ThresholdMethod::ClassImbalance,
        }
    }
}

/// Where a training run is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrainStage {
    Features,
    Evaluating { done: usize, total: usize },
    FinalFit,
    Saving,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainProgress {
    pub stage: TrainStage,
    /// Overall completion in [0, 1].
    pub fraction: f32,
}

/// A model just trained and registered.
#[derive(Debug, Clone)]
pub struct TrainedModel {
    pub model_id: RowId,
    pub version: u32,
    pub model: DifficultyModel,
    pub report: ScenarioReport,
    /// Consultations left out of training, by reason (demo-sourced captures among them).
    pub excluded: Vec<(String, usize)>,
}

/// A registered difficulty model with its artefact loaded.
#[derive(Debug, Clone)]
pub struct StoredModel {
    pub record: ModelRecord,
    pub model: DifficultyModel,
}

/// One consultation's prediction, with what it rests on.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConsultationPrediction {
    pub consultation_id: RowId,
    pub model_id: RowId,
    pub model_version: u32,
    pub prediction: Prediction,
    pub feature_set: FeatureSetId,
    pub features: FeatureVector,
    /// Largest |effect| first.
    pub contributions: Vec<FeatureContribution>,
    pub bedside: BedsideScores,
    pub banner: Option<String>,
    /// The captures whose landmarks (and registered depth) the features come from.
    pub input_captures: Vec<RowId>,
    /// Per step, the depth frame registered to its capture for the millimetre features.
    pub depth: BTreeMap<String, DepthProvenance>,
    /// Where the consultation's captures came from: a prediction from demo captures is not
    /// about the patient and says so ([`crate::domain::SourceSummary::warning`]).
    pub capture_source: crate::domain::SourceSummary,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum PredictionAvailability {
    /// No difficulty model is registered.
    NoModel,
    /// The latest model needs features this consultation cannot give yet.
    MissingInputs {
        model_version: u32,
        missing: Vec<MissingFeature>,
    },
    Ready(Box<ConsultationPrediction>),
}

/// The landmarks of one consultation as the feature pipeline takes them, and the captures
/// they were read from.
#[derive(Debug, Clone)]
pub struct StoredShapes {
    pub shapes: ConsultationShapes,
    pub captures: Vec<RowId>,
    /// Per step whose landmarked capture got registered depth: which depth frame, how far in
    /// time, on which calibration (or nominal intrinsics).
    pub depth: BTreeMap<String, DepthProvenance>,
}

/// Richer schemes first: a booth template set carries the 68 points and more.
fn scheme_rank(scheme: BuiltinScheme) -> u8 {
    match scheme {
        BuiltinScheme::BoothFrontal99 | BuiltinScheme::BoothProfile52 => 0,
        BuiltinScheme::Ibug68 => 1,
    }
}

/// The set to compute features from on one capture: a person's correction over a model's
/// fit, a booth template over the 68-point scheme, the newest among equals.
fn preferred_set(sets: Vec<LandmarkSetRecord>) -> Option<(BuiltinScheme, LandmarkSetRecord)> {
    sets.into_iter()
        .enumerate()
        .filter_map(|(order, set)| scheme_from_key(&set.set.scheme).map(|s| (order, s, set)))
        .min_by_key(|(order, scheme, set)| {
            let automatic = matches!(set.set.source, LandmarkSource::Auto { .. });
            (scheme_rank(*scheme), automatic, std::cmp::Reverse(*order))
        })
        .map(|(_, scheme, set)| (scheme, set))
}

/// Whether the booth marked this capture as the step's best frame (the one landmarked),
/// rather than a frame of the step's clip.
fn is_best_frame(capture: &CaptureRecord) -> bool {
    capture
        .capture
        .quality
        .get("best_frame")
        .and_then(|v| v.as_bool())
        .unwrap_or(true)
}

/// Steps whose image the features read (the oral-cavity texture, thesis 4.3.2).
const STEPS_NEEDING_IMAGE: [&str; 1] = [steps::FRONTAL_TONGUE_OUT];

/// The landmarks in force on the consultation's current captures, one set per protocol step.
pub fn consultation_shapes(
    store: &Store,
    consultation: RowId,
) -> Result<StoredShapes, ServiceError> {
    read_shapes(store, consultation, Photos::Decode, Depth::Register)
}

/// Whether [`read_shapes`] decodes the photos the texture features need, or only reads the
/// landmarks (counting a cohort needs no pixels).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Photos {
    Decode,
    Skip,
}

/// Whether [`read_shapes`] registers each landmarked capture's depth frame (the millimetre
/// features), or leaves depth out (counting a cohort needs none).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Depth {
    Register,
    Skip,
}

fn read_shapes(
    store: &Store,
    consultation: RowId,
    photos: Photos,
    depth: Depth,
) -> Result<StoredShapes, ServiceError> {
    let mut steps = BTreeMap::new();
    let mut captures = Vec::new();
    let mut provenance = BTreeMap::new();
    let current = store.current_captures(consultation)?;
    let depth_captures: Vec<CaptureRecord> = current
        .iter()
        .filter(|c| c.capture.stream_role == "depth")
        .cloned()
        .collect();
    let mut calibrations = CalibrationVersions::default();
    for capture in current {
        if !is_best_frame(&capture) || capture.capture.stream_role == "depth" {
            continue;
        }
        let step = capture.capture.protocol_step.clone();
        let Some((scheme, set)) = preferred_set(store.landmark_sets_in_force(capture.id)?) else {
            continue;
        };
        let points = set
            .set
            .points
            .iter()
            .map(|p| match p.visibility {
                Visibility::Absent => nalgebra::Point2::new(f64::NAN, f64::NAN),
                Visibility::Visible | Visibility::Occluded => nalgebra::Point2::new(p.x, p.y),
            })
            .collect();
        let image = if photos == Photos::Decode && STEPS_NEEDING_IMAGE.contains(&step.as_str()) {
            let bytes = store.read_media(&capture.capture.media)?;
            let decoded = image::load_from_memory(&bytes).map_err(|e| ServiceError::Image {
                capture: capture.id,
                step: step.clone(),
                reason: e.to_string(),
            })?;
            Some(decoded.to_luma8())
        } else {
            None
        };
        let replaces_richer = steps.get(&step).is_some_and(|existing: &LandmarkedImage| {
            scheme_rank(existing.scheme) <= scheme_rank(scheme)
        });
        if replaces_richer {
            continue;
        }
        let (registered, depth_unavailable) = match depth {
            Depth::Skip => (None, None),
            Depth::Register => {
                match registered_depth(store, &capture, &depth_captures, &mut calibrations)? {
                    Ok((view, origin)) => {
                        provenance.insert(step.clone(), origin);
                        (Some(view), None)
                    }
                    Err(reason) => {
                        provenance.remove(&step);
                        (None, Some(reason))
                    }
                }
            }
        };
        captures.push(capture.id);
        steps.insert(
            step,
            LandmarkedImage {
                scheme,
                points,
                image,
                depth: registered,
                depth_unavailable,
            },
        );
    }
    captures.extend(
        provenance
            .values()
            .map(|p: &DepthProvenance| p.depth_capture),
    );
    Ok(StoredShapes {
        shapes: ConsultationShapes { steps },
        captures,
        depth: provenance,
    })
}

/// Labelled consultations and their landmarks, before features.
struct LabelledShapes {
    source: String,
    ids: Vec<String>,
    labels: Vec<DifficultyLabel>,
    shapes: Vec<ConsultationShapes>,
    dates: Vec<NaiveDate>,
    consultations: usize,
    labelled: [usize; 3],
    excluded: BTreeMap<String, usize>,
    demo: bool,
}

fn difficulty_label(label: GroundTruthLabel) -> Option<DifficultyLabel> {
    match label {
        GroundTruthLabel::Easy => Some(DifficultyLabel::Easy),
        GroundTruthLabel::Intermediate => Some(DifficultyLabel::Intermediate),
        GroundTruthLabel::Difficult => Some(DifficultyLabel::Difficult),
        GroundTruthLabel::Unlabeled => None,
    }
}

const NO_LABEL: &str = "no ground-truth label yet (IDS and Cormack–Lehane grade incomplete)";
/// Demo and synthetic captures are not photographs of the patient and never train a model.
pub const NOT_PATIENT_DATA: &str =
    "captured from the demo recording or a synthetic sensor, not from the patient";
/// Captures stored before their source was recorded may be the demo (the former default).
pub const SOURCE_NOT_RECORDED: &str =
    "captures stored before their source was recorded (they may be the demo); retake them";
const NO_FRONTAL: &str = "no landmarks on the frontal neutral capture";

fn stored_shapes(
    store: &Store,
    photos: Photos,
    depth: Depth,
) -> Result<LabelledShapes, ServiceError> {
    let export = store.cohort_export()?;
    let mut out = LabelledShapes {
        source: format!("store {}", store.database_path().display()),
        ids: Vec::new(),
        labels: Vec::new(),
        shapes: Vec::new(),
        dates: Vec::new(),
        consultations: export.rows.len(),
        labelled: [0; 3],
        excluded: BTreeMap::new(),
        demo: false,
    };
    for ((row, &consultation), source) in export
        .rows
        .iter()
        .zip(&export.consultation_ids)
        .zip(&export.sources)
    {
        if let Some(reason) = source_exclusion(source) {
            *out.excluded.entry(reason.into()).or_default() += 1;
            continue;
        }
        let Some(label) = difficulty_label(row.label) else {
            *out.excluded.entry(NO_LABEL.into()).or_default() += 1;
            continue;
        };
        out.labelled[label.index()] += 1;
        let shapes = read_shapes(store, consultation, photos, depth)?.shapes;
        if !shapes.steps.contains_key(steps::FRONTAL_NEUTRAL) {
            *out.excluded.entry(NO_FRONTAL.into()).or_default() += 1;
            continue;
        }
        let date = store
            .consultation(consultation)?
            .map(|record| record.consultation.visit_date);
        out.ids
            .push(format!("{}#{}", row.study_id, row.consultation_number));
        out.labels.push(label);
        out.shapes.push(shapes);
        out.dates.extend(date);
    }
    Ok(out)
}

/// Why a consultation's captures may not train a clinical model, if they may not.
fn source_exclusion(source: &crate::domain::SourceSummary) -> Option<&'static str> {
    use crate::domain::SourceKind;
    if source.has(SourceKind::Demo) || source.has(SourceKind::Synthetic) {
        Some(NOT_PATIENT_DATA)
    } else if source.has(SourceKind::Unknown) {
        Some(SOURCE_NOT_RECORDED)
    } else {
        None
    }
}

fn demo_shapes(seed: u64) -> Result<LabelledShapes, ServiceError> {
    let spec = DemoShapeSpec {
        seed,
        ..DemoShapeSpec::default()
    };
    let cohort = spec.generate();
    let mut labelled = [0; 3];
    for &label in &cohort.labels {
        labelled[label.index()] += 1;
    }
    Ok(LabelledShapes {
        source: format!("{DEMO_SHAPES_SOURCE} (seed {seed})"),
        consultations: cohort.labels.len(),
        ids: cohort.ids,
        labels: cohort.labels,
        shapes: cohort.shapes,
        dates: Vec::new(),
        labelled,
        excluded: BTreeMap::new(),
        demo: true,
    })
}

fn labelled_shapes(store: &Store, data: TrainingData) -> Result<LabelledShapes, ServiceError> {
    match data {
        TrainingData::StoredCohort => stored_shapes(store, Photos::Decode, Depth::Register),
        TrainingData::Demo { seed } => demo_shapes(seed),
    }
}

/// The features of every labelled consultation as a cohort, with the extractor fitted on all
/// of them that computed them (the deployed model's), and the same consultations as a
/// [`RefittedFeatures`] source whose models the evaluation refits inside every training set.
/// Features present in fewer than [`FEATURE_COVERAGE`] of the consultations are dropped;
/// consultations lacking a kept feature are left out and counted in `excluded`. The kept
/// consultations' shapes move into the source.
fn featurise(
    data: &mut LabelledShapes,
) -> Result<(Cohort, FeatureExtractor, RefittedFeatures), ServiceError> {
    if data.shapes.is_empty() {
        return Err(ServiceError::NotEnoughData(
            "no labelled consultation has landmarks on its frontal neutral capture".into(),
        ));
    }
    let set = FeatureExtractor::choose_feature_set(&data.shapes);
    let config = ExtractorConfig::default();
    let extractor = FeatureExtractor::fit(&data.shapes, set, &config)?;
    let vectors: Vec<FeatureVector> = data.shapes.iter().map(|s| extractor.extract(s)).collect();
    let names = extractor.feature_names();
    let needed = (FEATURE_COVERAGE * vectors.len() as f64).ceil() as usize;
    let kept: Vec<String> = names
        .into_iter()
        .filter(|name| {
            vectors
                .iter()
                .filter(|v| v.values.get(name).is_some_and(|x| x.is_finite()))
                .count()
                >= needed.max(1)
        })
        .collect();
    if kept.is_empty() {
        return Err(ServiceError::NotEnoughData(format!(
            "no feature of the {} set can be computed for {:.0}% of the consultations",
            set.as_str(),
            FEATURE_COVERAGE * 100.0
        )));
    }
    let mut rows = Vec::new();
    for (i, vector) in vectors.iter().enumerate() {
        match kept
            .iter()
            .find(|name| !vector.values.get(*name).is_some_and(|x| x.is_finite()))
        {
            None => rows.push(i),
            Some(name) => {
                *data
                    .excluded
                    .entry(format!(
                        "lacks feature {name}, which most consultations have"
                    ))
                    .or_default() += 1;
            }
        }
    }
    let columns = kept
        .iter()
        .map(|name| rows.iter().map(|&i| vectors[i].values[name]).collect())
        .collect();
    let source = RefittedFeatures::new(
        rows.iter()
            .map(|&i| std::mem::take(&mut data.shapes[i]))
            .collect(),
        set,
        config,
        &kept,
    );
    let cohort = Cohort {
        source: data.source.clone(),
        ids: rows.iter().map(|&i| data.ids[i].clone()).collect(),
        labels: rows.iter().map(|&i| data.labels[i]).collect(),
        features: FeatureMatrix::from_columns(kept, columns)?,
        demo: data.demo,
    };
    Ok((cohort, extractor, source))
}

/// What the stored cohort can train on now (cheap enough for a screen refresh on a few
/// thousand consultations: no images are decoded and no PCA is fitted).
pub fn cohort_status(store: &Store) -> Result<CohortStatus, ServiceError> {
    let data = stored_shapes(store, Photos::Skip, Depth::Skip)?;
    let mut usable = [0; 3];
    for &label in &data.labels {
        usable[label.index()] += 1;
    }
    Ok(CohortStatus {
        consultations: data.consultations,
        labelled: data.labelled,
        usable,
        feature_set: (!data.shapes.is_empty())
            .then(|| FeatureExtractor::choose_feature_set(&data.shapes)),
        excluded: data.excluded.into_iter().collect(),
    })
}

/// The training cohort's features and labels (for the per-class histograms of thesis
/// figure 4.6), computed exactly as training would.
pub fn training_cohort(store: &Store, data: TrainingData) -> Result<Cohort, ServiceError> {
    let mut shapes = labelled_shapes(store, data)?;
    Ok(featurise(&mut shapes)?.0)
}

/// The demo shapes of `seed` featurised as training featurises them: the cohort (feature
/// models fitted on every patient) and the source that refits them per training set.
pub(super) fn demo_featurised(seed: u64) -> Result<(Cohort, RefittedFeatures), ServiceError> {
    let mut data = demo_shapes(seed)?;
    let (cohort, _, refitted) = featurise(&mut data)?;
    Ok((cohort, refitted))
}

/// The protocol configuration for a request: the thesis protocol with the request's R and seed
/// on every core.
pub fn protocol_config(request: &TrainRequest) -> ProtocolConfig {
    ProtocolConfig {
        partitions: request.partitions,
        seed: request.seed,
        n_threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
        ..ProtocolConfig::default()
    }
}

/// Evaluates the thesis protocol on the chosen cohort, trains the model on all of it, and
/// registers the artefact. `progress` is called as work advances; returning `false` cancels,
/// and a cancelled run stores nothing.
pub fn train_difficulty(
    store: &mut Store,
    actor: &str,
    request: &TrainRequest,
    progress: &mut dyn FnMut(TrainProgress) -> bool,
) -> Result<TrainedModel, ServiceError> {
    train_with_config(store, actor, request, &protocol_config(request), progress)
}

/// [`train_difficulty`] with an explicit protocol configuration (tests use smaller forests).
pub fn train_with_config(
    store: &mut Store,
    actor: &str,
    request: &TrainRequest,
    config: &ProtocolConfig,
    progress: &mut dyn FnMut(TrainProgress) -> bool,
) -> Result<TrainedModel, ServiceError> {
    let report_progress = |progress: &mut dyn FnMut(TrainProgress) -> bool, stage, fraction| {
        if progress(TrainProgress { stage, fraction }) {
            Ok(())
        } else {
            Err(ServiceError::Cancelled)
        }
    };
    report_progress(progress, TrainStage::Features, 0.0)?;
    let mut data = labelled_shapes(store, request.data)?;
    let dates = data
        .dates
        .iter()
        .min()
        .copied()
        .zip(data.dates.iter().max().copied());
    let (cohort, extractor, refitted) = featurise(&mut data)?;
    report_progress(progress, TrainStage::Features, 0.05)?;
    let mut cancelled = false;
    let report = evaluate_with(&cohort, &refitted, config, &[request.scenario], &mut |p| {
        let done = p.partitions_done as f32 / p.partitions_total.max(1) as f32;
        let fraction = (0.05 + 0.85 * done).min(0.9);
        let stage = TrainStage::Evaluating {
            done: p.partitions_done,
            total: p.partitions_total,
        };
        cancelled = !progress(TrainProgress { stage, fraction });
        !cancelled
    });
    if cancelled {
        return Err(ServiceError::Cancelled);
    }
    let report = report?;
    let scenario_report =
        report.scenarios.into_iter().next().ok_or_else(|| {
            ServiceError::NotEnoughData("the evaluation produced no report".into())
        })?;
    report_progress(progress, TrainStage::FinalFit, 0.9)?;
    let final_fit = DifficultyModel::train_until(
        &cohort,
        &refitted,
        request.scenario,
        extractor.feature_set().as_str(),
        config,
        request.threshold,
        Some(&scenario_report),
        dates,
        &mut || {
            progress(TrainProgress {
                stage: TrainStage::FinalFit,
                fraction: 0.9,
            })
        },
    );
    let mut model = match final_fit {
        Err(ModelError::Training(ProtocolError::Cancelled)) => return Err(ServiceError::Cancelled),
        other => other?,
    };
    model.extractor = Some(extractor);
    report_progress(progress, TrainStage::Saving, 0.97)?;
    let json = serde_json::to_vec(&model).map_err(|source| ModelError::Json {
        path: "<new model>".into(),
        source,
    })?;
    let excluded: Vec<(String, usize)> = data
        .excluded
        .iter()
        .map(|(reason, count)| (reason.clone(), *count))
        .collect();
    let mut parameters = model_parameters(&model, request);
    parameters.insert(
        "excluded_consultations".into(),
        serde_json::json!(excluded
            .iter()
            .map(|(reason, count)| serde_json::json!({"reason": reason, "count": count}))
            .collect::<Vec<_>>()),
    );
    let registration = NewModel {
        kind: DIFFICULTY_MODEL_KIND.into(),
        parameters,
        metrics: model_metrics(&scenario_report),
        file: ModelFile::None,
    };
    let (model_id, version) = store.write(actor, |w| {
        let media = w.put_media(&json, "application/json", None)?;
        w.register_model(&NewModel {
            file: ModelFile::Media(media),
            ..registration
        })
    })?;
    let _ = progress(TrainProgress {
        stage: TrainStage::Saving,
        fraction: 1.0,
    });
    Ok(TrainedModel {
        model_id,
        version,
        model,
        report: scenario_report,
        excluded,
    })
}

fn model_parameters(
    model: &DifficultyModel,
    request: &TrainRequest,
) -> serde_json::Map<String, serde_json::Value> {
    let value = serde_json::json!({
        "scenario": model.scenario,
        "feature_set": model.scheme,
        "features": model.features,
        "max_features": model.max_features,
        "threshold": model.threshold,
        "partitions": request.partitions,
        "seed": request.seed,
        "training_data": request.data,
        "demo": model.banner.is_some(),
    });
    match value {
        serde_json::Value::Object(map) => map,
        _ => serde_json::Map::new(),
    }
}

fn model_metrics(report: &ScenarioReport) -> serde_json::Map<String, serde_json::Value> {
    let value = serde_json::json!({
        "auc": report.auc,
        "methods": report.methods,
        "positives": report.positives,
        "negatives": report.negatives,
        "partitions": report.partitions.len(),
    });
    match value {
        serde_json::Value::Object(map) => map,
        _ => serde_json::Map::new(),
    }
}

fn load_model(store: &Store, record: &ModelRecord) -> Result<DifficultyModel, ServiceError> {
    let failure = |reason: String| ServiceError::ModelFile {
        kind: record.model.kind.clone(),
        version: record.version,
        id: record.id,
        reason,
    };
    let ModelFile::Media(hash) = &record.model.file else {
        return Err(failure("its file is not in the media store".into()));
    };
    let bytes = store.read_media(hash)?;
    let text = std::str::from_utf8(&bytes).map_err(|e| failure(e.to_string()))?;
    let model = DifficultyModel::from_json(text, &format!("media {hash}"))
        .map_err(|e| failure(e.to_string()))?;
    if let Some(extractor) = &model.extractor {
        extractor.validate().map_err(|e| failure(e.to_string()))?;
    }
    Ok(model)
}

/// Every registered difficulty model with its artefact, newest first.
pub fn difficulty_models(store: &Store) -> Result<Vec<StoredModel>, ServiceError> {
    let mut models = Vec::new();
    for record in store.list_models()? {
        if record.model.kind == DIFFICULTY_MODEL_KIND {
            let model = load_model(store, &record)?;
            models.push(StoredModel { record, model });
        }
    }
    models.sort_by(|a, b| b.record.version.cmp(&a.record.version));
    Ok(models)
}

/// The latest difficulty model's prediction for a consultation, computed from the landmarks
/// of its current captures. Read-only: [`record_prediction`] stores one.
pub fn predict_consultation(
    store: &Store,
    consultation: RowId,
) -> Result<PredictionAvailability, ServiceError> {
    // A prediction is clinical information, like a stored one (issue 11: predictions are
    // the clinicians'), although every input it reads is open to annotators and reviewers.
    store.authorize(crate::store::Action::ReadPredictions)?;
    let record = store
        .consultation(consultation)?
        .ok_or(ServiceError::UnknownConsultation(consultation))?;
    let Some(model_record) = store.latest_model(DIFFICULTY_MODEL_KIND)? else {
        return Ok(PredictionAvailability::NoModel);
    };
    let model = load_model(store, &model_record)?;
    let Some(extractor) = &model.extractor else {
        return Err(ServiceError::ModelFile {
            kind: model_record.model.kind.clone(),
            version: model_record.version,
            id: model_record.id,
            reason:
                "it was trained on a features CSV and has no feature pipeline to apply to captures"
                    .into(),
        });
    };
    let stored = consultation_shapes(store, consultation)?;
    let features = extractor.extract(&stored.shapes);
    let missing: Vec<MissingFeature> = model
        .features
        .iter()
        .filter(|name| !features.values.get(*name).is_some_and(|v| v.is_finite()))
        .map(|name| {
            features
                .missing
                .iter()
                .find(|m| &m.name == name)
                .cloned()
                .unwrap_or_else(|| MissingFeature {
                    name: name.clone(),
                    reason: "not computed from the captures so far".into(),
                })
        })
        .collect();
    if !missing.is_empty() {
        return Ok(PredictionAvailability::MissingInputs {
            model_version: model_record.version,
            missing,
        });
    }
    let values: HashMap<String, f64> = features
        .values
        .iter()
        .map(|(k, v)| (k.clone(), *v))
        .collect();
    let prediction = model.predict(&values)?;
    let contributions = model.contributions(&values)?;
    Ok(PredictionAvailability::Ready(Box::new(
        ConsultationPrediction {
            consultation_id: consultation,
            model_id: model_record.id,
            model_version: model_record.version,
            feature_set: extractor.feature_set(),
            banner: prediction.banner.clone(),
            prediction,
            features,
            contributions,
            bedside: BedsideScores::compute(&record.consultation.assessment),
            input_captures: stored.captures,
            depth: stored.depth,
            capture_source: store.consultation_source(consultation)?,
        },
    )))
}

/// The bedside fields the captures measure, with the registered depth frames their
/// millimetres come from (the provenance a confirmed measurement is stored with).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MeasuredBedside {
    pub estimates: BedsideEstimates,
    /// Per protocol step, the depth frame registered to its landmarked capture.
    pub depth: BTreeMap<String, DepthProvenance>,
}

/// A measured bedside length in millimetres with what it rests on.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MeasuredLength {
    pub value_mm: f64,
    pub provenance: DepthProvenance,
}

impl MeasuredBedside {
    /// The thyromental distance measured on the neutral profile (`profile_neutral`).
    pub fn thyromental_distance(&self) -> Option<MeasuredLength> {
        self.length(
            self.estimates.thyromental_distance_mm,
            steps::PROFILE_NEUTRAL,
        )
    }

    /// The interincisor gap measured on the mouth-open image (`frontal_mouth_open`).
    pub fn interincisor_gap(&self) -> Option<MeasuredLength> {
        self.length(
            self.estimates.interincisor_gap_mm,
            steps::FRONTAL_MOUTH_OPEN,
        )
    }

    fn length(&self, value: Option<f64>, step: &str) -> Option<MeasuredLength> {
        Some(MeasuredLength {
            value_mm: value?,
            provenance: self.depth.get(step)?.clone(),
        })
    }
}

/// The bedside fields the consultation's captures measure (thyromental distance and
/// interincisor gap where a registered depth map exists, head-and-neck extension from the
/// profile steps), for the clinician to confirm or override at the bedside.
pub fn measured_bedside(
    store: &Store,
    consultation: RowId,
) -> Result<MeasuredBedside, ServiceError> {
    let stored = read_shapes(store, consultation, Photos::Skip, Depth::Register)?;
    Ok(MeasuredBedside {
        estimates: bedside_estimates(&stored.shapes),
        depth: stored.depth,
    })
}

/// Stores a prediction with the feature set, features and explanation it rests on.
pub fn record_prediction(
    store: &mut Store,
    actor: &str,
    prediction: &ConsultationPrediction,
) -> Result<RowId, ServiceError> {
    let outputs = match serde_json::json!({
        "probability_difficult": prediction.prediction.probability_difficult,
        "difficult": prediction.prediction.difficult,
        "threshold": prediction.prediction.threshold,
        "feature_set": prediction.feature_set,
        "features": prediction.features.values,
        "millimetre_origins": prediction.features.millimetre_origins,
        "depth": prediction.depth,
        "contributions": prediction.contributions,
        "banner": prediction.banner,
        "capture_source": prediction.capture_source.column_text(),
        "capture_source_warning": prediction.capture_source.warning(),
    }) {
        serde_json::Value::Object(map) => map,
        _ => serde_json::Map::new(),
    };
    Ok(store.write(actor, |w| {
        w.add_prediction(&NewPrediction {
            consultation_id: prediction.consultation_id,
            model_id: prediction.model_id,
            // The forest separates difficult from the rest; "not difficult" is no class of
            // its own (easy or intermediate), so only a positive decision names a label, and a
            // demo model's decision names none.
            predicted_label: (prediction.prediction.difficult
                && prediction.banner.is_none()
                && prediction.capture_source.is_patient_data())
            .then_some(GroundTruthLabel::Difficult),
            score: Some(prediction.prediction.probability_difficult),
            outputs,
            input_captures: prediction.input_captures.clone(),
        })
    })?)
}

/// Version of the stored Mallampati model format.
pub const MALLAMPATI_FORMAT_VERSION: u32 = 1;

/// What a Mallampati model was trained on and how it evaluated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MallampatiSummary {
    pub samples: usize,
    pub subjects: usize,
    /// Samples per class 1–4.
    pub class_counts: [usize; 4],
    /// Oral-cavity texture coefficients the classifier reads.
    pub features: Vec<String>,
    pub loso: LosoReport,
}

/// The stored Mallampati artefact: the texture pipeline and the classifier of chapter 3.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MallampatiModel {
    pub format_version: u32,
    pub extractor: FeatureExtractor,
    pub classifier: MallampatiClassifier,
    pub summary: MallampatiSummary,
    pub created: chrono::DateTime<chrono::Utc>,
}

#[derive(Debug, Clone)]
pub struct TrainedMallampati {
    pub model_id: RowId,
    pub version: u32,
    pub summary: MallampatiSummary,
}

/// Prefix of the oral-cavity texture features (the tongue-out step's texture PCA).
const TEXTURE_PREFIX: &str = "frontal_tongue_out.texture_pc";

/// Trains the Mallampati classifier (thesis chapter 3) on the stored consultations that have a
/// Mallampati class and a landmarked tongue-out capture: oral-cavity texture PCA features,
/// RFE-selected RBF SVMs one against one, evaluated leave-one-subject-out (a patient's
/// consultations never straddle training and test), then trained on all and registered.
pub fn train_mallampati(
    store: &mut Store,
    actor: &str,
    selected_features: usize,
    seed: u64,
) -> Result<TrainedMallampati, ServiceError> {
    let export = store.cohort_export()?;
    let mut shapes = Vec::new();
    let mut subjects = Vec::new();
    let mut classes = Vec::new();
    for ((row, &consultation), source) in export
        .rows
        .iter()
        .zip(&export.consultation_ids)
        .zip(&export.sources)
    {
        let Some(class) = row.mallampati_class else {
            continue;
        };
        if source_exclusion(source).is_some() {
            continue;
        }
        let stored = consultation_shapes(store, consultation)?.shapes;
        if stored
            .steps
            .get(steps::FRONTAL_TONGUE_OUT)
            .is_some_and(|s| s.image.is_some())
        {
            shapes.push(stored);
            subjects.push(row.study_id.to_string());
            classes.push(class.number());
        }
    }
    if shapes.is_empty() {
        return Err(ServiceError::NotEnoughData(
            "no consultation has both a Mallampati class and a landmarked tongue-out capture"
                .into(),
        ));
    }
    let set = FeatureExtractor::choose_feature_set(&shapes);
    let extractor = FeatureExtractor::fit(&shapes, set, &ExtractorConfig::default())?;
    let features: Vec<String> = extractor
        .feature_names()
        .into_iter()
        .filter(|name| name.starts_with(TEXTURE_PREFIX))
        .collect();
    if features.is_empty() {
        return Err(ServiceError::NotEnoughData(
            "the oral-cavity texture model could not be fitted on the tongue-out captures".into(),
        ));
    }
    let mut samples = Vec::new();
    for ((shape, subject), class) in shapes.iter().zip(subjects).zip(classes) {
        let vector = extractor.extract(shape);
        let values: Option<Vec<f64>> = features
            .iter()
            .map(|name| vector.values.get(name).copied().filter(|v| v.is_finite()))
            .collect();
        if let Some(features) = values {
            samples.push(MallampatiSample {
                subject,
                class,
                features,
            });
        }
    }
    let config = MallampatiConfig {
        selected_features: selected_features.min(features.len()).max(1),
        seed,
        ..MallampatiConfig::default()
    };
    let loso = leave_one_subject_out(&samples, &config)?;
    let classifier = MallampatiClassifier::train(&samples, &config)?;
    let mut class_counts = [0; 4];
    for s in &samples {
        class_counts[usize::from(s.class.clamp(1, 4)) - 1] += 1;
    }
    let summary = MallampatiSummary {
        samples: samples.len(),
        subjects: samples
            .iter()
            .map(|s| s.subject.as_str())
            .collect::<std::collections::BTreeSet<_>>()
            .len(),
        class_counts,
        features,
        loso,
    };
    let model = MallampatiModel {
        format_version: MALLAMPATI_FORMAT_VERSION,
        extractor,
        classifier,
        summary: summary.clone(),
        created: chrono::Utc::now(),
    };
    let json = serde_json::to_vec(&model).map_err(|source| ModelError::Json {
        path: "<new Mallampati model>".into(),
        source,
    })?;
    let parameters = match serde_json::json!({
        "feature_set": set,
        "selected_features": config.selected_features,
        "seed": seed,
    }) {
        serde_json::Value::Object(map) => map,
        _ => serde_json::Map::new(),
    };
    let metrics = match serde_json::to_value(&summary.loso) {
        Ok(serde_json::Value::Object(map)) => map,
        _ => serde_json::Map::new(),
    };
    let (model_id, version) = store.write(actor, |w| {
        let media = w.put_media(&json, "application/json", None)?;
        w.register_model(&NewModel {
            kind: MALLAMPATI_MODEL_KIND.into(),
            parameters,
            metrics,
            file: ModelFile::Media(media),
        })
    })?;
    Ok(TrainedMallampati {
        model_id,
        version,
        summary,
    })
}
