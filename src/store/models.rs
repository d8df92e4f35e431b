//! Registered models and their predictions.
//!
//! A model row records what was trained or installed (kind, parameters, evaluation metrics)
//! and where its file is: stored as media when trained in the application, or an external
//! path for third-party files installed by the system (e.g. Debian's dlib shape predictor,
//! which must not be copied into the data directory). Versions count up per kind, so
//! "landmarks v3" names one exact file. Predictions name the model that made them and the
//! captures they were computed from, so every prediction can be traced and reproduced.

use std::path::PathBuf;

use rusqlite::{params, Connection};
use serde::{Deserialize, Serialize};

use crate::domain::GroundTruthLabel;

use super::captures::{check_identifier, get_capture};
use super::ids::RowId;
use super::media::MediaHash;
use super::roles::Action;
use super::sql;
use super::{Store, StoreError, Writer};

/// Where a model's file is.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum ModelFile {
    /// Parameters only (e.g. a linear classifier fully described by `parameters`).
    None,
    /// A file stored in the media directory.
    Media(MediaHash),
    /// A file installed outside the data directory.
    External(PathBuf),
}

/// A model to register.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NewModel {
    /// Model kind, e.g. `landmarks_ert`, `difficulty_classifier`.
    pub kind: String,
    pub parameters: serde_json::Map<String, serde_json::Value>,
    pub metrics: serde_json::Map<String, serde_json::Value>,
    pub file: ModelFile,
}

/// A registered model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelRecord {
    pub id: RowId,
    pub version: u32,
    pub model: NewModel,
    pub created_at: String,
    pub created_by: String,
}

/// A prediction to store.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NewPrediction {
    pub consultation_id: RowId,
    pub model_id: RowId,
    /// Predicted class (thesis section 4.3.3), when the model outputs one.
    pub predicted_label: Option<GroundTruthLabel>,
    /// Continuous output (e.g. probability of the difficult class or a discriminant value).
    pub score: Option<f64>,
    /// Further outputs: per-class probabilities, selected features.
    pub outputs: serde_json::Map<String, serde_json::Value>,
    /// Captures the prediction was computed from.
    pub input_captures: Vec<RowId>,
}

/// A stored prediction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PredictionRecord {
    pub id: RowId,
    pub prediction: NewPrediction,
    pub created_at: String,
    pub created_by: String,
}

/// The kind of the booth's landmark models (dlib shape predictors and native ERT files).
pub const LANDMARK_MODEL_KIND: &str = "landmarks_ert";

