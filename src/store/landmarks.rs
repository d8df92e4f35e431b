//! Landmark sets on captures and their reviews.
//!
//! Several sets may exist for one capture and scheme: the automatic fit of each model version,
//! and the manual annotations or corrections of each annotator (thesis section 1.4.1 notes
//! that annotations vary between annotators and are best collected from several people and
//! fused). A correction names the set it supersedes; nothing is overwritten, so training sets
//! can be rebuilt exactly and inter-annotator agreement measured later.

use rusqlite::{params, Connection};
use serde::{Deserialize, Serialize};

use super::captures::{check_identifier, get_capture};
use super::ids::RowId;
use super::roles::Action;
use super::sql;
use super::{Store, StoreError, Writer};

/// Most points accepted in one set (dense 3D schemes stay far below this); bounds the memory
/// an imported file can make the store allocate.
pub const MAX_LANDMARK_POINTS: usize = 10_000;

/// Whether a landmark could be seen when it was placed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Visibility {
    Visible,
    /// Hidden (by hair, a hand, the head's own pose) but its position was estimated.
    Occluded,
    /// Outside the image or not placed; the coordinates carry no information.
    Absent,
}

/// One landmark in image pixel coordinates (origin top left, x right, y down).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LandmarkPoint {
    pub x: f64,
    pub y: f64,
    pub visibility: Visibility,
}

/// Who or what placed the landmarks.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum LandmarkSource {
    /// Fitted by a registered model.
    Auto { model_id: RowId },
    /// Placed or corrected by a person.
    Manual { annotator: String },
}

/// A landmark set to store.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NewLandmarkSet {
    pub capture_id: RowId,
    /// Markup scheme, e.g. `multipie68` (thesis Figure 1.5).
    pub scheme: String,
    pub source: LandmarkSource,
    /// The set this one corrects, on the same capture and scheme.
    pub supersedes: Option<RowId>,
    pub points: Vec<LandmarkPoint>,
}

/// A stored landmark set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LandmarkSetRecord {
    pub id: RowId,
    pub set: NewLandmarkSet,
    pub created_at: String,
}

/// A reviewer's verdict on a landmark set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReviewVerdict {
    Accepted,
    Rejected,
}

/// A stored review.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LandmarkReview {
    pub id: RowId,
    pub landmark_set_id: RowId,
    pub reviewer: String,
    pub verdict: ReviewVerdict,
    pub comment: Option<String>,
    pub reviewed_at: String,
}

impl NewLandmarkSet {
    /// Parses a set from JSON (annotation tools, imports). Every problem names its field as a
    /// path (`landmark_set.points[12].visibility`), which plain serde errors do not do for type
    /// mismatches; unknown fields are rejected so a typo cannot silently drop data.
    pub fn from_json(text: &str) -> Result<Self, StoreError> {
        let value: serde_json::Value = serde_json::from_str(text)
            .map_err(|error| invalid("landmark_set", format!("not valid JSON: {error}")))?;
        let object = as_object(
            &value,
            "landmark_set",
            &["capture_id", "scheme", "source", "supersedes", "points"],
        )?;
        let points = match object.get("points") {
            Some(serde_json::Value::Array(points)) => points,
            Some(_) => return Err(invalid("landmark_set.points", "must be an array of points")),
            None => return Err(invalid("landmark_set.points", "is missing")),
        };
        if points.len() > MAX_LANDMARK_POINTS {
            return Err(invalid(
                "landmark_set.points",
                format!(
                    "has {} points, more than {MAX_LANDMARK_POINTS}",
                    points.len()
                ),
            ));
        }
        let points = points
            .iter()
            .enumerate()
            .map(|(index, point)| {
                let path = format!("landmark_set.points[{index}]");
                let point = as_object(point, &path, &["x", "y", "visibility"])?;
                Ok(LandmarkPoint {
                    x: required(point, &path, "x")?,
                    y: required(point, &path, "y")?,
                    visibility: required(point, &path, "visibility")?,
                })
            })
            .collect::<Result<Vec<_>, StoreError>>()?;
        let set = NewLandmarkSet {
            capture_id: required(object, "landmark_set", "capture_id")?,
            scheme: required(object, "landmark_set", "scheme")?,
            source: required(object, "landmark_set", "source")?,
            supersedes: optional(object, "landmark_set", "supersedes")?,
            points,
        };
        set.validate()?;
        Ok(set)
    }

