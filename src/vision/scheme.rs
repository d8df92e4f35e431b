//! Landmark schemes: which points a face model places, what they are called, how they are drawn,
//! which ones are left/right mirror images of each other and which distances the booth measures
//! between them.
//!
//! Schemes are data (`ui-assets/schemes/*.json`, documented point by point in
//! `docs/landmark-schemes.md`), so that annotators, the trainer and the UI share one definition:
//! - `ibug68`: the 68-point Multi-PIE markup (thesis 1.3, figure 1.5) that dlib's
//!   `shape_predictor_68_face_landmarks.dat` predicts;
//! - `booth_frontal99`: the booth's frontal template of thesis figure 4.3a–c (the 68 points, a
//!   denser inner-mouth contour for the mouth-open and tongue-out poses, and the neck contours);
//! - `booth_profile52`: the profile template of thesis figure 4.3d.
//!
//! The measurements each scheme declares are the features of thesis 4.3.2. Models for the booth
//! schemes are trained later from annotations; [`model_availability`] tells the UI whether a model
//! exists for a scheme so that it can say so instead of guessing.

use std::collections::{HashMap, HashSet};
use std::fmt;
use std::path::{Path, PathBuf};

use nalgebra::Point2;
use serde::Deserialize;

/// The `format` tag every scheme file carries, so that a wrong JSON file is recognised as such.
pub const SCHEME_FORMAT: &str = "airway-booth-landmark-scheme";
/// The scheme file version this loader reads.
pub const SCHEME_VERSION: u32 = 1;
/// Upper bound on a scheme file's size: the largest built-in scheme is about 22 kB, so anything
/// beyond this is not a scheme and is rejected before it is read into memory.
pub const MAX_SCHEME_FILE_BYTES: u64 = 4 * 1024 * 1024;
/// Upper bound on the number of points in a scheme (the largest face markups in use have a few
/// hundred points); keeps validation and drawing bounded on hostile files.
pub const MAX_POINTS: usize = 1024;

/// Why a scheme could not be loaded. Every variant names the file (or the built-in scheme).
#[derive(Debug, thiserror::Error)]
pub enum SchemeError {
    #[error("cannot read landmark scheme {file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("landmark scheme {file} is {size} bytes; a scheme file may not exceed {max} bytes")]
    TooLarge { file: String, size: u64, max: u64 },
    #[error("landmark scheme {file} is not a valid scheme document: {source}")]
    Json {
        file: String,
        #[source]
        source: serde_json::Error,
    },
    #[error("landmark scheme {file}, field `{field}`: {problem}")]
    Invalid {
        file: String,
        field: String,
        problem: String,
    },
}

/// Why a shape and a scheme do not fit together.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ShapeError {
    #[error("scheme `{scheme}` has {expected} points but the shape has {actual}")]
    PointCount {
        scheme: String,
        expected: usize,
        actual: usize,
    },
    #[error(
        "scheme `{scheme}` declares no left/right mirror pairs, so its shapes cannot be mirrored"
    )]
    NotMirrorable { scheme: String },
}

/// Which camera the scheme is meant for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum View {
    Frontal,
    Profile,
}

/// How a measurement reduces its two points to a length: the thesis measures some features as
/// vertical distances on the frontal image (4.3.2, "the vertical distance between the upper lip
/// and the nose"), others as plain distances.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum MeasurementKind {
    Euclidean,
    Horizontal,
    Vertical,
}

/// The model that predicts a scheme without any training on booth data (only `ibug68` has one:
/// dlib's 68-point shape predictor from Debian's `libdlib-data`).
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DefaultModel {
    /// Model file format, e.g. `dlib-shape-predictor`.
    pub format: String,
    /// Where the distribution installs the model.
    pub path: PathBuf,
    /// Command that installs it, shown to the user when the file is missing.
    pub install_hint: String,
}

/// One landmark of a scheme.
#[derive(Debug, Clone, PartialEq)]
pub struct SchemePoint {
    /// Stable identifier used in annotations and measurements, e.g. `right_eye_0`.
    pub id: String,
    /// Anatomical description for annotators.
    pub name: String,
    /// Drawing/colouring group, e.g. `jaw`, `left_eye`, `right_neck`.
    pub group: String,
    /// Position on the scheme's generic template (units in [`Scheme::template_units`]): where
    /// the annotation tool places the point before the annotator moves it.
    pub template: Point2<f64>,
    /// Position on the generic 3D head (millimetres), for schemes used in head-pose estimation.
    pub model_mm: Option<[f64; 3]>,
}

