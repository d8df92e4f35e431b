//! A cohort for training and evaluation: one row per patient with an identifier, the ground-truth
//! difficulty label of thesis 4.3.3 (*easy*, *intermediate*, *difficult*) and numeric features,
//! read from a CSV file; and the two binary problems of thesis 4.4.2 and 4.4.3.
//!
//! File format: a header row, then one row per patient. Lines starting with `#` before or
//! between rows are comments; a comment containing `DEMO` marks the cohort as synthetic (see
//! [`crate::predict::demo`]) and everything computed from it carries that mark. Every column
//! other than the identifier and label columns is a feature and must hold a finite number in
//! every row: missing values are an error naming the row and the column, never imputed.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::forest::{FeatureMatrix, ForestError};

/// Largest cohort file read (a 10 000-patient cohort with 500 features is about 50 MB).
pub const MAX_COHORT_BYTES: u64 = 256 * 1024 * 1024;

/// The banner every output derived from synthetic data carries.
pub const DEMO_BANNER: &str = "DEMO — synthetic data, not for clinical use";

#[derive(Debug, thiserror::Error)]
pub enum CohortError {
    #[error("cannot read cohort file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("cohort file {path} is {bytes} bytes, more than the {limit}-byte limit")]
    TooLarge {
        path: String,
        bytes: u64,
        limit: u64,
    },
    #[error("cohort file {path}, line {line}: malformed CSV: {message}")]
    Csv {
        path: String,
        line: u64,
        message: String,
    },
    #[error("cohort file {path} has no column named '{column}' (columns: {available})")]
    MissingColumn {
        path: String,
        column: String,
        available: String,
    },
    #[error("cohort file {path} has two columns named '{column}'")]
    DuplicateColumn { path: String, column: String },
    #[error("cohort file {path} has no feature columns besides '{id}' and '{label}'")]
    NoFeatures {
        path: String,
        id: String,
        label: String,
    },
    #[error("cohort file {path} has no patients")]
    Empty { path: String },
    #[error("cohort file {path}, line {line}: {found} cells, the header has {expected}")]
    RowLength {
        path: String,
        line: u64,
        expected: usize,
        found: usize,
    },
    #[error("cohort file {path}, line {line}, column '{column}': '{value}' is not one of easy, intermediate, difficult")]
    BadLabel {
        path: String,
        line: u64,
        column: String,
        value: String,
    },
    #[error("cohort file {path}, line {line}, column '{column}': '{value}' is not a finite number (missing values are not imputed)")]
    BadNumber {
        path: String,
        line: u64,
        column: String,
        value: String,
    },
    #[error("cohort file {path}, line {line}: empty patient identifier in column '{column}'")]
    EmptyId {
        path: String,
        line: u64,
        column: String,
    },
    #[error("cohort file {path}, line {line}: patient '{id}' appears twice (first on line {first_line})")]
    DuplicateId {
        path: String,
        line: u64,
        id: String,
        first_line: u64,
    },
    #[error("cohort file {path}: {source}")]
    Matrix { path: String, source: ForestError },
}

/// Ground-truth difficulty class of thesis 4.3.3: *easy* IDS = 0; *intermediate* 0 < IDS ≤ 5 and
/// laryngoscopic grade below III; *difficult* IDS > 5 or grade III/IV.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DifficultyLabel {
    Easy,
    Intermediate,
    Difficult,
}

impl DifficultyLabel {
    pub const ALL: [DifficultyLabel; 3] = [Self::Easy, Self::Intermediate, Self::Difficult];

    /// Position in [`DifficultyLabel::ALL`], for per-class counts.
    pub fn index(self) -> usize {
        match self {
            Self::Easy => 0,
            Self::Intermediate => 1,
            Self::Difficult => 2,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Easy => "easy",
            Self::Intermediate => "intermediate",
            Self::Difficult => "difficult",
        }
    }

    /// Parses a label cell, case-insensitively and ignoring surrounding spaces.
    pub fn parse(cell: &str) -> Option<Self> {
        let cell = cell.trim();
        Self::ALL
            .into_iter()
            .find(|l| l.as_str().eq_ignore_ascii_case(cell))
    }
}

/// The two binary problems of the thesis' results chapter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Scenario {
    /// Thesis 4.4.2: *intermediate* patients removed, *easy* vs *difficult*.
    EasyVsDifficult,
    /// Thesis 4.4.3: every patient; *easy* and *intermediate* together vs *difficult*.
    RealWorld,
}

impl Scenario {
    pub const BOTH: [Scenario; 2] = [Self::EasyVsDifficult, Self::RealWorld];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::EasyVsDifficult => "easy_vs_difficult",
            Self::RealWorld => "real_world",
        }
    }

    /// Binary label of a patient in this scenario: `Some(true)` for difficult, `Some(false)` for
    /// the control class, `None` if the scenario leaves the patient out.
    pub fn positive(self, label: DifficultyLabel) -> Option<bool> {
        match (self, label) {
            (_, DifficultyLabel::Difficult) => Some(true),
            (_, DifficultyLabel::Easy) => Some(false),
            (Self::RealWorld, DifficultyLabel::Intermediate) => Some(false),
            (Self::EasyVsDifficult, DifficultyLabel::Intermediate) => None,
        }
    }
}