    fn validate(&self) -> Result<(), StoreError> {
        check_identifier("landmark_set.scheme", &self.scheme)?;
        if self.points.is_empty() || self.points.len() > MAX_LANDMARK_POINTS {
            return Err(StoreError::Invalid {
                field: "landmark_set.points".into(),
                reason: format!(
                    "has {} points, expected 1–{MAX_LANDMARK_POINTS}",
                    self.points.len()
                ),
            });
        }
        for (index, point) in self.points.iter().enumerate() {
            if !point.x.is_finite() || !point.y.is_finite() {
                return Err(StoreError::Invalid {
                    field: format!("landmark_set.points[{index}]"),
                    reason: format!("coordinates ({}, {}) must be finite", point.x, point.y),
                });
            }
        }
        if let LandmarkSource::Manual { annotator } = &self.source {
            if annotator.trim().is_empty() {
                return Err(StoreError::Invalid {
                    field: "landmark_set.annotator".into(),
                    reason: "must name the annotator".into(),
                });
            }
        }
        Ok(())
    }
}

impl Writer<'_> {
    pub fn add_landmark_set(&mut self, set: &NewLandmarkSet) -> Result<RowId, StoreError> {
        // A model's fit is part of the booth's capture; a person's set is annotation.
        self.authorize(match set.source {
            LandmarkSource::Auto { .. } => Action::Capture,
            LandmarkSource::Manual { .. } => Action::Annotate,
        })?;
        self.insert_landmark_set(set)
    }

    /// [`Writer::add_landmark_set`] after its role check (the annotation queue's saves and
    /// adjudications authorise their own actions).
    pub(super) fn insert_landmark_set(
        &mut self,
        set: &NewLandmarkSet,
    ) -> Result<RowId, StoreError> {
        set.validate()?;
        if get_capture(&self.tx, set.capture_id)
            .map_err(self.sqlite_error("read capture"))?
            .is_none()
        {
            return Err(StoreError::NotFound {
                entity: "capture",
                id: set.capture_id.to_string(),
            });
        }
        if let Some(previous) = set.supersedes {
            let previous_set = get_landmark_set(&self.tx, previous)
                .map_err(self.sqlite_error("read landmark set"))?
                .ok_or_else(|| StoreError::NotFound {
                    entity: "landmark set",
                    id: previous.to_string(),
                })?;
            if previous_set.set.capture_id != set.capture_id
                || previous_set.set.scheme != set.scheme
            {
                return Err(StoreError::Invalid {
                    field: "landmark_set.supersedes".into(),
                    reason: format!("set {previous} is on another capture or scheme"),
                });
            }
        }
        let (source, model_id, annotator) = match &set.source {
            LandmarkSource::Auto { model_id } => {
                if super::models::get_model(&self.tx, *model_id)
                    .map_err(self.sqlite_error("read model"))?
                    .is_none()
                {
                    return Err(StoreError::NotFound {
                        entity: "model",
                        id: model_id.to_string(),
                    });
                }
                ("auto", Some(*model_id), None)
            }
            LandmarkSource::Manual { annotator } => ("manual", None, Some(annotator.trim())),
        };
        let id = RowId::new();
        self.tx
            .execute(
                "INSERT INTO landmark_sets (id, capture_id, scheme, source, model_id, annotator, supersedes, created_at,
                    point_count, points)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
                params![
                    id,
                    set.capture_id,
                    set.scheme,
                    source,
                    model_id,
                    annotator,
                    set.supersedes,
                    self.now,
                    set.points.len() as i64,
                    sql::to_json("landmark_set.points", &set.points)?
                ],
            )
            .map_err(self.sqlite_error("insert landmark set"))?;
        // The points are derived from the face: the log records the set, not its points.
        self.audit_insert(
            "landmark_sets",
            &id.to_string(),
            &serde_json::json!({
                "capture_id": set.capture_id,
                "scheme": set.scheme,
                "source": set.source,
                "supersedes": set.supersedes,
                "point_count": set.points.len(),
            }),
        )?;
        Ok(id)
    }

    /// Records the acting user's verdict on a landmark set.
    pub fn review_landmark_set(
        &mut self,
        set_id: RowId,
        verdict: ReviewVerdict,
        comment: Option<&str>,
    ) -> Result<RowId, StoreError> {
        self.authorize(Action::Annotate)?;
        if get_landmark_set(&self.tx, set_id)
            .map_err(self.sqlite_error("read landmark set"))?
            .is_none()
        {
            return Err(StoreError::NotFound {
                entity: "landmark set",
                id: set_id.to_string(),
            });
        }
        let id = RowId::new();
        let review = LandmarkReview {
            id,
            landmark_set_id: set_id,
            reviewer: self.actor.clone(),
            verdict,
            comment: comment.map(str::to_owned),
            reviewed_at: self.now.clone(),
        };
        self.tx
            .execute(
                "INSERT INTO landmark_reviews (id, landmark_set_id, reviewer, verdict, comment, reviewed_at)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
                params![id, set_id, review.reviewer, sql::enum_text(&verdict), review.comment, review.reviewed_at],
            )
            .map_err(self.sqlite_error("insert landmark review"))?;
        self.audit_insert("landmark_reviews", &id.to_string(), &review)?;
        Ok(id)
    }
}

