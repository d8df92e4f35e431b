//! Bedside multivariate scores for difficult intubation (thesis section 2.2, Tables 2.3–2.5):
//! Wilson risk sum, Arné simplified score, Naguib I and II discriminant functions, and the
//! El-Ganzouri risk index.
//!
//! Each score is computed only when every input it reads is present; otherwise the result is
//! "incomplete" and names the missing JSON fields, so that a half-filled form is never scored
//! as if the missing tests had been normal.
//!
//! Each complete result carries its value, its maximum (for point sums), the published
//! threshold and whether the value predicts a difficult intubation.

use serde::{Deserialize, Serialize};
use std::fmt;

use super::consultation::{
    field, BedsideAssessment, MallampatiClass, MandibularSubluxation, PreviousDifficultIntubation,
    Severity,
};
use super::units::{Centimetres, Degrees, Kilograms};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum ScoreName {
    #[serde(rename = "wilson")]
    Wilson,
    #[serde(rename = "arne")]
    Arne,
    #[serde(rename = "naguib_i")]
    NaguibI,
    #[serde(rename = "naguib_ii")]
    NaguibII,
    #[serde(rename = "el_ganzouri")]
    ElGanzouri,
}

impl ScoreName {
    pub fn title(self) -> &'static str {
        match self {
            ScoreName::Wilson => "Wilson risk sum",
            ScoreName::Arne => "Arné simplified score",
            ScoreName::NaguibI => "Naguib I discriminant",
            ScoreName::NaguibII => "Naguib II discriminant",
            ScoreName::ElGanzouri => "El-Ganzouri risk index",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ThresholdRule {
    AtLeast,
    GreaterThan,
    LessThan,
}

/// A published decision rule: the value predicts a difficult intubation when it is
/// `rule value` (e.g. at least 4).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Threshold {
    pub rule: ThresholdRule,
    pub value: f64,
}

impl Threshold {
    pub fn predicts_difficult(self, score: f64) -> bool {
        match self.rule {
            ThresholdRule::AtLeast => score >= self.value,
            ThresholdRule::GreaterThan => score > self.value,
            ThresholdRule::LessThan => score < self.value,
        }
    }
}

impl fmt::Display for Threshold {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let symbol = match self.rule {
            ThresholdRule::AtLeast => "≥",
            ThresholdRule::GreaterThan => ">",
            ThresholdRule::LessThan => "<",
        };
        write!(f, "{symbol} {}", self.value)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum ScoreOutcome {
    Complete {
        value: f64,
        /// Highest possible value of a point sum; `None` for the unbounded discriminants.
        maximum: Option<f64>,
        threshold: Threshold,
        predicts_difficult: bool,
    },
    Incomplete {
        /// JSON names of the missing inputs, e.g. `measurements.thyromental_distance_cm`.
        needs: Vec<String>,
    },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoreResult {
    pub name: ScoreName,
    #[serde(flatten)]
    pub outcome: ScoreOutcome,
}

impl ScoreResult {
    fn complete(name: ScoreName, value: f64, maximum: Option<f64>, threshold: Threshold) -> Self {
        ScoreResult {
            name,
            outcome: ScoreOutcome::Complete {
                value,
                maximum,
                threshold,
                predicts_difficult: threshold.predicts_difficult(value),
            },
        }
    }

    /// The value when complete.
    pub fn value(&self) -> Option<f64> {
        match self.outcome {
            ScoreOutcome::Complete { value, .. } => Some(value),
            ScoreOutcome::Incomplete { .. } => None,
        }
    }

    /// Whether the complete value predicts a difficult intubation.
    pub fn predicts_difficult(&self) -> Option<bool> {
        match self.outcome {
            ScoreOutcome::Complete {
                predicts_difficult, ..
            } => Some(predicts_difficult),
            ScoreOutcome::Incomplete { .. } => None,
        }
    }
}

impl fmt::Display for ScoreResult {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: ", self.name.title())?;
        match &self.outcome {
            ScoreOutcome::Complete {
                value,
                maximum,
                threshold,
                predicts_difficult,
            } => {
                match maximum {
                    Some(maximum) => write!(f, "{value} / {maximum}")?,
                    None => write!(f, "{value:.4}")?,
                }
                let verdict = if *predicts_difficult {
                    "predicts difficult intubation"
                } else {
                    "does not predict difficult intubation"
                };
                write!(f, " (threshold {threshold}): {verdict}")
            }
            // In the form's words: the list is read by clinicians (the paths stay in JSON).
            ScoreOutcome::Incomplete { needs } => {
                let labels: Vec<&str> = needs
                    .iter()
                    .map(|path| super::consultation::field::label(path))
                    .collect();
                write!(f, "incomplete: needs {}", labels.join(", "))
            }
        }
    }
}

/// The five bedside scores of one assessment, as printed by `airway-booth scores --json FILE`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BedsideScores {
    pub wilson: ScoreResult,
    pub arne: ScoreResult,
    pub naguib_i: ScoreResult,
    pub naguib_ii: ScoreResult,
    pub el_ganzouri: ScoreResult,
}

impl BedsideScores {
    /// Computes all five scores. The assessment should have passed
    /// [`BedsideAssessment::validate`]; the scores themselves only read what is present.
    pub fn compute(assessment: &BedsideAssessment) -> Self {
        BedsideScores {
            wilson: wilson_risk_sum(assessment),
            arne: arne_simplified_score(assessment),
            naguib_i: naguib_i(assessment),
            naguib_ii: naguib_ii(assessment),
            el_ganzouri: el_ganzouri_risk_index(assessment),
        }
    }

    pub fn all(&self) -> [&ScoreResult; 5] {
        [
            &self.wilson,
            &self.arne,
            &self.naguib_i,
            &self.naguib_ii,
            &self.el_ganzouri,
        ]
    }
}

/// Collects the names of absent inputs while reading them.
#[derive(Default)]
struct Needs(Vec<String>);

impl Needs {
    fn read<T>(&mut self, value: Option<T>, name: &str) -> Option<T> {
        if value.is_none() {
            self.0.push(name.to_owned());
        }
        value
    }