/// A labelled cohort read from a features CSV.
#[derive(Debug, Clone)]
pub struct Cohort {
    pub source: String,
    pub ids: Vec<String>,
    pub labels: Vec<DifficultyLabel>,
    pub features: FeatureMatrix,
    /// True if the file is marked as synthetic demo data.
    pub demo: bool,
}

/// The rows of one scenario and their binary labels (1 = difficult).
#[derive(Debug, Clone, PartialEq)]
pub struct BinaryProblem {
    pub scenario: Scenario,
    /// Indices into the cohort's rows.
    pub rows: Vec<usize>,
    pub labels: Vec<usize>,
}

impl BinaryProblem {
    pub fn positives(&self) -> usize {
        self.labels.iter().filter(|&&l| l == 1).count()
    }

    pub fn negatives(&self) -> usize {
        self.labels.len() - self.positives()
    }
}

impl Cohort {
    /// Reads a cohort file; `id_column` and `label_column` name the identifier and label columns.
    pub fn read(path: &Path, id_column: &str, label_column: &str) -> Result<Self, CohortError> {
        let display = path.display().to_string();
        let io = |source| CohortError::Io {
            path: display.clone(),
            source,
        };
        let bytes = std::fs::metadata(path).map_err(io)?.len();
        if bytes > MAX_COHORT_BYTES {
            return Err(CohortError::TooLarge {
                path: display,
                bytes,
                limit: MAX_COHORT_BYTES,
            });
        }
        let text = std::fs::read_to_string(path).map_err(io)?;
        Self::parse(&text, &display, id_column, label_column)
    }

    /// Parses cohort CSV text; `source` names it in errors.
    pub fn parse(
        text: &str,
        source: &str,
        id_column: &str,
        label_column: &str,
    ) -> Result<Self, CohortError> {
        let path = source.to_string();
        let demo = text
            .lines()
            .any(|l| l.trim_start().starts_with('#') && l.contains("DEMO"));
        let mut reader = csv::ReaderBuilder::new()
            .comment(Some(b'#'))
            .flexible(true)
            .from_reader(text.as_bytes());
        let csv_error = |e: csv::Error| CohortError::Csv {
            path: path.clone(),
            line: e.position().map_or(0, |p| p.line()),
            message: e.to_string(),
        };
        let header: Vec<String> = reader
            .headers()
            .map_err(csv_error)?
            .iter()
            .map(|h| h.trim().to_string())
            .collect();
        for (i, name) in header.iter().enumerate() {
            if header[..i].contains(name) {
                return Err(CohortError::DuplicateColumn {
                    path,
                    column: name.clone(),
                });
            }
        }
        let find = |column: &str| {
            header
                .iter()
                .position(|h| h == column)
                .ok_or_else(|| CohortError::MissingColumn {
                    path: path.clone(),
                    column: column.to_string(),
                    available: header.join(", "),
                })
        };
        let id_index = find(id_column)?;
        let label_index = find(label_column)?;
        let feature_indices: Vec<usize> = (0..header.len())
            .filter(|&i| i != id_index && i != label_index)
            .collect();
        if feature_indices.is_empty() {
            return Err(CohortError::NoFeatures {
                path,
                id: id_column.into(),
                label: label_column.into(),
            });
        }
        let mut ids = Vec::new();
        let mut labels = Vec::new();
        let mut columns: Vec<Vec<f64>> = vec![Vec::new(); feature_indices.len()];
        let mut first_line_of_id = std::collections::HashMap::new();
        for record in reader.records() {
            let record = record.map_err(csv_error)?;
            let line = record.position().map_or(0, |p| p.line());
            if record.len() != header.len() {
                return Err(CohortError::RowLength {
                    path,
                    line,
                    expected: header.len(),
                    found: record.len(),
                });
            }
            let id = record[id_index].trim().to_string();
            if id.is_empty() {
                return Err(CohortError::EmptyId {
                    path,
                    line,
                    column: id_column.into(),
                });
            }
            if let Some(&first_line) = first_line_of_id.get(&id) {
                return Err(CohortError::DuplicateId {
                    path,
                    line,
                    id,
                    first_line,
                });
            }
            let label = DifficultyLabel::parse(&record[label_index]).ok_or_else(|| {
                CohortError::BadLabel {
                    path: path.clone(),
                    line,
                    column: label_column.into(),
                    value: record[label_index].to_string(),
                }
            })?;
            for (column, &cell_index) in columns.iter_mut().zip(&feature_indices) {
                let cell = record[cell_index].trim();
                match cell.parse::<f64>() {
                    Ok(value) if value.is_finite() => column.push(value),
                    _ => {
                        return Err(CohortError::BadNumber {
                            path,
                            line,
                            column: header[cell_index].clone(),
                            value: cell.to_string(),
                        })
                    }
                }
            }
            first_line_of_id.insert(id.clone(), line);
            ids.push(id);
            labels.push(label);
        }
        if ids.is_empty() {
            return Err(CohortError::Empty { path });
        }
        let names = feature_indices.iter().map(|&i| header[i].clone()).collect();
        let features =
            FeatureMatrix::from_columns(names, columns).map_err(|source| CohortError::Matrix {
                path: path.clone(),
                source,
            })?;
        Ok(Self {
            source: path,
            ids,
            labels,
            features,
            demo,
        })
    }

