//! The stored difficulty model: the forest of the thesis pipeline (4.3.3) together with
//! everything a model card must show — which features and landmark scheme it rests on, the
//! cohort it was trained on, how it evaluated, and the decision threshold. Serialised as
//! versioned JSON; loading validates the forest so a damaged file is an error, not a crash.

use std::collections::HashMap;
use std::path::Path;

use chrono::{DateTime, NaiveDate, Utc};
use serde::{Deserialize, Serialize};

use super::cohort::{Cohort, Scenario, DEMO_BANNER};
use super::forest::{FeatureMatrix, ForestError, RandomForest};
use super::protocol::{
    train_pipeline_refitting, FeatureSource, MethodSummary, ProtocolConfig, ProtocolError,
    ScenarioReport, ThresholdMethod,
};
use super::roc::Summary;
use crate::morphometry::FeatureExtractor;

/// Median of a non-empty column (the mean of the two middle values for an even count).
fn median(values: &[f64]) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => sorted[n / 2],
        _ => (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0,
    }
}

/// Version of the model file format written by this build; older versions are rejected by
/// name until a migration exists.
pub const MODEL_FORMAT_VERSION: u32 = 1;

/// Largest model file read (a 100-tree forest on 1000 patients is about 5 MB of JSON).
pub const MAX_MODEL_BYTES: u64 = 512 * 1024 * 1024;

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("cannot read or write model file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("model file {path} is {bytes} bytes, more than the {limit}-byte limit")]
    TooLarge {
        path: String,
        bytes: u64,
        limit: u64,
    },
    #[error("model file {path} is not a valid model: {source}")]
    Json {
        path: String,
        source: serde_json::Error,
    },
    #[error("model file {path} has format version {found}; this build reads version {MODEL_FORMAT_VERSION}")]
    Version { path: String, found: u32 },
    #[error("model file {path}: {source}")]
    Forest { path: String, source: ForestError },
    #[error("model file {path} lists {features} features but its forest takes {forest}")]
    FeatureCount {
        path: String,
        features: usize,
        forest: usize,
    },
    #[error("model file {path} lists {features} features but {references} reference values")]
    ReferenceCount {
        path: String,
        features: usize,
        references: usize,
    },
    #[error("model file {path}: threshold {value} is not a probability")]
    Threshold { path: String, value: f64 },
    #[error("feature '{0}' required by the model is missing from the patient's features")]
    MissingFeature(String),
    #[error("feature '{name}' of the patient is not a finite number ({value})")]
    NonFiniteFeature { name: String, value: f64 },
    #[error(transparent)]
    Training(#[from] ProtocolError),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// Difficult tracheal intubation (thesis chapter 4).
    Difficulty,
}

/// The training cohort as the model card shows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainingCohort {
    pub source: String,
    pub patients: usize,
    /// Patients per label: easy, intermediate, difficult.
    pub label_counts: [usize; 3],
    /// Control and difficult patients of the scenario the model was trained for.
    pub controls: usize,
    pub difficult: usize,
    /// Consultation dates of the first and last patient, when the store provides them.
    pub first_date: Option<NaiveDate>,
    pub last_date: Option<NaiveDate>,
}

/// The evaluation behind a model: the protocol's AUC and operating points for its scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvaluationSummary {
    pub partitions: usize,
    pub auc: Summary,
    pub methods: Vec<MethodSummary>,
}