/// A named distance between two points (thesis 4.3.2).
#[derive(Debug, Clone, PartialEq)]
pub struct Measurement {
    pub id: String,
    pub name: String,
    pub from: usize,
    pub to: usize,
    pub kind: MeasurementKind,
    /// Where the thesis defines it.
    pub reference: String,
}

impl Measurement {
    /// The measurement on `shape` (same units as the shape). The shape must belong to the scheme
    /// the measurement came from; [`Scheme::check_shape`] verifies that.
    pub fn evaluate(&self, shape: &[Point2<f64>]) -> Option<f64> {
        let a = shape.get(self.from)?;
        let b = shape.get(self.to)?;
        Some(match self.kind {
            MeasurementKind::Euclidean => (b - a).norm(),
            MeasurementKind::Horizontal => (b.x - a.x).abs(),
            MeasurementKind::Vertical => (b.y - a.y).abs(),
        })
    }
}

/// A named closed polygon of points whose area is a feature (the mouth opening, thesis 4.3.2,
/// figure 4.3b surface 3).
#[derive(Debug, Clone, PartialEq)]
pub struct Region {
    pub id: String,
    pub name: String,
    pub points: Vec<usize>,
    pub reference: String,
}

impl Region {
    /// Area enclosed by the region's polygon on `shape` (shoelace formula; square units of the
    /// shape), or `None` if the shape lacks one of its points.
    pub fn area(&self, shape: &[Point2<f64>]) -> Option<f64> {
        let mut twice_area = 0.0;
        for (k, &i) in self.points.iter().enumerate() {
            let j = self.points[(k + 1) % self.points.len()];
            let (a, b) = (shape.get(i)?, shape.get(j)?);
            twice_area += a.x * b.y - b.x * a.y;
        }
        Some(twice_area.abs() / 2.0)
    }
}

/// A validated landmark scheme: ids are unique, every reference resolves to a point index, and
/// the mirror map is an involution.
#[derive(Debug, Clone, PartialEq)]
pub struct Scheme {
    pub id: String,
    pub name: String,
    pub view: View,
    pub description: String,
    pub template_units: String,
    pub model_source: Option<String>,
    pub default_model: Option<DefaultModel>,
    points: Vec<SchemePoint>,
    mirror: Option<Vec<usize>>,
    connections: Vec<(usize, usize)>,
    measurements: Vec<Measurement>,
    regions: Vec<Region>,
}

/// The schemes shipped in `ui-assets/schemes/`, embedded in the binary so that no asset path has
/// to be configured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum BuiltinScheme {
    Ibug68,
    BoothFrontal99,
    BoothProfile52,
}

impl BuiltinScheme {
    pub const ALL: [BuiltinScheme; 3] = [
        BuiltinScheme::Ibug68,
        BuiltinScheme::BoothFrontal99,
        BuiltinScheme::BoothProfile52,
    ];

    /// File name under `ui-assets/schemes/`.
    pub fn file_name(self) -> &'static str {
        match self {
            BuiltinScheme::Ibug68 => "ibug68.json",
            BuiltinScheme::BoothFrontal99 => "booth_frontal99.json",
            BuiltinScheme::BoothProfile52 => "booth_profile52.json",
        }
    }

    fn json(self) -> &'static str {
        match self {
            BuiltinScheme::Ibug68 => include_str!("../../ui-assets/schemes/ibug68.json"),
            BuiltinScheme::BoothFrontal99 => {
                include_str!("../../ui-assets/schemes/booth_frontal99.json")
            }
            BuiltinScheme::BoothProfile52 => {
                include_str!("../../ui-assets/schemes/booth_profile52.json")
            }
        }
    }

    /// Parses and validates the embedded scheme.
    pub fn load(self) -> Result<Scheme, SchemeError> {
        Scheme::from_json_str(
            self.json(),
            &format!("ui-assets/schemes/{}", self.file_name()),
        )
    }
}

