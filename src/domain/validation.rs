//! Validation errors that name the offending field, collected all at once so that a form can
//! show every problem inline rather than one per submission.
//!
//! Field names are the JSON paths of the serde representations (`measurements.mallampati_class`,
//! `intubation.attempts`), so the message a clinician sees points at the same name the JSON
//! file or the form uses.

use serde::Serialize;
use std::fmt;

/// One rejected input: which field, and what is wrong with it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, thiserror::Error)]
#[error("{field}: {problem}")]
pub struct ValidationError {
    /// Dotted path of the field, e.g. `intubation.attempts`.
    pub field: String,
    /// Human-readable problem, including the rejected value, e.g. `must be at least 1, got 0`.
    pub problem: String,
}

impl ValidationError {
    pub fn new(field: impl Into<String>, problem: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            problem: problem.into(),
        }
    }
}

/// Every problem found in one validated object (never empty when returned as an error).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, thiserror::Error)]
pub struct ValidationErrors {
    pub problems: Vec<ValidationError>,
}

impl fmt::Display for ValidationErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} invalid field(s)", self.problems.len())?;
        for problem in &self.problems {
            write!(f, "; {problem}")?;
        }
        Ok(())
    }
}

impl ValidationErrors {
    pub fn push(&mut self, field: impl Into<String>, problem: impl Into<String>) {
        self.problems.push(ValidationError::new(field, problem));
    }

    pub fn is_empty(&self) -> bool {
        self.problems.is_empty()
    }

    /// The names of the rejected fields, in the order they were found.
    pub fn fields(&self) -> Vec<&str> {
        self.problems.iter().map(|p| p.field.as_str()).collect()
    }

    /// The problem recorded for `field`, if any.
    pub fn problem_for(&self, field: &str) -> Option<&str> {
        self.problems
            .iter()
            .find(|p| p.field == field)
            .map(|p| p.problem.as_str())
    }

    /// `Ok(())` when nothing was found, otherwise all problems at once.
    pub fn into_result(self) -> Result<(), ValidationErrors> {
        if self.problems.is_empty() {
            Ok(())
        } else {
            Err(self)
        }
    }

    /// Rejects a non-finite value or one outside `[min, max]` (inclusive), quoting the unit.
    pub fn check_range(&mut self, field: &str, value: f64, min: f64, max: f64, unit: &str) {
        if !value.is_finite() {
            self.push(field, format!("must be a finite number, got {value}"));
        } else if value < min || value > max {
            self.push(
                field,
                format!("must be between {min} and {max} {unit}, got {value} {unit}"),
            );
        }
    }

    /// Rejects an integer outside `[min, max]` (inclusive).
    pub fn check_count(&mut self, field: &str, value: u32, min: u32, max: u32) {
        if value < min {
            self.push(field, format!("must be at least {min}, got {value}"));
        } else if value > max {
            self.push(field, format!("must be at most {max}, got {value}"));
        }
    }

    /// Rejects an empty or whitespace-only text.
    pub fn check_not_blank(&mut self, field: &str, value: &str) {
        if value.trim().is_empty() {
            self.push(field, "must not be empty");
        }
    }
}

/// Joins a parent path and a field name: `join("intubation", "attempts") == "intubation.attempts"`.
pub(crate) fn join(prefix: &str, field: &str) -> String {
    if prefix.is_empty() {
        field.to_owned()
    } else {
        format!("{prefix}.{field}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn collects_every_problem_with_its_field() {
        let mut errors = ValidationErrors::default();
        errors.check_count("intubation.attempts", 0, 1, 20);
        errors.check_range("weight_kg", 0.0, 2.0, 500.0, "kg");
        errors.check_range("height_cm", 180.0, 50.0, 250.0, "cm");
        errors.check_range(
            "measurements.thyromental_distance_cm",
            f64::NAN,
            1.0,
            15.0,
            "cm",
        );
        assert_eq!(
            errors.fields(),
            [
                "intubation.attempts",
                "weight_kg",
                "measurements.thyromental_distance_cm"
            ]
        );
        assert_eq!(
            errors.problem_for("intubation.attempts"),
            Some("must be at least 1, got 0")
        );
        assert_eq!(
            errors.problem_for("weight_kg"),
            Some("must be between 2 and 500 kg, got 0 kg")
        );
        let message = errors.to_string();
        assert!(message.starts_with("3 invalid field(s)"), "{message}");
        assert!(errors.into_result().is_err());
    }

    #[test]
    fn no_problem_is_ok() {
        let mut errors = ValidationErrors::default();
        errors.check_count("intubation.operators", 1, 1, 10);
        errors.check_range("height_cm", 250.0, 50.0, 250.0, "cm");
        errors.check_not_blank("operator", "Dr A");
        assert_eq!(errors.into_result(), Ok(()));
    }

    #[test]
    fn join_builds_dotted_paths() {
        assert_eq!(join("", "height_cm"), "height_cm");
        assert_eq!(
            join("consultation.history", "airway_pathology_symptoms"),
            "consultation.history.airway_pathology_symptoms"
        );
    }
}