impl Store {
    pub fn add_landmark_set(
        &mut self,
        actor: &str,
        set: &NewLandmarkSet,
    ) -> Result<RowId, StoreError> {
        self.write(actor, |writer| writer.add_landmark_set(set))
    }

    pub fn landmark_set(&self, id: RowId) -> Result<Option<LandmarkSetRecord>, StoreError> {
        self.authorize(Action::ReadLandmarks)?;
        let read = |source| StoreError::sqlite(&self.path, "read landmark set", source);
        let set = get_landmark_set(&self.conn, id).map_err(read)?;
        let hidden = match &set {
            Some(set) => {
                super::annotation::hidden_sets(&self.session, &self.conn, Some(set.set.capture_id))
                    .map_err(read)?
            }
            None => Default::default(),
        };
        Ok(set.filter(|set| !hidden.contains(&set.id)))
    }

    /// Every set on a capture, oldest first, including superseded ones.
    pub fn landmark_sets_of(
        &self,
        capture_id: RowId,
    ) -> Result<Vec<LandmarkSetRecord>, StoreError> {
        self.authorize(Action::ReadLandmarks)?;
        self.query_sets("WHERE capture_id = ?1 ORDER BY rowid", capture_id)
    }

    /// The sets on a capture that no later set supersedes (one per annotator or model chain).
    pub fn current_landmark_sets(
        &self,
        capture_id: RowId,
    ) -> Result<Vec<LandmarkSetRecord>, StoreError> {
        self.authorize(Action::ReadLandmarks)?;
        self.query_sets(
            "WHERE capture_id = ?1 AND NOT EXISTS (SELECT 1 FROM landmark_sets n WHERE n.supersedes = landmark_sets.id)
             ORDER BY rowid",
            capture_id,
        )
    }

    pub fn reviews_of(&self, set_id: RowId) -> Result<Vec<LandmarkReview>, StoreError> {
        self.authorize(Action::ReadLandmarks)?;
        let read = |source| StoreError::sqlite(&self.path, "read landmark reviews", source);
        let mut statement = self
            .conn
            .prepare(
                "SELECT id, landmark_set_id, reviewer, verdict, comment, reviewed_at FROM landmark_reviews
                 WHERE landmark_set_id = ?1 ORDER BY rowid",
            )
            .map_err(read)?;
        let rows = statement
            .query_map(params![set_id], |row| {
                Ok(LandmarkReview {
                    id: row.get(0)?,
                    landmark_set_id: row.get(1)?,
                    reviewer: row.get(2)?,
                    verdict: sql::enum_column(row, 3, "landmark_reviews.verdict")?,
                    comment: row.get(4)?,
                    reviewed_at: row.get(5)?,
                })
            })
            .map_err(read)?;
        rows.collect::<rusqlite::Result<Vec<_>>>().map_err(read)
    }