impl Scheme {
    /// Reads and validates a scheme file.
    pub fn load(path: &Path) -> Result<Scheme, SchemeError> {
        let file = path.display().to_string();
        let io_error = |source| SchemeError::Io {
            file: file.clone(),
            source,
        };
        let size = std::fs::metadata(path).map_err(io_error)?.len();
        if size > MAX_SCHEME_FILE_BYTES {
            return Err(SchemeError::TooLarge {
                file,
                size,
                max: MAX_SCHEME_FILE_BYTES,
            });
        }
        let text = std::fs::read_to_string(path).map_err(io_error)?;
        Scheme::from_json_str(&text, &file)
    }

    /// Parses and validates a scheme document; `origin` names it in errors.
    pub fn from_json_str(text: &str, origin: &str) -> Result<Scheme, SchemeError> {
        if text.len() as u64 > MAX_SCHEME_FILE_BYTES {
            return Err(SchemeError::TooLarge {
                file: origin.to_owned(),
                size: text.len() as u64,
                max: MAX_SCHEME_FILE_BYTES,
            });
        }
        let raw: RawScheme = serde_json::from_str(text).map_err(|source| SchemeError::Json {
            file: origin.to_owned(),
            source,
        })?;
        raw.validate(origin)
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    pub fn points(&self) -> &[SchemePoint] {
        &self.points
    }

    /// Index of the point with this id.
    pub fn index_of(&self, id: &str) -> Option<usize> {
        self.points.iter().position(|p| p.id == id)
    }

    /// Drawing segments as index pairs.
    pub fn connections(&self) -> &[(usize, usize)] {
        &self.connections
    }

    /// Index of the point's left/right counterpart (itself for midline points), or `None` if
    /// the scheme has no mirror pairs (the profile scheme) or `index` is out of range.
    pub fn mirror_of(&self, index: usize) -> Option<usize> {
        self.mirror.as_ref()?.get(index).copied()
    }

    pub fn is_mirrorable(&self) -> bool {
        self.mirror.is_some()
    }

    pub fn measurements(&self) -> &[Measurement] {
        &self.measurements
    }

    pub fn measurement(&self, id: &str) -> Option<&Measurement> {
        self.measurements.iter().find(|m| m.id == id)
    }

    pub fn regions(&self) -> &[Region] {
        &self.regions
    }

    pub fn region(&self, id: &str) -> Option<&Region> {
        self.regions.iter().find(|r| r.id == id)
    }

    /// The template positions as a shape.
    pub fn template_shape(&self) -> Vec<Point2<f64>> {
        self.points.iter().map(|p| p.template).collect()
    }

    /// Checks that `shape` has one point per scheme point.
    pub fn check_shape(&self, shape: &[Point2<f64>]) -> Result<(), ShapeError> {
        if shape.len() == self.points.len() {
            Ok(())
        } else {
            Err(ShapeError::PointCount {
                scheme: self.id.clone(),
                expected: self.points.len(),
                actual: shape.len(),
            })
        }
    }

    /// The shape of the horizontally mirrored image: every point is reflected about the
    /// vertical line `x = axis_x` and moved to its counterpart's index, so that a right eye
    /// corner stays labelled as a right eye corner. For an image of width `w` whose pixel
    /// centres are at integer coordinates (dlib's convention), `axis_x = (w - 1) / 2`. Used to
    /// double training data with flipped images (as thesis 4.3.1 does for the detector).
    pub fn mirror_shape(
        &self,
        shape: &[Point2<f64>],
        axis_x: f64,
    ) -> Result<Vec<Point2<f64>>, ShapeError> {
        self.check_shape(shape)?;
        let mirror = self
            .mirror
            .as_ref()
            .ok_or_else(|| ShapeError::NotMirrorable {
                scheme: self.id.clone(),
            })?;
        let reflected = reflect_points(shape, axis_x);
        Ok(mirror.iter().map(|&source| reflected[source]).collect())
    }
}

/// Reflects points about the vertical line `x = axis_x` without relabelling them. A profile
/// shape fitted on the mirrored image of the patient's other side (the profile template looks
/// to the image's left) is brought back to the original image this way: the points keep their
/// anatomical meaning, only their coordinates flip.
pub fn reflect_points(shape: &[Point2<f64>], axis_x: f64) -> Vec<Point2<f64>> {
    shape
        .iter()
        .map(|p| Point2::new(2.0 * axis_x - p.x, p.y))
        .collect()
}

/// Whether a landmark model exists for a scheme, in words the UI can show as they are.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ModelAvailability {
    /// A model trained on booth annotations.
    Trained { scheme: String, path: PathBuf },
    /// The scheme's distribution-supplied model (dlib's 68-point predictor).
    Bundled { scheme: String, path: PathBuf },
    /// The scheme has a distribution-supplied model but its file is not installed.
    BundledMissing {
        scheme: String,
        path: PathBuf,
        install_hint: String,
    },
    /// No model has been trained for this scheme yet: landmarks must be placed by hand.
    NotTrained { scheme: String },
}