impl From<&ScenarioReport> for EvaluationSummary {
    fn from(report: &ScenarioReport) -> Self {
        Self {
            partitions: report.partitions.len(),
            auc: report.auc,
            methods: report.methods.clone(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DecisionThreshold {
    pub method: ThresholdMethod,
    pub value: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DifficultyModel {
    pub format_version: u32,
    pub kind: ModelKind,
    pub scenario: Scenario,
    /// Landmark/feature scheme the features come from (e.g. the booth templates or the
    /// 68-point scheme), recorded with every prediction.
    pub scheme: String,
    /// Feature names in the forest's column order (the k selected, most important first).
    pub features: Vec<String>,
    pub max_features: usize,
    pub training: TrainingCohort,
    pub evaluation: Option<EvaluationSummary>,
    pub threshold: DecisionThreshold,
    /// [`DEMO_BANNER`] when trained on synthetic data; such a model gives no clinical prediction.
    pub banner: Option<String>,
    pub created: DateTime<Utc>,
    pub forest: RandomForest,
    /// The fitted feature pipeline (shape and texture PCA bases) that turns a consultation's
    /// landmarks into the features above; absent for models trained on a features CSV, which
    /// can only be applied to features computed elsewhere.
    #[serde(default)]
    pub extractor: Option<FeatureExtractor>,
    /// Training-cohort median of each feature in `features`, the reference against which a
    /// patient's features are explained ([`DifficultyModel::contributions`]).
    #[serde(default)]
    pub reference_values: Vec<f64>,
}

/// How much one feature moved one patient's prediction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureContribution {
    pub feature: String,
    pub value: f64,
    /// P(difficult) for the patient minus P(difficult) with this feature set to the training
    /// median: positive pushes towards *difficult*.
    pub effect: f64,
}

/// One patient's prediction.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Prediction {
    pub probability_difficult: f64,
    /// Whether the probability reaches the model's threshold.
    pub difficult: bool,
    pub threshold: DecisionThreshold,
    pub scheme: String,
    pub banner: Option<String>,
}

impl DifficultyModel {
    /// Trains the thesis pipeline on the whole `cohort` for `scenario` and records the
    /// artefact; `evaluation` is the protocol's report for that scenario, if it was run.
    pub fn train(
        cohort: &Cohort,
        scenario: Scenario,
        scheme: &str,
        config: &ProtocolConfig,
        threshold_method: ThresholdMethod,
        evaluation: Option<&ScenarioReport>,
        dates: Option<(NaiveDate, NaiveDate)>,
    ) -> Result<Self, ModelError> {
        Self::train_until(
            cohort,
            &cohort.features,
            scenario,
            scheme,
            config,
            threshold_method,
            evaluation,
            dates,
            &mut || true,
        )
    }

    /// [`DifficultyModel::train`], cancellable between forests (see
    /// [`super::protocol::train_pipeline_until`]). The forest is trained on `cohort.features`;
    /// `features` (indexed by cohort row) gives the features of each cross-validation fold
    /// that chooses k and the thresholds, with its feature models refitted on the fold's
    /// training part ([`FeatureSource`]): `&cohort.features` when nothing is fitted.
    #[allow(clippy::too_many_arguments)]
    pub fn train_until(
        cohort: &Cohort,
        features: &dyn FeatureSource,
        scenario: Scenario,
        scheme: &str,
        config: &ProtocolConfig,
        threshold_method: ThresholdMethod,
        evaluation: Option<&ScenarioReport>,
        dates: Option<(NaiveDate, NaiveDate)>,
        keep_going: &mut dyn FnMut() -> bool,
    ) -> Result<Self, ModelError> {
        let problem = cohort.problem(scenario);
        let all_features: Vec<usize> = (0..cohort.features.n_features()).collect();
        let x = cohort
            .features
            .select(&problem.rows, &all_features)
            .map_err(ProtocolError::from)?;
        let pipeline = train_pipeline_refitting(
            &x,
            features,
            &problem.rows,
            &problem.labels,
            config,
            config.seed,
            keep_going,
        )?;
        let reference_values = pipeline
            .selected
            .iter()
            .map(|&f| median(x.column(f)))
            .collect();
        Ok(Self {
            format_version: MODEL_FORMAT_VERSION,
            kind: ModelKind::Difficulty,
            scenario,
            scheme: scheme.to_string(),
            features: pipeline
                .selected
                .iter()
                .map(|&f| cohort.features.names()[f].clone())
                .collect(),
            max_features: pipeline.max_features,
            training: TrainingCohort {
                source: cohort.source.clone(),
                patients: problem.rows.len(),
                label_counts: cohort.label_counts(),
                controls: problem.negatives(),
                difficult: problem.positives(),
                first_date: dates.map(|d| d.0),
                last_date: dates.map(|d| d.1),
            },
            evaluation: evaluation.map(EvaluationSummary::from),
            threshold: DecisionThreshold {
                method: threshold_method,
                value: pipeline.thresholds.get(threshold_method),
            },
            banner: cohort.demo.then(|| DEMO_BANNER.to_string()),
            created: Utc::now(),
            forest: pipeline.forest,
            extractor: None,
            reference_values,
        })
    }

    /// The model's inputs for one patient, in the forest's column order.
    fn columns(&self, features: &HashMap<String, f64>) -> Result<Vec<f64>, ModelError> {
        self.features
            .iter()
            .map(|name| {
                let value = *features
                    .get(name)
                    .ok_or_else(|| ModelError::MissingFeature(name.clone()))?;
                if value.is_finite() {
                    Ok(value)
                } else {
                    Err(ModelError::NonFiniteFeature {
                        name: name.clone(),
                        value,
                    })
                }
            })
            .collect()
    }

    /// P(difficult) for each row of `rows` (each in the forest's column order).
    fn probabilities(&self, rows: &[Vec<f64>]) -> Result<Vec<f64>, ModelError> {
        let columns = (0..self.features.len())
            .map(|f| rows.iter().map(|row| row[f]).collect())
            .collect();
        let forest_error = |source| ModelError::Forest {
            path: "<model>".into(),
            source,
        };
        let x =
            FeatureMatrix::from_columns(self.features.clone(), columns).map_err(forest_error)?;
        self.forest.predict_positive(&x).map_err(forest_error)
    }

    /// Which features pushed this patient's prediction, largest effect first: each feature in
    /// turn is replaced by its training-cohort median and the change of P(difficult) recorded.
    /// A one-at-a-time explanation (it ignores interactions), chosen because it is exact for
    /// the forest as stored and reads in probability units a clinician can weigh.
    pub fn contributions(
        &self,
        features: &HashMap<String, f64>,
    ) -> Result<Vec<FeatureContribution>, ModelError> {
        let patient = self.columns(features)?;
        if self.reference_values.len() != self.features.len() {
            return Ok(Vec::new());
        }
        let mut rows = vec![patient.clone()];
        for (f, reference) in self.reference_values.iter().enumerate() {
            let mut row = patient.clone();
            row[f] = *reference;
            rows.push(row);
        }
        let p = self.probabilities(&rows)?;
        let mut contributions: Vec<FeatureContribution> = self
            .features
            .iter()
            .enumerate()
            .map(|(f, name)| FeatureContribution {
                feature: name.clone(),
                value: patient[f],
                effect: p[0] - p[f + 1],
            })
            .collect();
        contributions.sort_by(|a, b| b.effect.abs().total_cmp(&a.effect.abs()));
        Ok(contributions)
    }

    /// Probability of difficult intubation for one patient's named features.
    pub fn predict(&self, features: &HashMap<String, f64>) -> Result<Prediction, ModelError> {
        let probability_difficult = self.probabilities(&[self.columns(features)?])?[0];
        Ok(Prediction {
            probability_difficult,
            difficult: probability_difficult >= self.threshold.value,
            threshold: self.threshold,
            scheme: self.scheme.clone(),
            banner: self.banner.clone(),
        })
    }

    pub fn save(&self, path: &Path) -> Result<(), ModelError> {
        let display = path.display().to_string();
        let json = serde_json::to_string(self).map_err(|source| ModelError::Json {
            path: display.clone(),
            source,
        })?;
        std::fs::write(path, json).map_err(|source| ModelError::Io {
            path: display,
            source,
        })
    }

    pub fn load(path: &Path) -> Result<Self, ModelError> {
        let display = path.display().to_string();
        let io = |source| ModelError::Io {
            path: display.clone(),
            source,
        };
        let bytes = std::fs::metadata(path).map_err(io)?.len();
        if bytes > MAX_MODEL_BYTES {
            return Err(ModelError::TooLarge {
                path: display,
                bytes,
                limit: MAX_MODEL_BYTES,
            });
        }
        Self::from_json(&std::fs::read_to_string(path).map_err(io)?, &display)
    }

    /// Parses and validates a model; `source` names it in errors.
    pub fn from_json(text: &str, source: &str) -> Result<Self, ModelError> {
        let path = source.to_string();
        // Read the version first so an old file says so instead of failing on a missing field.
        #[derive(Deserialize)]
        struct Version {
            format_version: u32,
        }
        let version: Version = serde_json::from_str(text).map_err(|source| ModelError::Json {
            path: path.clone(),
            source,
        })?;
        if version.format_version != MODEL_FORMAT_VERSION {
            return Err(ModelError::Version {
                path,
                found: version.format_version,
            });
        }
        let model: Self = serde_json::from_str(text).map_err(|source| ModelError::Json {
            path: path.clone(),
            source,
        })?;
        model
            .forest
            .validate()
            .map_err(|source| ModelError::Forest {
                path: path.clone(),
                source,
            })?;
        if model.features.len() != model.forest.n_features() {
            return Err(ModelError::FeatureCount {
                path,
                features: model.features.len(),
                forest: model.forest.n_features(),
            });
        }
        if !model.reference_values.is_empty()
            && model.reference_values.len() != model.features.len()
        {
            return Err(ModelError::ReferenceCount {
                path,
                features: model.features.len(),
                references: model.reference_values.len(),
            });
        }
        if !(0.0..=1.0).contains(&model.threshold.value) {
            return Err(ModelError::Threshold {
                path,
                value: model.threshold.value,
            });
        }
        Ok(model)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::predict::demo::DemoCohortSpec;
    use crate::predict::protocol::KGrid;

    fn demo_model() -> (Cohort, DifficultyModel) {
        let spec = DemoCohortSpec {
            patients: 500,
            informative: 2,
            noise: 3,
            effect_size: 2.0,
            seed: 9,
            ..Default::default()
        };
        let cohort = Cohort::parse(
            &spec.generate().unwrap().to_csv(),
            "demo.csv",
            "id",
            "label",
        )
        .unwrap();
        let config = ProtocolConfig {
            n_trees: 20,
            k_grid: KGrid {
                start: 5,
                stop: 5,
                step: 1,
            },
            ..Default::default()
        };
        let model = DifficultyModel::train(
            &cohort,
            Scenario::RealWorld,
            "demo",
            &config,
            ThresholdMethod::ClassImbalance,
            None,
            None,
        )
        .unwrap();
        (cohort, model)
    }

    #[test]
    fn a_saved_model_loads_and_predicts_the_same() {
        let (cohort, model) = demo_model();
        assert_eq!(model.banner.as_deref(), Some(DEMO_BANNER));
        assert_eq!(model.training.difficult, cohort.label_counts()[2]);
        // Eq. 4.5 on the whole cohort: the difficult share.
        assert!(
            (model.threshold.value
                - model.training.difficult as f64 / model.training.patients as f64)
                .abs()
                < 1e-12
        );
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("model.json");
        model.save(&path).unwrap();
        let loaded = DifficultyModel::load(&path).unwrap();
        let patient: HashMap<String, f64> = cohort
            .features
            .names()
            .iter()
            .enumerate()
            .map(|(f, name)| (name.clone(), cohort.features.value(0, f)))
            .collect();
        assert_eq!(
            loaded.predict(&patient).unwrap(),
            model.predict(&patient).unwrap()
        );
        // A patient beyond the difficult class (both informative features at 4, the difficult
        // mean being 2 and the easy mean 0, unit SD) is called difficult, one at −2 is not.
        let mut extreme = patient.clone();
        for name in ["informative_01", "informative_02"] {
            extreme.insert(name.into(), 4.0);
        }
        assert!(model.predict(&extreme).unwrap().difficult);
        for name in ["informative_01", "informative_02"] {
            extreme.insert(name.into(), -2.0);
        }
        assert!(!model.predict(&extreme).unwrap().difficult);
    }

    #[test]
    fn damaged_or_foreign_model_files_are_errors_naming_the_file() {
        let (_, model) = demo_model();
        let json = serde_json::to_string(&model).unwrap();
        let old = json.replacen("\"format_version\":1", "\"format_version\":0", 1);
        assert!(matches!(
            DifficultyModel::from_json(&old, "m.json"),
            Err(ModelError::Version { found: 0, .. })
        ));
        let err = DifficultyModel::from_json("{\"format_version\":1}", "m.json").unwrap_err();
        assert!(matches!(err, ModelError::Json { .. }) && err.to_string().contains("m.json"));
        let mut bad = model.clone();
        bad.threshold.value = 1.5;
        let err = DifficultyModel::from_json(&serde_json::to_string(&bad).unwrap(), "m.json")
            .unwrap_err();
        assert!(matches!(err, ModelError::Threshold { .. }));
        let mut missing = HashMap::new();
        missing.insert("informative_01".to_string(), 0.0);
        assert!(matches!(
            model.predict(&missing),
            Err(ModelError::MissingFeature(_))
        ));
    }
}