impl Writer<'_> {
    /// Registers a model as the next version of its kind; returns its id and version.
    pub fn register_model(&mut self, model: &NewModel) -> Result<(RowId, u32), StoreError> {
        self.authorize(Action::ManageModels)?;
        self.insert_model(model)
    }

    /// The row and audit entry of a model, after the caller's role check.
    pub(super) fn insert_model(&mut self, model: &NewModel) -> Result<(RowId, u32), StoreError> {
        check_identifier("model.kind", &model.kind)?;
        let (file_sha256, external_path) = match &model.file {
            ModelFile::None => (None, None),
            ModelFile::Media(hash) => {
                if super::captures::get_media(&self.tx, hash)
                    .map_err(self.sqlite_error("read media"))?
                    .is_none()
                {
                    return Err(StoreError::Invalid {
                        field: "model.file".into(),
                        reason: format!(
                            "media {hash} is not stored; store it with put_media first"
                        ),
                    });
                }
                (Some(*hash), None)
            }
            ModelFile::External(path) => {
                let text = path
                    .to_str()
                    .filter(|text| !text.is_empty())
                    .ok_or_else(|| StoreError::Invalid {
                        field: "model.file".into(),
                        reason: format!("external path {} must be non-empty UTF-8", path.display()),
                    })?;
                (None, Some(text.to_owned()))
            }
        };
        let version: u32 = self
            .tx
            .query_row(
                "SELECT coalesce(max(version), 0) + 1 FROM models WHERE kind = ?1",
                params![model.kind],
                |row| row.get(0),
            )
            .map_err(self.sqlite_error("number model version"))?;
        let id = RowId::new();
        self.tx
            .execute(
                "INSERT INTO models (id, kind, version, parameters, metrics, file_sha256, external_path, created_at, created_by)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
                params![
                    id,
                    model.kind,
                    version,
                    sql::to_json("model.parameters", &model.parameters)?,
                    sql::to_json("model.metrics", &model.metrics)?,
                    file_sha256,
                    external_path,
                    self.now,
                    self.actor
                ],
            )
            .map_err(self.sqlite_error("insert model"))?;
        self.audit_insert("models", &id.to_string(), model)?;
        Ok((id, version))
    }

    /// The row of the landmark model file the booth fits with (chosen on the Settings
    /// screen), registered as the next `landmarks_ert` version on first use: the provenance
    /// of the automatic landmarks a capture stores, so it is part of capturing
    /// ([`Action::Capture`]); registering trained models stays [`Action::ManageModels`].
    pub fn landmark_model_in_use(
        &mut self,
        path: &std::path::Path,
        parameters: serde_json::Map<String, serde_json::Value>,
    ) -> Result<RowId, StoreError> {
        self.authorize(Action::Capture)?;
        let file = ModelFile::External(path.to_path_buf());
        let latest: Option<(RowId, Option<String>)> = sql::optional(self.tx.query_row(
            "SELECT id, external_path FROM models WHERE kind = 'landmarks_ert'
             ORDER BY version DESC LIMIT 1",
            [],
            |row| Ok((row.get(0)?, row.get(1)?)),
        ))
        .map_err(self.sqlite_error("read landmark model"))?;
        if let Some((id, Some(existing))) = latest {
            if std::path::Path::new(&existing) == path {
                return Ok(id);
            }
        }
        let (id, _) = self.insert_model(&NewModel {
            kind: LANDMARK_MODEL_KIND.into(),
            parameters,
            metrics: serde_json::Map::new(),
            file,
        })?;
        Ok(id)
    }

    pub fn add_prediction(&mut self, prediction: &NewPrediction) -> Result<RowId, StoreError> {
        self.authorize(Action::Predict)?;
        if let Some(score) = prediction.score {
            if !score.is_finite() {
                return Err(StoreError::Invalid {
                    field: "prediction.score".into(),
                    reason: format!("{score} is not finite"),
                });
            }
        }
        if prediction.predicted_label == Some(GroundTruthLabel::Unlabeled) {
            return Err(StoreError::Invalid {
                field: "prediction.predicted_label".into(),
                reason: "a prediction is easy, intermediate or difficult; leave it empty instead of unlabeled".into(),
            });
        }
        self.require_consultation(prediction.consultation_id)?;
        if get_model(&self.tx, prediction.model_id)
            .map_err(self.sqlite_error("read model"))?
            .is_none()
        {
            return Err(StoreError::NotFound {
                entity: "model",
                id: prediction.model_id.to_string(),
            });
        }
        for capture_id in &prediction.input_captures {
            let capture = get_capture(&self.tx, *capture_id)
                .map_err(self.sqlite_error("read capture"))?
                .ok_or_else(|| StoreError::NotFound {
                    entity: "capture",
                    id: capture_id.to_string(),
                })?;
            if capture.capture.consultation_id != prediction.consultation_id {
                return Err(StoreError::Invalid {
                    field: "prediction.input_captures".into(),
                    reason: format!("capture {capture_id} belongs to another consultation"),
                });
            }
        }
        let id = RowId::new();
        self.tx
            .execute(
                "INSERT INTO predictions (id, consultation_id, model_id, predicted_label, score, outputs, input_captures,
                    created_at, created_by)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
                params![
                    id,
                    prediction.consultation_id,
                    prediction.model_id,
                    sql::opt_enum_text(&prediction.predicted_label),
                    prediction.score,
                    sql::to_json("prediction.outputs", &prediction.outputs)?,
                    sql::to_json("prediction.input_captures", &prediction.input_captures)?,
                    self.now,
                    self.actor
                ],
            )
            .map_err(self.sqlite_error("insert prediction"))?;
        self.audit_insert("predictions", &id.to_string(), prediction)?;
        Ok(id)
    }
}

impl Store {
    pub fn register_model(
        &mut self,
        actor: &str,
        model: &NewModel,
    ) -> Result<(RowId, u32), StoreError> {
        self.write(actor, |writer| writer.register_model(model))
    }