impl ModelAvailability {
    /// The model file to load, if there is one.
    pub fn model_path(&self) -> Option<&Path> {
        match self {
            ModelAvailability::Trained { path, .. } | ModelAvailability::Bundled { path, .. } => {
                Some(path)
            }
            ModelAvailability::BundledMissing { .. } | ModelAvailability::NotTrained { .. } => None,
        }
    }
}

impl fmt::Display for ModelAvailability {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ModelAvailability::Trained { scheme, path } => {
                write!(f, "{scheme}: trained model {}", path.display())
            }
            ModelAvailability::Bundled { scheme, path } => {
                write!(f, "{scheme}: distribution model {}", path.display())
            }
            ModelAvailability::BundledMissing {
                scheme,
                path,
                install_hint,
            } => write!(
                f,
                "{scheme}: no landmark model installed ({} is missing; install it with `{install_hint}`)",
                path.display()
            ),
            ModelAvailability::NotTrained { scheme } => write!(
                f,
                "{scheme}: no landmark model has been trained yet; place the landmarks by hand \
                 and train a model from the annotations"
            ),
        }
    }
}

/// Decides which model serves `scheme`: a model trained on booth annotations (`trained_model`,
/// as recorded by the store, used only if the file exists) takes precedence over the scheme's
/// distribution model; without either, the scheme is reported as not trained, never silently
/// served by a model of another scheme.
pub fn model_availability(scheme: &Scheme, trained_model: Option<&Path>) -> ModelAvailability {
    if let Some(path) = trained_model.filter(|p| p.is_file()) {
        return ModelAvailability::Trained {
            scheme: scheme.name.clone(),
            path: path.to_path_buf(),
        };
    }
    match &scheme.default_model {
        Some(model) if model.path.is_file() => ModelAvailability::Bundled {
            scheme: scheme.name.clone(),
            path: model.path.clone(),
        },
        Some(model) => ModelAvailability::BundledMissing {
            scheme: scheme.name.clone(),
            path: model.path.clone(),
            install_hint: model.install_hint.clone(),
        },
        None => ModelAvailability::NotTrained {
            scheme: scheme.name.clone(),
        },
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScheme {
    format: String,
    version: u32,
    id: String,
    name: String,
    view: View,
    description: String,
    template_units: String,
    default_model: Option<DefaultModel>,
    #[serde(default)]
    model_source: Option<String>,
    points: Vec<RawPoint>,
    #[serde(default)]
    measurements: Vec<RawMeasurement>,
    #[serde(default)]
    regions: Vec<RawRegion>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPoint {
    id: String,
    name: String,
    group: String,
    template: [f64; 2],
    #[serde(default)]
    model_mm: Option<[f64; 3]>,
    #[serde(default)]
    mirror: Option<String>,
    #[serde(default)]
    connects_to: Vec<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMeasurement {
    id: String,
    name: String,
    from: String,
    to: String,
    kind: MeasurementKind,
    reference: String,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRegion {
    id: String,
    name: String,
    points: Vec<String>,
    reference: String,
}

struct Validator<'a> {
    file: &'a str,
}

impl Validator<'_> {
    fn fail<T>(
        &self,
        field: impl Into<String>,
        problem: impl Into<String>,
    ) -> Result<T, SchemeError> {
        Err(SchemeError::Invalid {
            file: self.file.to_owned(),
            field: field.into(),
            problem: problem.into(),
        })
    }

    fn non_empty(&self, field: &str, value: &str) -> Result<(), SchemeError> {
        if value.trim().is_empty() {
            self.fail(field, "must not be empty")
        } else {
            Ok(())
        }
    }

    fn resolve(
        &self,
        field: &str,
        id: &str,
        index: &HashMap<&str, usize>,
    ) -> Result<usize, SchemeError> {
        match index.get(id) {
            Some(&i) => Ok(i),
            None => self.fail(
                field,
                format!("refers to `{id}`, which is not a point of this scheme"),
            ),
        }
    }
}

impl RawScheme {
    fn validate(self, file: &str) -> Result<Scheme, SchemeError> {
        let v = Validator { file };
        if self.format != SCHEME_FORMAT {
            return v.fail(
                "format",
                format!("is `{}`, expected `{SCHEME_FORMAT}`", self.format),
            );
        }
        if self.version != SCHEME_VERSION {
            return v.fail(
                "version",
                format!(
                    "is {}, this program reads version {SCHEME_VERSION}",
                    self.version
                ),
            );
        }
        v.non_empty("id", &self.id)?;
        v.non_empty("name", &self.name)?;
        if self.points.is_empty() {
            return v.fail("points", "a scheme needs at least one point");
        }
        if self.points.len() > MAX_POINTS {
            return v.fail(
                "points",
                format!(
                    "has {} points, more than the {MAX_POINTS} allowed",
                    self.points.len()
                ),
            );
        }

        let mut index: HashMap<&str, usize> = HashMap::with_capacity(self.points.len());
        for (i, p) in self.points.iter().enumerate() {
            v.non_empty(&format!("points[{i}].id"), &p.id)?;
            v.non_empty(&format!("points[{i}].name"), &p.name)?;
            v.non_empty(&format!("points[{i}].group"), &p.group)?;
            if let Some(first) = index.insert(p.id.as_str(), i) {
                return v.fail(
                    format!("points[{i}].id"),
                    format!("`{}` is already the id of points[{first}]", p.id),
                );
            }
            if !p.template.iter().all(|c| c.is_finite()) {
                return v.fail(
                    format!("points[{i}].template"),
                    "coordinates must be finite numbers",
                );
            }
            if let Some(m) = p.model_mm {
                if !m.iter().all(|c| c.is_finite()) {
                    return v.fail(
                        format!("points[{i}].model_mm"),
                        "coordinates must be finite numbers",
                    );
                }
            }
        }

        let with_model = self.points.iter().filter(|p| p.model_mm.is_some()).count();
        if with_model != 0 && with_model != self.points.len() {
            let missing = self
                .points
                .iter()
                .position(|p| p.model_mm.is_none())
                .unwrap_or(0);
            return v.fail(
                format!("points[{missing}].model_mm"),
                "either every point has a 3D model position or none has",
            );
        }

        let with_mirror = self.points.iter().filter(|p| p.mirror.is_some()).count();
        let mirror = if with_mirror == 0 {
            None
        } else {
            let mut map = Vec::with_capacity(self.points.len());
            for (i, p) in self.points.iter().enumerate() {
                let field = format!("points[{i}].mirror");
                match &p.mirror {
                    Some(m) => map.push(v.resolve(&field, m, &index)?),
                    None => {
                        return v.fail(
                            field,
                            "either every point names its mirror counterpart or none does",
                        )
                    }
                }
            }
            for (i, &m) in map.iter().enumerate() {
                if map[m] != i {
                    return v.fail(
                        format!("points[{i}].mirror"),
                        format!(
                            "`{}` names `{}` as its mirror, but `{}` names `{}`",
                            self.points[i].id,
                            self.points[m].id,
                            self.points[m].id,
                            self.points[map[m]].id
                        ),
                    );
                }
            }
            Some(map)
        };

        let mut connections = Vec::new();
        let mut seen_edges = HashSet::new();
        for (i, p) in self.points.iter().enumerate() {
            for (k, target) in p.connects_to.iter().enumerate() {
                let field = format!("points[{i}].connects_to[{k}]");
                let j = v.resolve(&field, target, &index)?;
                if j == i {
                    return v.fail(field, "a point cannot connect to itself");
                }
                if !seen_edges.insert((i.min(j), i.max(j))) {
                    return v.fail(
                        field,
                        format!("segment `{}`–`{target}` is listed twice", p.id),
                    );
                }
                connections.push((i, j));
            }
        }

        let mut measurement_ids = HashSet::new();
        let mut measurements = Vec::with_capacity(self.measurements.len());
        for (k, m) in self.measurements.into_iter().enumerate() {
            v.non_empty(&format!("measurements[{k}].id"), &m.id)?;
            v.non_empty(&format!("measurements[{k}].name"), &m.name)?;
            if !measurement_ids.insert(m.id.clone()) {
                return v.fail(
                    format!("measurements[{k}].id"),
                    format!("`{}` is declared twice", m.id),
                );
            }
            let from = v.resolve(&format!("measurements[{k}].from"), &m.from, &index)?;
            let to = v.resolve(&format!("measurements[{k}].to"), &m.to, &index)?;
            if from == to {
                return v.fail(
                    format!("measurements[{k}].to"),
                    "a measurement needs two different points",
                );
            }
            measurements.push(Measurement {
                id: m.id,
                name: m.name,
                from,
                to,
                kind: m.kind,
                reference: m.reference,
            });
        }

        let mut region_ids = HashSet::new();
        let mut regions = Vec::with_capacity(self.regions.len());
        for (k, r) in self.regions.into_iter().enumerate() {
            v.non_empty(&format!("regions[{k}].id"), &r.id)?;
            if !region_ids.insert(r.id.clone()) {
                return v.fail(
                    format!("regions[{k}].id"),
                    format!("`{}` is declared twice", r.id),
                );
            }
            if r.points.len() < 3 {
                return v.fail(
                    format!("regions[{k}].points"),
                    "a region needs at least three points",
                );
            }
            let mut members = Vec::with_capacity(r.points.len());
            for (n, id) in r.points.iter().enumerate() {
                let i = v.resolve(&format!("regions[{k}].points[{n}]"), id, &index)?;
                if members.contains(&i) {
                    return v.fail(
                        format!("regions[{k}].points[{n}]"),
                        format!("`{id}` appears twice"),
                    );
                }
                members.push(i);
            }
            regions.push(Region {
                id: r.id,
                name: r.name,
                points: members,
                reference: r.reference,
            });
        }

        let points = self
            .points
            .into_iter()
            .map(|p| SchemePoint {
                id: p.id,
                name: p.name,
                group: p.group,
                template: Point2::new(p.template[0], p.template[1]),
                model_mm: p.model_mm,
            })
            .collect();

        Ok(Scheme {
            id: self.id,
            name: self.name,
            view: self.view,
            description: self.description,
            template_units: self.template_units,
            model_source: self.model_source,
            default_model: self.default_model,
            points,
            mirror,
            connections,
            measurements,
            regions,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn minimal(points: &str) -> String {
        format!(
            r#"{{"format": "{SCHEME_FORMAT}", "version": 1, "id": "t", "name": "test", "view": "frontal",
               "description": "d", "template_units": "mm", "default_model": null, "points": [{points}]}}"#
        )
    }

    fn invalid_field(text: &str) -> (String, String) {
        match Scheme::from_json_str(text, "test.json") {
            Err(SchemeError::Invalid { file, field, .. }) => (file, field),
            other => panic!("expected a validation error, got {other:?}"),
        }
    }

    #[test]
    fn builtin_schemes_have_the_thesis_point_counts() {
        let counts: Vec<usize> = BuiltinScheme::ALL
            .iter()
            .map(|b| b.load().map(|s| s.len()))
            .collect::<Result<_, _>>()
            .unwrap();
        // Figure 1.5 (68 points) and figure 4.3 (99 frontal, 52 profile points).
        assert_eq!(counts, vec![68, 99, 52]);
    }

    #[test]
    fn duplicate_ids_are_reported_with_their_field() {
        let text = minimal(
            r#"{"id": "a", "name": "n", "group": "g", "template": [0, 0]},
               {"id": "a", "name": "n", "group": "g", "template": [1, 0]}"#,
        );
        assert_eq!(
            invalid_field(&text),
            ("test.json".into(), "points[1].id".into())
        );
    }

    #[test]
    fn dangling_connection_is_reported() {
        let text = minimal(
            r#"{"id": "a", "name": "n", "group": "g", "template": [0, 0], "connects_to": ["b"]}"#,
        );
        assert_eq!(invalid_field(&text).1, "points[0].connects_to[0]");
    }

    #[test]
    fn asymmetric_mirror_is_reported() {
        let text = minimal(
            r#"{"id": "a", "name": "n", "group": "g", "template": [0, 0], "mirror": "b"},
               {"id": "b", "name": "n", "group": "g", "template": [1, 0], "mirror": "b"}"#,
        );
        assert_eq!(invalid_field(&text).1, "points[0].mirror");
    }

    #[test]
    fn partial_mirror_map_is_reported() {
        let text = minimal(
            r#"{"id": "a", "name": "n", "group": "g", "template": [0, 0], "mirror": "a"},
               {"id": "b", "name": "n", "group": "g", "template": [1, 0]}"#,
        );
        assert_eq!(invalid_field(&text).1, "points[1].mirror");
    }

    #[test]
    fn wrong_format_tag_and_unknown_fields_are_rejected() {
        let wrong = minimal(r#"{"id": "a", "name": "n", "group": "g", "template": [0, 0]}"#)
            .replace(SCHEME_FORMAT, "something-else");
        assert_eq!(invalid_field(&wrong).1, "format");
        let unknown =
            minimal(r#"{"id": "a", "name": "n", "group": "g", "template": [0, 0], "colour": 3}"#);
        assert!(matches!(
            Scheme::from_json_str(&unknown, "test.json"),
            Err(SchemeError::Json { .. })
        ));
    }

    #[test]
    fn measurement_kinds_and_region_area() {
        let text = format!(
            r#"{{"format": "{SCHEME_FORMAT}", "version": 1, "id": "t", "name": "test", "view": "frontal",
               "description": "d", "template_units": "mm", "default_model": null,
               "points": [{{"id": "a", "name": "n", "group": "g", "template": [0, 0]}},
                          {{"id": "b", "name": "n", "group": "g", "template": [3, 0]}},
                          {{"id": "c", "name": "n", "group": "g", "template": [3, 4]}}],
               "measurements": [{{"id": "ac", "name": "n", "from": "a", "to": "c", "kind": "euclidean", "reference": "r"}},
                                {{"id": "ac_v", "name": "n", "from": "a", "to": "c", "kind": "vertical", "reference": "r"}},
                                {{"id": "ac_h", "name": "n", "from": "a", "to": "c", "kind": "horizontal", "reference": "r"}}],
               "regions": [{{"id": "abc", "name": "n", "points": ["a", "b", "c"], "reference": "r"}}]}}"#
        );
        let scheme = Scheme::from_json_str(&text, "test.json").unwrap();
        let shape = scheme.template_shape();
        let value = |id: &str| {
            scheme
                .measurement(id)
                .and_then(|m| m.evaluate(&shape))
                .unwrap()
        };
        assert!((value("ac") - 5.0).abs() < 1e-12);
        assert!((value("ac_v") - 4.0).abs() < 1e-12);
        assert!((value("ac_h") - 3.0).abs() < 1e-12);
        let area = scheme.region("abc").and_then(|r| r.area(&shape)).unwrap();
        assert!((area - 6.0).abs() < 1e-12);
    }

    #[test]
    fn booth_schemes_have_no_model_until_one_is_trained() {
        let frontal = BuiltinScheme::BoothFrontal99.load().unwrap();
        let availability = model_availability(&frontal, None);
        assert_eq!(
            availability,
            ModelAvailability::NotTrained {
                scheme: frontal.name.clone()
            }
        );
        assert!(availability.model_path().is_none());
        assert!(availability
            .to_string()
            .contains("no landmark model has been trained"));
        let missing = Path::new("/nonexistent/booth_frontal99.model");
        assert!(matches!(
            model_availability(&frontal, Some(missing)),
            ModelAvailability::NotTrained { .. }
        ));
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(300))]

        /// Damaged scheme files (bytes overwritten, truncated) are rejected or loaded, never a
        /// panic; the text stays valid UTF-8 because files are read as strings first.
        #[test]
        fn damaged_scheme_text_never_panics(
            edits in proptest::collection::vec((0usize..20_000, proptest::char::range(' ', '~')), 1..8),
            cut in 0usize..20_000,
        ) {
            let mut text: Vec<char> = include_str!("../../ui-assets/schemes/ibug68.json").chars().collect();
            for (at, c) in edits {
                let at = at % text.len();
                text[at] = c;
            }
            text.truncate(cut.max(1).min(text.len()));
            let text: String = text.into_iter().collect();
            if let Ok(scheme) = Scheme::from_json_str(&text, "fuzz.json") {
                proptest::prop_assert!(!scheme.is_empty());
                for &(a, b) in scheme.connections() {
                    proptest::prop_assert!(a < scheme.len() && b < scheme.len());
                }
            }
        }
    }

    #[test]
    fn trained_model_file_is_preferred() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("frontal.model");
        std::fs::write(&path, b"model").unwrap();
        let ibug = BuiltinScheme::Ibug68.load().unwrap();
        assert_eq!(
            model_availability(&ibug, Some(&path)).model_path(),
            Some(path.as_path())
        );
    }
}