    fn incomplete(self, name: ScoreName) -> ScoreResult {
        ScoreResult {
            name,
            outcome: ScoreOutcome::Incomplete { needs: self.0 },
        }
    }
}

/// Wilson's weight factor (Table 2.3), also El-Ganzouri's: < 90 kg → 0, 90–110 kg → 1,
/// > 110 kg → 2 (both 90 and 110 belong to the middle level).
fn weight_level(Kilograms(kg): Kilograms) -> u32 {
    if kg < 90.0 {
        0
    } else if kg <= 110.0 {
        1
    } else {
        2
    }
}

/// Wilson's head-and-neck movement factor. Table 2.3 prints "> 90°" for both level 0 and
/// level 2, a typo; Wilson et al. (1988) give "above 90°", "about 90° (±10°)" and "below 90°",
/// which overlap. We resolve the overlap with the ±10° band stated for level 1, the same cut
/// points as Arné's Table 2.4: > 100° → 0, 80°–100° inclusive → 1, < 80° → 2.
fn wilson_head_neck_level(Degrees(deg): Degrees) -> u32 {
    if deg > 100.0 {
        0
    } else if deg >= 80.0 {
        1
    } else {
        2
    }
}

/// Wilson's jaw movement factor (Table 2.3): IG ≥ 5 cm or SLux > 0 → 0; otherwise (IG < 5 cm)
/// SLux = 0 → 1 and SLux < 0 → 2. The three levels cover every combination.
fn wilson_jaw_level(Centimetres(ig): Centimetres, slux: MandibularSubluxation) -> u32 {
    match slux {
        _ if ig >= 5.0 => 0,
        MandibularSubluxation::BeyondUpperIncisors => 0,
        MandibularSubluxation::EdgeToEdge => 1,
        MandibularSubluxation::BehindUpperIncisors => 2,
    }
}

fn severity_level(severity: Severity) -> u32 {
    match severity {
        Severity::Normal => 0,
        Severity::Moderate => 1,
        Severity::Severe => 2,
    }
}

/// Wilson risk sum (Wilson et al. 1988; thesis section 2.2.4, Table 2.3): five factors scored
/// 0–2, maximum 10; "a score greater or equal to 4 predicts a difficult endotracheal
/// intubation" (the authors' original threshold, as the thesis reports it).
pub fn wilson_risk_sum(a: &BedsideAssessment) -> ScoreResult {
    let m = &a.measurements;
    let mut needs = Needs::default();
    let weight = needs.read(a.weight_kg, field::WEIGHT);
    let head_neck = needs.read(m.head_neck_movement_deg, field::HEAD_NECK);
    let gap = needs.read(m.interincisor_gap_cm, field::INTERINCISOR);
    let slux = needs.read(m.mandibular_subluxation, field::SUBLUXATION);
    let receding = needs.read(m.receding_mandible, field::RECEDING_MANDIBLE);
    let buck = needs.read(m.buck_teeth, field::BUCK_TEETH);
    let (Some(weight), Some(head_neck), Some(gap), Some(slux), Some(receding), Some(buck)) =
        (weight, head_neck, gap, slux, receding, buck)
    else {
        return needs.incomplete(ScoreName::Wilson);
    };
    let total = weight_level(weight)
        + wilson_head_neck_level(head_neck)
        + wilson_jaw_level(gap, slux)
        + severity_level(receding)
        + severity_level(buck);
    ScoreResult::complete(
        ScoreName::Wilson,
        f64::from(total),
        Some(10.0),
        Threshold {
            rule: ThresholdRule::AtLeast,
            value: 4.0,
        },
    )
}

/// Arné's interincisor gap and subluxation item (Table 2.4): IG ≥ 5 cm or SLux > 0 → 0;
/// 3.5 cm < IG < 5 cm and SLux = 0 → 3; IG < 3.5 cm and SLux < 0 → 13.
/// The table leaves mixed cases unscored (IG < 3.5 cm with SLux = 0, 3.5–5 cm with SLux < 0,
/// IG exactly 3.5 cm). We give 13 only when both criteria of that row hold, as its "and"
/// says, and 3 to every other combination that fails the 0-point row: it is then known that
/// IG < 5 cm and SLux ≤ 0, which is the 3-point row's finding.
fn arne_jaw_points(Centimetres(ig): Centimetres, slux: MandibularSubluxation) -> u32 {
    match slux {
        _ if ig >= 5.0 => 0,
        MandibularSubluxation::BeyondUpperIncisors => 0,
        MandibularSubluxation::BehindUpperIncisors if ig < 3.5 => 13,
        MandibularSubluxation::EdgeToEdge | MandibularSubluxation::BehindUpperIncisors => 3,
    }
}

/// Arné's head-and-neck item (Table 2.4): > 100° → 0, about 90° (±10°, i.e. 80°–100°
/// inclusive) → 2, < 80° → 5.
fn arne_head_neck_points(Degrees(deg): Degrees) -> u32 {
    if deg > 100.0 {
        0
    } else if deg >= 80.0 {
        2
    } else {
        5
    }
}

fn arne_mallampati_points(class: MallampatiClass) -> u32 {
    match class {
        MallampatiClass::Class1 => 0,
        MallampatiClass::Class2 => 2,
        MallampatiClass::Class3 => 6,
        MallampatiClass::Class4 => 8,
    }
}

/// Arné simplified score (Arné et al. 1998; thesis section 2.2.5, Table 2.4), maximum 48.
/// Threshold: a score above 11 predicts a difficult intubation (Arné et al. 1998).
/// "Previous knowledge of difficult intubation" counts only a definite history; a
/// questionable one (an El-Ganzouri category) is not knowledge and scores 0 here.
pub fn arne_simplified_score(a: &BedsideAssessment) -> ScoreResult {
    let m = &a.measurements;
    let h = &a.history;
    let mut needs = Needs::default();
    let previous = needs.read(
        h.previous_difficult_intubation,
        field::PREVIOUS_DIFFICULT_INTUBATION,
    );
    let diseases = needs.read(
        h.diseases_associated_with_difficult_intubation,
        field::DISEASES,
    );
    let symptoms = needs.read(h.airway_pathology_symptoms, field::AIRWAY_SYMPTOMS);
    let gap = needs.read(m.interincisor_gap_cm, field::INTERINCISOR);
    let slux = needs.read(m.mandibular_subluxation, field::SUBLUXATION);
    let tmd = needs.read(m.thyromental_distance_cm, field::THYROMENTAL);
    let head_neck = needs.read(m.head_neck_movement_deg, field::HEAD_NECK);
    let mallampati = needs.read(m.mallampati_class, field::MALLAMPATI);
    let (
        Some(previous),
        Some(diseases),
        Some(symptoms),
        Some(gap),
        Some(slux),
        Some(Centimetres(tmd)),
        Some(head_neck),
        Some(mallampati),
    ) = (
        previous, diseases, symptoms, gap, slux, tmd, head_neck, mallampati,
    )
    else {
        return needs.incomplete(ScoreName::Arne);
    };
    let total = if previous == PreviousDifficultIntubation::Definite {
        10
    } else {
        0
    } + if diseases { 5 } else { 0 }
        + if symptoms { 3 } else { 0 }
        + arne_jaw_points(gap, slux)
        + if tmd < 6.5 { 4 } else { 0 }
        + arne_head_neck_points(head_neck)
        + arne_mallampati_points(mallampati);
    ScoreResult::complete(
        ScoreName::Arne,
        f64::from(total),
        Some(48.0),
        Threshold {
            rule: ThresholdRule::GreaterThan,
            value: 11.0,
        },
    )
}

/// Rounds a discriminant to 4 decimals, the precision of its published coefficients: further
/// digits are binary floating-point noise (`-7.166770000000001`) that would only clutter the
/// JSON and CSV outputs. The verdict is taken on the rounded value so that it always agrees
/// with the number shown.
fn round_to_coefficient_precision(value: f64) -> f64 {
    (value * 1e4).round() / 1e4
}

/// Naguib I clinical discriminant function (Naguib et al. 1999; thesis section 2.2.6):
/// `l = 4.9504 + 1.1003·TSD − 2.6076·Mallampati + 0.9684·TMD − 0.3966·NC`,
/// with thyrosternal distance, thyromental distance and neck circumference in centimetres and
/// the Mallampati class as its number 1–4. A negative value predicts a difficult laryngoscopy
/// and intubation (long distances raise `l`, a high class and a thick neck lower it).
pub fn naguib_i(a: &BedsideAssessment) -> ScoreResult {
    let m = &a.measurements;
    let mut needs = Needs::default();
    let tsd = needs.read(m.thyrosternal_distance_cm, field::THYROSTERNAL);
    let mallampati = needs.read(m.mallampati_class, field::MALLAMPATI);
    let tmd = needs.read(m.thyromental_distance_cm, field::THYROMENTAL);
    let nc = needs.read(m.neck_circumference_cm, field::NECK_CIRCUMFERENCE);
    let (Some(Centimetres(tsd)), Some(mallampati), Some(Centimetres(tmd)), Some(Centimetres(nc))) =
        (tsd, mallampati, tmd, nc)
    else {
        return needs.incomplete(ScoreName::NaguibI);
    };
    let value = round_to_coefficient_precision(
        4.9504 + 1.1003 * tsd - 2.6076 * f64::from(mallampati.number()) + 0.9684 * tmd
            - 0.3966 * nc,
    );
    ScoreResult::complete(
        ScoreName::NaguibI,
        value,
        None,
        Threshold {
            rule: ThresholdRule::LessThan,
            value: 0.0,
        },
    )
}

/// Naguib II logistic model (Naguib et al. 2006; thesis section 2.2.6):
/// `l = 0.2262 − 0.4621·TMD + 2.5516·Mallampati − 1.1461·IG + 0.0433·height`,
/// thyromental distance, interincisor gap and height in centimetres, Mallampati as 1–4.
/// The signs are opposite to Naguib I: a high class raises `l`, long distances lower it, and a
/// positive value (the logit above 0, i.e. probability above ½ in the authors' 1:1
/// case–control sample) predicts a difficult intubation.
///
/// Caveat for users: the thesis states neither the unit of height nor the cut-off; with height
/// in centimetres the height term alone contributes about +7.5 for a 175 cm adult, so this
/// score flags many patients with unremarkable measurements. Compare it with the study's
/// own figures before relying on its verdict.
pub fn naguib_ii(a: &BedsideAssessment) -> ScoreResult {
    let m = &a.measurements;
    let mut needs = Needs::default();
    let tmd = needs.read(m.thyromental_distance_cm, field::THYROMENTAL);
    let mallampati = needs.read(m.mallampati_class, field::MALLAMPATI);
    let gap = needs.read(m.interincisor_gap_cm, field::INTERINCISOR);
    let height = needs.read(a.height_cm, field::HEIGHT);
    let (
        Some(Centimetres(tmd)),
        Some(mallampati),
        Some(Centimetres(gap)),
        Some(Centimetres(height)),
    ) = (tmd, mallampati, gap, height)
    else {
        return needs.incomplete(ScoreName::NaguibII);
    };
    let value = round_to_coefficient_precision(
        0.2262 - 0.4621 * tmd + 2.5516 * f64::from(mallampati.number()) - 1.1461 * gap
            + 0.0433 * height,
    );
    ScoreResult::complete(
        ScoreName::NaguibII,
        value,
        None,
        Threshold {
            rule: ThresholdRule::GreaterThan,
            value: 0.0,
        },
    )
}

/// El-Ganzouri's thyromental item: > 6.5 cm → 0, 6.0–6.5 cm inclusive → 1, < 6.0 cm → 2.
fn el_ganzouri_thyromental_points(Centimetres(tmd): Centimetres) -> u32 {
    if tmd > 6.5 {
        0
    } else if tmd >= 6.0 {
        1
    } else {
        2
    }
}

/// El-Ganzouri's neck movement item: > 90° → 0, 80°–90° inclusive → 1, < 80° → 2.
fn el_ganzouri_neck_points(Degrees(deg): Degrees) -> u32 {
    if deg > 90.0 {
        0
    } else if deg >= 80.0 {
        1
    } else {
        2
    }
}

/// El-Ganzouri risk index (El-Ganzouri et al., Anesth Analg 1996;82:1197–204), seven items,
/// maximum 12; an index of 4 or more predicts a difficult laryngoscopy:
/// 1. mouth opening (interincisor gap) ≥ 4 cm → 0, < 4 cm → 1;
/// 2. thyromental distance > 6.5 cm → 0, 6.0–6.5 cm → 1, < 6.0 cm → 2;
/// 3. Mallampati class 1 → 0, 2 → 1, 3 → 2 (the original used Mallampati's three classes;
///    modified class 4, an even worse view, also scores 2);
/// 4. neck movement > 90° → 0, 80–90° → 1, < 80° → 2;
/// 5. ability to prognath (lower incisors brought beyond the upper ones, SLux > 0) → 0,
///    unable (SLux ≤ 0) → 1;
/// 6. body weight < 90 kg → 0, 90–110 kg → 1, > 110 kg → 2;
/// 7. history of difficult intubation none → 0, questionable → 1, definite → 2.
pub fn el_ganzouri_risk_index(a: &BedsideAssessment) -> ScoreResult {
    let m = &a.measurements;
    let mut needs = Needs::default();
    let gap = needs.read(m.interincisor_gap_cm, field::INTERINCISOR);
    let tmd = needs.read(m.thyromental_distance_cm, field::THYROMENTAL);
    let mallampati = needs.read(m.mallampati_class, field::MALLAMPATI);
    let neck = needs.read(m.head_neck_movement_deg, field::HEAD_NECK);
    let slux = needs.read(m.mandibular_subluxation, field::SUBLUXATION);
    let weight = needs.read(a.weight_kg, field::WEIGHT);
    let history = needs.read(
        a.history.previous_difficult_intubation,
        field::PREVIOUS_DIFFICULT_INTUBATION,
    );
    let (
        Some(Centimetres(gap)),
        Some(tmd),
        Some(mallampati),
        Some(neck),
        Some(slux),
        Some(weight),
        Some(history),
    ) = (gap, tmd, mallampati, neck, slux, weight, history)
    else {
        return needs.incomplete(ScoreName::ElGanzouri);
    };
    let mallampati_points = match mallampati {
        MallampatiClass::Class1 => 0,
        MallampatiClass::Class2 => 1,
        MallampatiClass::Class3 | MallampatiClass::Class4 => 2,
    };
    let prognath_points = match slux {
        MandibularSubluxation::BeyondUpperIncisors => 0,
        MandibularSubluxation::EdgeToEdge | MandibularSubluxation::BehindUpperIncisors => 1,
    };
    let history_points = match history {
        PreviousDifficultIntubation::None => 0,
        PreviousDifficultIntubation::Questionable => 1,
        PreviousDifficultIntubation::Definite => 2,
    };
    let total = u32::from(gap < 4.0)
        + el_ganzouri_thyromental_points(tmd)
        + mallampati_points
        + el_ganzouri_neck_points(neck)
        + prognath_points
        + weight_level(weight)
        + history_points;
    ScoreResult::complete(
        ScoreName::ElGanzouri,
        f64::from(total),
        Some(12.0),
        Threshold {
            rule: ThresholdRule::AtLeast,
            value: 4.0,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::consultation::{BedsideMeasurements, History, UpperLipBiteClass};
    use MandibularSubluxation::*;

    /// A patient with several borderline findings, used for the hand-worked examples.
    fn borderline() -> BedsideAssessment {
        BedsideAssessment {
            height_cm: Some(Centimetres(170.0)),
            weight_kg: Some(Kilograms(95.0)),
            history: History {
                previous_difficult_intubation: Some(PreviousDifficultIntubation::None),
                diseases_associated_with_difficult_intubation: Some(false),
                airway_pathology_symptoms: Some(false),
            },
            measurements: BedsideMeasurements {
                mallampati_class: Some(MallampatiClass::Class3),
                thyromental_distance_cm: Some(Centimetres(6.0)),
                interincisor_gap_cm: Some(Centimetres(4.0)),
                mandibular_subluxation: Some(EdgeToEdge),
                head_neck_movement_deg: Some(Degrees(85.0)),
                upper_lip_bite_class: Some(UpperLipBiteClass::ClassII),
                neck_circumference_cm: Some(Centimetres(42.0)),
                thyrosternal_distance_cm: Some(Centimetres(6.0)),
                receding_mandible: Some(Severity::Moderate),
                buck_teeth: Some(Severity::Normal),
            },
        }
    }

    /// A patient with favourable findings on every test.
    fn favourable() -> BedsideAssessment {
        BedsideAssessment {
            height_cm: Some(Centimetres(180.0)),
            weight_kg: Some(Kilograms(75.0)),
            history: borderline().history,
            measurements: BedsideMeasurements {
                mallampati_class: Some(MallampatiClass::Class1),
                thyromental_distance_cm: Some(Centimetres(8.0)),
                interincisor_gap_cm: Some(Centimetres(5.5)),
                mandibular_subluxation: Some(BeyondUpperIncisors),
                head_neck_movement_deg: Some(Degrees(120.0)),
                upper_lip_bite_class: Some(UpperLipBiteClass::ClassI),
                neck_circumference_cm: Some(Centimetres(36.0)),
                thyrosternal_distance_cm: Some(Centimetres(9.0)),
                receding_mandible: Some(Severity::Normal),
                buck_teeth: Some(Severity::Normal),
            },
        }
    }

    /// The worst finding on every test.
    fn worst() -> BedsideAssessment {
        BedsideAssessment {
            height_cm: Some(Centimetres(160.0)),
            weight_kg: Some(Kilograms(120.0)),
            history: History {
                previous_difficult_intubation: Some(PreviousDifficultIntubation::Definite),
                diseases_associated_with_difficult_intubation: Some(true),
                airway_pathology_symptoms: Some(true),
            },
            measurements: BedsideMeasurements {
                mallampati_class: Some(MallampatiClass::Class4),
                thyromental_distance_cm: Some(Centimetres(5.5)),
                interincisor_gap_cm: Some(Centimetres(3.0)),
                mandibular_subluxation: Some(BehindUpperIncisors),
                head_neck_movement_deg: Some(Degrees(70.0)),
                upper_lip_bite_class: Some(UpperLipBiteClass::ClassIII),
                neck_circumference_cm: Some(Centimetres(48.0)),
                thyrosternal_distance_cm: Some(Centimetres(5.0)),
                receding_mandible: Some(Severity::Severe),
                buck_teeth: Some(Severity::Severe),
            },
        }
    }

    fn complete(result: &ScoreResult) -> (f64, Option<f64>, Threshold, bool) {
        match &result.outcome {
            ScoreOutcome::Complete {
                value,
                maximum,
                threshold,
                predicts_difficult,
            } => (*value, *maximum, *threshold, *predicts_difficult),
            ScoreOutcome::Incomplete { needs } => panic!("{:?} incomplete: {needs:?}", result.name),
        }
    }

    fn needs(result: &ScoreResult) -> Vec<&str> {
        match &result.outcome {
            ScoreOutcome::Incomplete { needs } => needs.iter().map(String::as_str).collect(),
            ScoreOutcome::Complete { .. } => panic!("{:?} unexpectedly complete", result.name),
        }
    }

    fn with(
        mut a: BedsideAssessment,
        change: impl FnOnce(&mut BedsideAssessment),
    ) -> BedsideAssessment {
        change(&mut a);
        a
    }

    #[test]
    fn wilson_worked_examples() {
        // Borderline: weight 95 kg → 1; head-neck 85° (80–100°) → 1; IG 4 cm < 5 and SLux = 0
        // → 1; receding mandible moderate → 1; buck teeth normal → 0. Sum 4 ≥ 4: difficult.
        let (value, maximum, threshold, difficult) = complete(&wilson_risk_sum(&borderline()));
        assert_eq!((value, maximum, difficult), (4.0, Some(10.0), true));
        assert_eq!(
            threshold,
            Threshold {
                rule: ThresholdRule::AtLeast,
                value: 4.0
            }
        );
        // Same patient with normal mandible: 1 + 1 + 1 + 0 + 0 = 3 < 4.
        let three = with(borderline(), |a| {
            a.measurements.receding_mandible = Some(Severity::Normal)
        });
        assert_eq!(complete(&wilson_risk_sum(&three)).0, 3.0);
        assert!(!complete(&wilson_risk_sum(&three)).3);
        // Favourable: 0 + 0 + 0 + 0 + 0 = 0. Worst: 2 + 2 + 2 + 2 + 2 = 10, the maximum.
        assert_eq!(complete(&wilson_risk_sum(&favourable())).0, 0.0);
        assert_eq!(complete(&wilson_risk_sum(&worst())).0, 10.0);
    }

    #[test]
    fn wilson_level_boundaries() {
        for (kg, level) in [(89.9, 0), (90.0, 1), (110.0, 1), (110.1, 2)] {
            assert_eq!(weight_level(Kilograms(kg)), level, "{kg} kg");
        }
        for (deg, level) in [(100.1, 0), (100.0, 1), (90.0, 1), (80.0, 1), (79.9, 2)] {
            assert_eq!(wilson_head_neck_level(Degrees(deg)), level, "{deg}°");
        }
        for (ig, slux, level) in [
            (5.0, BehindUpperIncisors, 0), // IG ≥ 5 cm alone suffices
            (4.9, BeyondUpperIncisors, 0), // SLux > 0 alone suffices
            (4.9, EdgeToEdge, 1),
            (4.9, BehindUpperIncisors, 2),
            (1.0, EdgeToEdge, 1),
        ] {
            assert_eq!(
                wilson_jaw_level(Centimetres(ig), slux),
                level,
                "{ig} cm {slux:?}"
            );
        }
    }

    #[test]
    fn arne_worked_examples() {
        // Borderline: history 0 + 0 + 0; IG 4 cm (3.5–5) and SLux = 0 → 3; TMD 6.0 < 6.5 → 4;
        // head-neck 85° → 2; Mallampati 3 → 6. Sum 15 > 11: difficult.
        let (value, maximum, threshold, difficult) =
            complete(&arne_simplified_score(&borderline()));
        assert_eq!((value, maximum, difficult), (15.0, Some(48.0), true));
        assert_eq!(
            threshold,
            Threshold {
                rule: ThresholdRule::GreaterThan,
                value: 11.0
            }
        );
        // Worst: 10 + 5 + 3 + 13 (IG 3 < 3.5, SLux < 0) + 4 + 5 + 8 = 48, the table's total.
        assert_eq!(complete(&arne_simplified_score(&worst())).0, 48.0);
        assert_eq!(complete(&arne_simplified_score(&favourable())).0, 0.0);
    }

    #[test]
    fn arne_threshold_is_strictly_above_eleven() {
        // Diseases 5 + symptoms 3 + IG 4 cm with SLux = 0 (3) = 11: not predictive.
        let eleven = with(favourable(), |a| {
            a.history.diseases_associated_with_difficult_intubation = Some(true);
            a.history.airway_pathology_symptoms = Some(true);
            a.measurements.interincisor_gap_cm = Some(Centimetres(4.0));
            a.measurements.mandibular_subluxation = Some(EdgeToEdge);
        });
        assert_eq!(complete(&arne_simplified_score(&eleven)).0, 11.0);
        assert!(!complete(&arne_simplified_score(&eleven)).3);
        // Diseases 5 + symptoms 3 + TMD 6.4 cm (4) = 12: predictive.
        let twelve = with(favourable(), |a| {
            a.history.diseases_associated_with_difficult_intubation = Some(true);
            a.history.airway_pathology_symptoms = Some(true);
            a.measurements.thyromental_distance_cm = Some(Centimetres(6.4));
        });
        assert_eq!(complete(&arne_simplified_score(&twelve)).0, 12.0);
        assert!(complete(&arne_simplified_score(&twelve)).3);
    }

    #[test]
    fn arne_item_boundaries() {
        for (ig, slux, points) in [
            (5.0, BehindUpperIncisors, 0),
            (4.9, BeyondUpperIncisors, 0),
            (4.0, EdgeToEdge, 3),
            (3.4, BehindUpperIncisors, 13),
            (3.5, BehindUpperIncisors, 3), // 13 needs IG strictly below 3.5 cm
            (3.0, EdgeToEdge, 3),          // mixed case not in Table 2.4
            (4.0, BehindUpperIncisors, 3), // mixed case not in Table 2.4
        ] {
            assert_eq!(
                arne_jaw_points(Centimetres(ig), slux),
                points,
                "{ig} cm {slux:?}"
            );
        }
        for (deg, points) in [(100.5, 0), (100.0, 2), (80.0, 2), (79.0, 5)] {
            assert_eq!(arne_head_neck_points(Degrees(deg)), points, "{deg}°");
        }
        let tmd = |cm| {
            let a = with(favourable(), |a| {
                a.measurements.thyromental_distance_cm = Some(Centimetres(cm))
            });
            complete(&arne_simplified_score(&a)).0
        };
        assert_eq!(tmd(6.5), 0.0);
        assert_eq!(tmd(6.49), 4.0);
        use MallampatiClass::*;
        let points: Vec<u32> = [Class1, Class2, Class3, Class4]
            .map(arne_mallampati_points)
            .into();
        assert_eq!(points, [0, 2, 6, 8]);
    }

    #[test]
    fn questionable_history_counts_for_el_ganzouri_but_not_for_arne() {
        let questionable = with(favourable(), |a| {
            a.history.previous_difficult_intubation =
                Some(PreviousDifficultIntubation::Questionable)
        });
        assert_eq!(complete(&arne_simplified_score(&questionable)).0, 0.0);
        assert_eq!(complete(&el_ganzouri_risk_index(&questionable)).0, 1.0);
        let definite = with(favourable(), |a| {
            a.history.previous_difficult_intubation = Some(PreviousDifficultIntubation::Definite)
        });
        assert_eq!(complete(&arne_simplified_score(&definite)).0, 10.0);
        assert_eq!(complete(&el_ganzouri_risk_index(&definite)).0, 2.0);
    }

    #[test]
    fn naguib_i_worked_examples() {
        // Borderline: 4.9504 + 1.1003·6 − 2.6076·3 + 0.9684·6 − 0.3966·42
        //           = 4.9504 + 6.6018 − 7.8228 + 5.8104 − 16.6572 = −7.1174 < 0: difficult.
        let (value, maximum, threshold, difficult) = complete(&naguib_i(&borderline()));
        assert!((value - -7.1174).abs() < 1e-9, "{value}");
        assert_eq!((maximum, difficult), (None, true));
        assert_eq!(
            threshold,
            Threshold {
                rule: ThresholdRule::LessThan,
                value: 0.0
            }
        );
        // Favourable: 4.9504 + 1.1003·9 − 2.6076·1 + 0.9684·8 − 0.3966·36
        //           = 4.9504 + 9.9027 − 2.6076 + 7.7472 − 14.2776 = 5.7151 ≥ 0: not difficult.
        let (value, _, _, difficult) = complete(&naguib_i(&favourable()));
        assert!((value - 5.7151).abs() < 1e-9, "{value}");
        assert!(!difficult);
    }

    #[test]
    fn naguib_ii_worked_examples() {
        // Borderline: 0.2262 − 0.4621·6 + 2.5516·3 − 1.1461·4 + 0.0433·170
        //           = 0.2262 − 2.7726 + 7.6548 − 4.5844 + 7.361 = 7.885 > 0: difficult.
        let (value, maximum, threshold, difficult) = complete(&naguib_ii(&borderline()));
        assert!((value - 7.885).abs() < 1e-9, "{value}");
        assert_eq!((maximum, difficult), (None, true));
        assert_eq!(
            threshold,
            Threshold {
                rule: ThresholdRule::GreaterThan,
                value: 0.0
            }
        );
        // Wide mouth opening: TMD 8, class 1, IG 6.4 cm, 160 cm:
        // 0.2262 − 3.6968 + 2.5516 − 7.33504 + 6.928 = −1.32604 → −1.3260 ≤ 0: not difficult.
        let open = with(favourable(), |a| {
            a.measurements.interincisor_gap_cm = Some(Centimetres(6.4));
            a.height_cm = Some(Centimetres(160.0));
        });
        let (value, _, _, difficult) = complete(&naguib_ii(&open));
        assert!((value - -1.3260).abs() < 1e-9, "{value}");
        assert!(!difficult);
    }

    #[test]
    fn el_ganzouri_worked_examples() {
        // Borderline: IG 4.0 ≥ 4 → 0; TMD 6.0 (6.0–6.5) → 1; Mallampati 3 → 2; neck 85°
        // (80–90°) → 1; SLux = 0, cannot prognath → 1; 95 kg → 1; history none → 0. Sum 6 ≥ 4.
        let (value, maximum, threshold, difficult) =
            complete(&el_ganzouri_risk_index(&borderline()));
        assert_eq!((value, maximum, difficult), (6.0, Some(12.0), true));
        assert_eq!(
            threshold,
            Threshold {
                rule: ThresholdRule::AtLeast,
                value: 4.0
            }
        );
        // Worst: 1 + 2 + 2 + 2 + 1 + 2 + 2 = 12, the maximum. Favourable: 0.
        assert_eq!(complete(&el_ganzouri_risk_index(&worst())).0, 12.0);
        assert_eq!(complete(&el_ganzouri_risk_index(&favourable())).0, 0.0);
        // Class 2 (1) + SLux = 0 (1) + 90 kg (1) = 3 < 4; adding a questionable history → 4.
        let three = with(favourable(), |a| {
            a.measurements.mallampati_class = Some(MallampatiClass::Class2);
            a.measurements.mandibular_subluxation = Some(EdgeToEdge);
            a.weight_kg = Some(Kilograms(90.0));
        });
        assert_eq!(
            complete(&el_ganzouri_risk_index(&three)),
            (
                3.0,
                Some(12.0),
                Threshold {
                    rule: ThresholdRule::AtLeast,
                    value: 4.0
                },
                false
            )
        );
        let four = with(three, |a| {
            a.history.previous_difficult_intubation =
                Some(PreviousDifficultIntubation::Questionable)
        });
        assert!(complete(&el_ganzouri_risk_index(&four)).3);
    }

    #[test]
    fn el_ganzouri_item_boundaries() {
        let score = |change: &dyn Fn(&mut BedsideAssessment)| {
            let mut a = favourable();
            change(&mut a);
            complete(&el_ganzouri_risk_index(&a)).0
        };
        assert_eq!(
            score(&|a| a.measurements.interincisor_gap_cm = Some(Centimetres(4.0))),
            0.0
        );
        assert_eq!(
            score(&|a| a.measurements.interincisor_gap_cm = Some(Centimetres(3.9))),
            1.0
        );
        for (cm, points) in [(6.6, 0), (6.5, 1), (6.0, 1), (5.9, 2)] {
            assert_eq!(
                el_ganzouri_thyromental_points(Centimetres(cm)),
                points,
                "{cm} cm"
            );
        }
        for (deg, points) in [(90.5, 0), (90.0, 1), (80.0, 1), (79.9, 2)] {
            assert_eq!(el_ganzouri_neck_points(Degrees(deg)), points, "{deg}°");
        }
        assert_eq!(
            score(&|a| a.measurements.mallampati_class = Some(MallampatiClass::Class3)),
            2.0
        );
        assert_eq!(
            score(&|a| a.measurements.mallampati_class = Some(MallampatiClass::Class4)),
            2.0
        );
        assert_eq!(
            score(&|a| a.measurements.mandibular_subluxation = Some(BehindUpperIncisors)),
            1.0
        );
        assert_eq!(score(&|a| a.weight_kg = Some(Kilograms(110.1))), 2.0);
    }

    #[test]
    fn incomplete_scores_name_every_missing_input() {
        let scores = BedsideScores::compute(&BedsideAssessment::default());
        assert_eq!(
            needs(&scores.wilson),
            [
                "weight_kg",
                "measurements.head_neck_movement_deg",
                "measurements.interincisor_gap_cm",
                "measurements.mandibular_subluxation",
                "measurements.receding_mandible",
                "measurements.buck_teeth",
            ]
        );
        assert_eq!(
            needs(&scores.naguib_i),
            [
                "measurements.thyrosternal_distance_cm",
                "measurements.mallampati_class",
                "measurements.thyromental_distance_cm",
                "measurements.neck_circumference_cm",
            ]
        );
        assert_eq!(needs(&scores.arne).len(), 8);
        assert_eq!(needs(&scores.el_ganzouri).len(), 7);
        assert_eq!(
            needs(&scores.naguib_ii),
            [
                "measurements.thyromental_distance_cm",
                "measurements.mallampati_class",
                "measurements.interincisor_gap_cm",
                "height_cm",
            ]
        );
    }

    #[test]
    fn one_missing_measurement_only_blocks_the_scores_that_read_it() {
        let no_tmd = with(borderline(), |a| {
            a.measurements.thyromental_distance_cm = None
        });
        let scores = BedsideScores::compute(&no_tmd);
        assert_eq!(complete(&scores.wilson).0, 4.0);
        for score in [
            &scores.arne,
            &scores.naguib_i,
            &scores.naguib_ii,
            &scores.el_ganzouri,
        ] {
            assert_eq!(
                needs(score),
                ["measurements.thyromental_distance_cm"],
                "{:?}",
                score.name
            );
        }
        assert_eq!(
            scores.arne.to_string(),
            "Arné simplified score: incomplete: needs Thyromental distance"
        );
    }

    #[test]
    fn scores_json_names_status_value_and_threshold() {
        let scores = BedsideScores::compute(&with(borderline(), |a| a.weight_kg = None));
        let json = serde_json::to_value(&scores).unwrap();
        assert_eq!(json["el_ganzouri"]["status"], "incomplete");
        assert_eq!(json["el_ganzouri"]["needs"][0], "weight_kg");
        assert_eq!(json["arne"]["status"], "complete");
        assert_eq!(json["arne"]["name"], "arne");
        assert_eq!(json["arne"]["value"], 15.0);
        assert_eq!(json["arne"]["maximum"], 48.0);
        assert_eq!(json["arne"]["threshold"]["rule"], "greater_than");
        assert_eq!(json["arne"]["threshold"]["value"], 11.0);
        assert_eq!(json["arne"]["predicts_difficult"], true);
        assert_eq!(json["naguib_i"]["maximum"], serde_json::Value::Null);
        let back: BedsideScores = serde_json::from_value(json).unwrap();
        assert_eq!(back, scores);
    }

    #[test]
    fn discriminants_are_rounded_to_the_coefficients_four_decimals() {
        assert_eq!(round_to_coefficient_precision(-7.166770000000001), -7.1668);
        assert_eq!(round_to_coefficient_precision(7.935199999999999), 7.9352);
        assert_eq!(round_to_coefficient_precision(0.00004), 0.0);
    }

    #[test]
    fn display_reads_as_a_sentence() {
        let scores = BedsideScores::compute(&borderline());
        assert_eq!(
            scores.wilson.to_string(),
            "Wilson risk sum: 4 / 10 (threshold ≥ 4): predicts difficult intubation"
        );
    }
}

#[cfg(test)]
mod properties {
    use super::*;
    use crate::domain::consultation::{BedsideMeasurements, History, UpperLipBiteClass};
    use proptest::prelude::*;

    fn severity() -> impl Strategy<Value = Severity> {
        prop_oneof![
            Just(Severity::Normal),
            Just(Severity::Moderate),
            Just(Severity::Severe)
        ]
    }

    fn subluxation() -> impl Strategy<Value = MandibularSubluxation> {
        prop_oneof![
            Just(MandibularSubluxation::BeyondUpperIncisors),
            Just(MandibularSubluxation::EdgeToEdge),
            Just(MandibularSubluxation::BehindUpperIncisors),
        ]
    }

    fn mallampati() -> impl Strategy<Value = MallampatiClass> {
        (1i64..=4).prop_map(|n| MallampatiClass::try_from(n).expect("1..=4 is a class"))
    }

    fn history() -> impl Strategy<Value = PreviousDifficultIntubation> {
        prop_oneof![
            Just(PreviousDifficultIntubation::None),
            Just(PreviousDifficultIntubation::Questionable),
            Just(PreviousDifficultIntubation::Definite),
        ]
    }

    /// Any complete assessment inside the validation bounds of `consultation.rs`.
    fn assessment() -> impl Strategy<Value = BedsideAssessment> {
        (
            (
                50.0..=250.0f64,
                2.0..=500.0f64,
                history(),
                any::<bool>(),
                any::<bool>(),
            ),
            (
                mallampati(),
                1.0..=15.0f64,
                0.0..=8.0f64,
                subluxation(),
                0.0..=180.0f64,
            ),
            (15.0..=80.0f64, 1.0..=20.0f64, severity(), severity()),
        )
            .prop_map(
                |(
                    (height, weight, previous, diseases, symptoms),
                    (class, tmd, ig, slux, neck),
                    (nc, tsd, receding, buck),
                )| {
                    BedsideAssessment {
                        height_cm: Some(Centimetres(height)),
                        weight_kg: Some(Kilograms(weight)),
                        history: History {
                            previous_difficult_intubation: Some(previous),
                            diseases_associated_with_difficult_intubation: Some(diseases),
                            airway_pathology_symptoms: Some(symptoms),
                        },
                        measurements: BedsideMeasurements {
                            mallampati_class: Some(class),
                            thyromental_distance_cm: Some(Centimetres(tmd)),
                            interincisor_gap_cm: Some(Centimetres(ig)),
                            mandibular_subluxation: Some(slux),
                            head_neck_movement_deg: Some(Degrees(neck)),
                            upper_lip_bite_class: Some(UpperLipBiteClass::ClassI),
                            neck_circumference_cm: Some(Centimetres(nc)),
                            thyrosternal_distance_cm: Some(Centimetres(tsd)),
                            receding_mandible: Some(receding),
                            buck_teeth: Some(buck),
                        },
                    }
                },
            )
    }

    fn point_sums(a: &BedsideAssessment) -> [f64; 3] {
        let s = BedsideScores::compute(a);
        [&s.wilson, &s.arne, &s.el_ganzouri].map(|r| r.value().expect("complete input"))
    }

    proptest! {
        #[test]
        fn point_sums_stay_within_their_published_maxima(a in assessment()) {
            prop_assert_eq!(a.validate(), Ok(()));
            let [wilson, arne, el_ganzouri] = point_sums(&a);
            prop_assert!((0.0..=10.0).contains(&wilson));
            prop_assert!((0.0..=48.0).contains(&arne));
            prop_assert!((0.0..=12.0).contains(&el_ganzouri));
            for result in BedsideScores::compute(&a).all() {
                prop_assert!(result.value().is_some_and(f64::is_finite), "{}", result);
            }
        }

        /// A worse finding (shorter distances, smaller mouth opening, stiffer neck, heavier
        /// patient) never lowers a point sum, and moves each discriminant towards "difficult".
        #[test]
        fn worse_findings_never_make_a_score_look_easier(
            a in assessment(),
            shorter_tmd in 0.0..=5.0f64,
            smaller_gap in 0.0..=4.0f64,
            stiffer_neck in 0.0..=60.0f64,
            heavier in 0.0..=60.0f64,
        ) {
            let m = &a.measurements;
            let worse = BedsideAssessment {
                weight_kg: a.weight_kg.map(|Kilograms(kg)| Kilograms(kg + heavier)),
                measurements: BedsideMeasurements {
                    thyromental_distance_cm: m.thyromental_distance_cm.map(|Centimetres(cm)| Centimetres((cm - shorter_tmd).max(1.0))),
                    interincisor_gap_cm: m.interincisor_gap_cm.map(|Centimetres(cm)| Centimetres((cm - smaller_gap).max(0.0))),
                    head_neck_movement_deg: m.head_neck_movement_deg.map(|Degrees(d)| Degrees((d - stiffer_neck).max(0.0))),
                    ..m.clone()
                },
                ..a.clone()
            };
            for (before, after) in point_sums(&a).into_iter().zip(point_sums(&worse)) {
                prop_assert!(after >= before, "{} → {}", before, after);
            }
            let naguib = |x: &BedsideAssessment, f: fn(&BedsideAssessment) -> ScoreResult| f(x).value().expect("complete input");
            prop_assert!(naguib(&worse, naguib_i) <= naguib(&a, naguib_i) + 1e-9);
            prop_assert!(naguib(&worse, naguib_ii) >= naguib(&a, naguib_ii) - 1e-9);
        }
    }
}