    pub fn model(&self, id: RowId) -> Result<Option<ModelRecord>, StoreError> {
        self.authorize(Action::ReadModels)?;
        get_model(&self.conn, id)
            .map_err(|source| StoreError::sqlite(&self.path, "read model", source))
    }

    /// The highest version of a kind, if any is registered.
    pub fn latest_model(&self, kind: &str) -> Result<Option<ModelRecord>, StoreError> {
        self.authorize(Action::ReadModels)?;
        sql::optional(self.conn.query_row(
            &format!("{SELECT_MODEL} WHERE kind = ?1 ORDER BY version DESC LIMIT 1"),
            params![kind],
            read_model,
        ))
        .map_err(|source| StoreError::sqlite(&self.path, "read model", source))
    }

    /// Every model, by kind then version.
    pub fn list_models(&self) -> Result<Vec<ModelRecord>, StoreError> {
        self.authorize(Action::ReadModels)?;
        let read = |source| StoreError::sqlite(&self.path, "list models", source);
        let mut statement = self
            .conn
            .prepare(&format!("{SELECT_MODEL} ORDER BY kind, version"))
            .map_err(read)?;
        let rows = statement.query_map([], read_model).map_err(read)?;
        rows.collect::<rusqlite::Result<Vec<_>>>().map_err(read)
    }

    pub fn add_prediction(
        &mut self,
        actor: &str,
        prediction: &NewPrediction,
    ) -> Result<RowId, StoreError> {
        self.write(actor, |writer| writer.add_prediction(prediction))
    }

    /// A consultation's predictions, oldest first.
    pub fn predictions_of(
        &self,
        consultation_id: RowId,
    ) -> Result<Vec<PredictionRecord>, StoreError> {
        self.authorize(Action::ReadPredictions)?;
        let read = |source| StoreError::sqlite(&self.path, "list predictions", source);
        let mut statement = self
            .conn
            .prepare(
                "SELECT id, consultation_id, model_id, predicted_label, score, outputs, input_captures, created_at, created_by
                 FROM predictions WHERE consultation_id = ?1 ORDER BY rowid",
            )
            .map_err(read)?;
        let rows = statement
            .query_map(params![consultation_id], |row| {
                Ok(PredictionRecord {
                    id: row.get(0)?,
                    prediction: NewPrediction {
                        consultation_id: row.get(1)?,
                        model_id: row.get(2)?,
                        predicted_label: sql::opt_enum_column(
                            row,
                            3,
                            "predictions.predicted_label",
                        )?,
                        score: row.get(4)?,
                        outputs: sql::json_column(row, 5, "predictions.outputs")?,
                        input_captures: sql::json_column(row, 6, "predictions.input_captures")?,
                    },
                    created_at: row.get(7)?,
                    created_by: row.get(8)?,
                })
            })
            .map_err(read)?;
        rows.collect::<rusqlite::Result<Vec<_>>>().map_err(read)
    }
}

const SELECT_MODEL: &str =
    "SELECT id, kind, version, parameters, metrics, file_sha256, external_path, created_at, created_by FROM models";

pub(crate) fn get_model(conn: &Connection, id: RowId) -> rusqlite::Result<Option<ModelRecord>> {
    sql::optional(conn.query_row(
        &format!("{SELECT_MODEL} WHERE id = ?1"),
        params![id],
        read_model,
    ))
}

fn read_model(row: &rusqlite::Row<'_>) -> rusqlite::Result<ModelRecord> {
    let file_sha256: Option<MediaHash> = row.get(5)?;
    let external_path: Option<String> = row.get(6)?;
    let file = match (file_sha256, external_path) {
        (Some(hash), _) => ModelFile::Media(hash),
        (None, Some(path)) => ModelFile::External(PathBuf::from(path)),
        (None, None) => ModelFile::None,
    };
    Ok(ModelRecord {
        id: row.get(0)?,
        version: row.get(2)?,
        model: NewModel {
            kind: row.get(1)?,
            parameters: sql::json_column(row, 3, "models.parameters")?,
            metrics: sql::json_column(row, 4, "models.metrics")?,
            file,
        },
        created_at: row.get(7)?,
        created_by: row.get(8)?,
    })
}
