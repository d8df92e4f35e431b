//! Units of measure made explicit in the types, so that a thyromental distance in millimetres
//! can never be passed where the published score coefficients expect centimetres
//! (thesis section 2.2.6: the Naguib discriminant functions are fitted on centimetres).
//!
//! The wrappers are transparent in JSON (a bare number); the unit is spelled in the JSON field
//! name instead (`thyromental_distance_cm`, `weight_kg`, `head_neck_movement_deg`).

use serde::{Deserialize, Serialize};

/// A length in centimetres (bedside distances, body height, neck circumference).
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Centimetres(pub f64);

/// A body mass in kilograms.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Kilograms(pub f64);

/// An angle in degrees (maximal range of head-and-neck flexion–extension).
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Degrees(pub f64);

impl Centimetres {
    /// The same length in metres, as the body-mass-index formula needs it.
    pub fn to_metres(self) -> f64 {
        self.0 / 100.0
    }
}

/// Body mass index in kg/m², `weight / height²` (WHO definition).
///
/// Returns `None` when the height is not strictly positive, so an unvalidated zero height can
/// never produce an infinite BMI.
pub fn body_mass_index(weight: Kilograms, height: Centimetres) -> Option<f64> {
    let metres = height.to_metres();
    if metres > 0.0 && weight.0.is_finite() && metres.is_finite() {
        Some(weight.0 / (metres * metres))
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bmi_of_80_kg_at_175_cm() {
        // 80 / 1.75² = 80 / 3.0625 = 26.122…
        let bmi = body_mass_index(Kilograms(80.0), Centimetres(175.0)).unwrap();
        assert!((bmi - 26.1224).abs() < 1e-3, "{bmi}");
    }

    #[test]
    fn bmi_refuses_zero_height() {
        assert_eq!(body_mass_index(Kilograms(80.0), Centimetres(0.0)), None);
    }

    #[test]
    fn units_are_bare_numbers_in_json() {
        assert_eq!(serde_json::to_string(&Centimetres(6.5)).unwrap(), "6.5");
        let d: Degrees = serde_json::from_str("95").unwrap();
        assert_eq!(d, Degrees(95.0));
    }
}