    /// Number of patients per label, in [`DifficultyLabel::ALL`] order.
    pub fn label_counts(&self) -> [usize; 3] {
        let mut counts = [0; 3];
        for label in &self.labels {
            counts[*label as usize] += 1;
        }
        counts
    }

    /// The patients and binary labels of one scenario.
    pub fn problem(&self, scenario: Scenario) -> BinaryProblem {
        let (rows, labels) = self
            .labels
            .iter()
            .enumerate()
            .filter_map(|(row, &label)| scenario.positive(label).map(|p| (row, usize::from(p))))
            .unzip();
        BinaryProblem {
            scenario,
            rows,
            labels,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = "# DEMO — synthetic data, not for clinical use\n\
        id,label,tmd,neck\n\
        p1,easy,1.5,2\n\
        p2,Intermediate,1.25,2.5\n\
        p3, difficult ,0.5,3\n";

    #[test]
    fn reads_ids_labels_features_and_the_demo_mark() {
        let cohort = Cohort::parse(GOOD, "good.csv", "id", "label").unwrap();
        assert!(cohort.demo);
        assert_eq!(cohort.ids, ["p1", "p2", "p3"]);
        assert_eq!(
            cohort.labels,
            [
                DifficultyLabel::Easy,
                DifficultyLabel::Intermediate,
                DifficultyLabel::Difficult
            ]
        );
        assert_eq!(cohort.features.names(), ["tmd", "neck"]);
        assert_eq!(cohort.features.column(0), [1.5, 1.25, 0.5]);
        assert_eq!(cohort.label_counts(), [1, 1, 1]);
    }

    #[test]
    fn scenarios_select_and_relabel_patients() {
        let cohort = Cohort::parse(GOOD, "good.csv", "id", "label").unwrap();
        let easy_vs_difficult = cohort.problem(Scenario::EasyVsDifficult);
        assert_eq!(
            (
                easy_vs_difficult.rows.clone(),
                easy_vs_difficult.labels.clone()
            ),
            (vec![0, 2], vec![0, 1])
        );
        let real_world = cohort.problem(Scenario::RealWorld);
        assert_eq!(
            (real_world.rows, real_world.labels),
            (vec![0, 1, 2], vec![0, 0, 1])
        );
    }

    #[test]
    fn bad_cells_name_the_line_and_column() {
        let text = "id,label,tmd\np1,easy,1.0\np2,easy,\n";
        let err = Cohort::parse(text, "c.csv", "id", "label").unwrap_err();
        assert!(
            matches!(&err, CohortError::BadNumber { line: 3, column, .. } if column == "tmd"),
            "{err}"
        );
        assert!(err.to_string().contains("c.csv") && err.to_string().contains("'tmd'"));

        let text = "id,label,tmd\np1,hard,1.0\n";
        let err = Cohort::parse(text, "c.csv", "id", "label").unwrap_err();
        assert!(
            matches!(&err, CohortError::BadLabel { line: 2, value, .. } if value == "hard"),
            "{err}"
        );

        let text = "id,label,tmd\np1,easy,NaN\n";
        assert!(matches!(
            Cohort::parse(text, "c.csv", "id", "label"),
            Err(CohortError::BadNumber { line: 2, .. })
        ));

        let text = "id,label,tmd\np1,easy,1\np1,easy,2\n";
        assert!(matches!(
            Cohort::parse(text, "c.csv", "id", "label"),
            Err(CohortError::DuplicateId {
                line: 3,
                first_line: 2,
                ..
            })
        ));

        let text = "id,label,tmd\np1,easy\n";
        assert!(matches!(
            Cohort::parse(text, "c.csv", "id", "label"),
            Err(CohortError::RowLength { line: 2, .. })
        ));
    }

    #[test]
    fn missing_columns_and_empty_files_are_errors() {
        let err = Cohort::parse("id,grade,tmd\np1,easy,1\n", "c.csv", "id", "label").unwrap_err();
        assert!(matches!(&err, CohortError::MissingColumn { column, .. } if column == "label"));
        assert!(err.to_string().contains("id, grade, tmd"));
        assert!(matches!(
            Cohort::parse("id,label\np1,easy\n", "c.csv", "id", "label"),
            Err(CohortError::NoFeatures { .. })
        ));
        assert!(matches!(
            Cohort::parse("id,label,tmd\n", "c.csv", "id", "label"),
            Err(CohortError::Empty { .. })
        ));
        assert!(matches!(
            Cohort::parse("id,label,id\n", "c.csv", "id", "label"),
            Err(CohortError::DuplicateColumn { .. })
        ));
    }
}