    fn query_sets(
        &self,
        clause: &str,
        capture_id: RowId,
    ) -> Result<Vec<LandmarkSetRecord>, StoreError> {
        let read = |source| StoreError::sqlite(&self.path, "read landmark sets", source);
        let mut statement = self
            .conn
            .prepare(&format!("{SELECT_SET} {clause}"))
            .map_err(read)?;
        let rows = statement
            .query_map(params![capture_id], read_set)
            .map_err(read)?;
        let sets = rows.collect::<rusqlite::Result<Vec<_>>>().map_err(read)?;
        // Blind double annotation: an annotator never reads another's set on a double item.
        let hidden = super::annotation::hidden_sets(&self.session, &self.conn, Some(capture_id))
            .map_err(read)?;
        Ok(sets
            .into_iter()
            .filter(|set| !hidden.contains(&set.id))
            .collect())
    }
}

fn invalid(field: &str, reason: impl Into<String>) -> StoreError {
    StoreError::Invalid {
        field: field.to_owned(),
        reason: reason.into(),
    }
}

/// The object at `path`, refusing keys outside `known`.
fn as_object<'a>(
    value: &'a serde_json::Value,
    path: &str,
    known: &[&str],
) -> Result<&'a serde_json::Map<String, serde_json::Value>, StoreError> {
    let object = value
        .as_object()
        .ok_or_else(|| invalid(path, "must be a JSON object"))?;
    if let Some(unknown) = object.keys().find(|key| !known.contains(&key.as_str())) {
        return Err(invalid(
            &format!("{path}.{unknown}"),
            format!("unknown field; expected one of {}", known.join(", ")),
        ));
    }
    Ok(object)
}

fn optional<T: serde::de::DeserializeOwned>(
    object: &serde_json::Map<String, serde_json::Value>,
    path: &str,
    name: &str,
) -> Result<Option<T>, StoreError> {
    match object.get(name) {
        None | Some(serde_json::Value::Null) => Ok(None),
        Some(value) => T::deserialize(value)
            .map(Some)
            .map_err(|error| invalid(&format!("{path}.{name}"), error.to_string())),
    }
}

fn required<T: serde::de::DeserializeOwned>(
    object: &serde_json::Map<String, serde_json::Value>,
    path: &str,
    name: &str,
) -> Result<T, StoreError> {
    optional(object, path, name)?.ok_or_else(|| invalid(&format!("{path}.{name}"), "is missing"))
}

const SELECT_SET: &str =
    "SELECT id, capture_id, scheme, source, model_id, annotator, supersedes, created_at, points FROM landmark_sets";

pub(super) fn get_landmark_set(
    conn: &Connection,
    id: RowId,
) -> rusqlite::Result<Option<LandmarkSetRecord>> {
    sql::optional(conn.query_row(
        &format!("{SELECT_SET} WHERE id = ?1"),
        params![id],
        read_set,
    ))
}

fn read_set(row: &rusqlite::Row<'_>) -> rusqlite::Result<LandmarkSetRecord> {
    let source: String = row.get(3)?;
    let model_id: Option<RowId> = row.get(4)?;
    let annotator: Option<String> = row.get(5)?;
    let source = match (source.as_str(), model_id, annotator) {
        ("auto", Some(model_id), _) => LandmarkSource::Auto { model_id },
        ("manual", _, Some(annotator)) => LandmarkSource::Manual { annotator },
        (other, _, _) => {
            return Err(rusqlite::Error::FromSqlConversionFailure(
                3,
                rusqlite::types::Type::Text,
                format!("landmark_sets.source {other:?} without its model or annotator").into(),
            ))
        }
    };
    Ok(LandmarkSetRecord {
        id: row.get(0)?,
        set: NewLandmarkSet {
            capture_id: row.get(1)?,
            scheme: row.get(2)?,
            source,
            supersedes: row.get(6)?,
            points: sql::json_column(row, 8, "landmark_sets.points")?,
        },
        created_at: row.get(7)?,
    })
}
