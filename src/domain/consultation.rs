//! One preoperative visit: body size, airway history and bedside measurements
//! (thesis chapter 2, section 2.2, whose tests the bedside scores of [`super::scores`] combine).
//!
//! Every measurement is optional: not every test is taken at every visit, and the scores say
//! which inputs they are missing instead of guessing.
//!
//! ## Physiological bounds used by validation
//! The bounds reject typing and unit errors (millimetres typed into a centimetre field, a weight
//! of 0), not rare anatomy; they are deliberately wider than any published normal range:
//! - height 50–250 cm (a term newborn to the tallest recorded adults);
//! - weight 2–500 kg (a newborn to beyond the heaviest bariatric patients anaesthetised);
//! - thyromental distance 1–15 cm (adult normal > 6.5 cm, Patil; 15 cm ≈ 2× the normal mean);
//! - interincisor gap 0–8 cm (0 = mouth cannot open, e.g. trismus or wired jaw; adult maximal
//!   opening is about 5–6 cm);
//! - neck circumference 15–80 cm (infant to severe obesity; adult mean 35–40 cm);
//! - thyrosternal distance 1–20 cm (adult normal > 6.5 cm);
//! - head-and-neck movement 0–180° (a fused spine to beyond the ~165° maximal normal range);
//! - age 0–130 years.

use chrono::NaiveDate;
use serde::{Deserialize, Deserializer, Serialize};

use super::patient::{age_in_years, MAX_AGE_YEARS};
use super::units::{body_mass_index, Centimetres, Degrees, Kilograms};
use super::validation::{join, ValidationErrors};

/// JSON field names, shared by the serde representation, validation messages and the
/// "incomplete: needs …" lists of the scores so that all three always agree.
pub mod field {
    pub const HEIGHT: &str = "height_cm";
    pub const WEIGHT: &str = "weight_kg";
    pub const PREVIOUS_DIFFICULT_INTUBATION: &str = "history.previous_difficult_intubation";
    pub const DISEASES: &str = "history.diseases_associated_with_difficult_intubation";
    pub const AIRWAY_SYMPTOMS: &str = "history.airway_pathology_symptoms";
    pub const MALLAMPATI: &str = "measurements.mallampati_class";
    pub const THYROMENTAL: &str = "measurements.thyromental_distance_cm";
    pub const INTERINCISOR: &str = "measurements.interincisor_gap_cm";
    pub const SUBLUXATION: &str = "measurements.mandibular_subluxation";
    pub const HEAD_NECK: &str = "measurements.head_neck_movement_deg";
    pub const UPPER_LIP_BITE: &str = "measurements.upper_lip_bite_class";
    pub const NECK_CIRCUMFERENCE: &str = "measurements.neck_circumference_cm";
    pub const THYROSTERNAL: &str = "measurements.thyrosternal_distance_cm";
    pub const RECEDING_MANDIBLE: &str = "measurements.receding_mandible";
    pub const BUCK_TEETH: &str = "measurements.buck_teeth";

    /// The consultation form's label of a field, for messages a clinician reads ("needs
    /// Weight, Head and neck movement"); an unknown path is returned unchanged.
    pub fn label(path: &str) -> &str {
        match path {
            HEIGHT => "Height",
            WEIGHT => "Weight",
            PREVIOUS_DIFFICULT_INTUBATION => "Previous difficult intubation",
            DISEASES => "Diseases associated with DI",
            AIRWAY_SYMPTOMS => "Symptoms of airway pathology",
            MALLAMPATI => "Modified Mallampati",
            THYROMENTAL => "Thyromental distance",
            INTERINCISOR => "Interincisor gap",
            SUBLUXATION => "Mandibular subluxation",
            HEAD_NECK => "Head and neck movement",
            UPPER_LIP_BITE => "Upper lip bite test",
            NECK_CIRCUMFERENCE => "Neck circumference",
            THYROSTERNAL => "Thyrosternal distance",
            RECEDING_MANDIBLE => "Receding mandible",
            BUCK_TEETH => "Buck teeth",
            other => other,
        }
    }
}

/// Modified Mallampati class (Samsoon and Young 1987; thesis section 2.2.2), 1 = soft palate,
/// fauces, uvula and pillars visible … 4 = soft palate not visible. JSON: the integer 1–4.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "i64", into = "u8")]
pub enum MallampatiClass {
    Class1,
    Class2,
    Class3,
    Class4,
}

impl MallampatiClass {
    /// The class number 1–4, as the Naguib discriminant functions use it (section 2.2.6).
    pub fn number(self) -> u8 {
        match self {
            MallampatiClass::Class1 => 1,
            MallampatiClass::Class2 => 2,
            MallampatiClass::Class3 => 3,
            MallampatiClass::Class4 => 4,
        }
    }
}

/// A number that is not a modified Mallampati class.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("must be 1, 2, 3 or 4, got {0}")]
pub struct NotAMallampatiClass(pub i64);

impl TryFrom<i64> for MallampatiClass {
    type Error = NotAMallampatiClass;
    fn try_from(number: i64) -> Result<Self, Self::Error> {
        match number {
            1 => Ok(MallampatiClass::Class1),
            2 => Ok(MallampatiClass::Class2),
            3 => Ok(MallampatiClass::Class3),
            4 => Ok(MallampatiClass::Class4),
            other => Err(NotAMallampatiClass(other)),
        }
    }
}

impl From<MallampatiClass> for u8 {
    fn from(class: MallampatiClass) -> u8 {
        class.number()
    }
}

/// Maximal forward protrusion of the lower incisors relative to the upper incisors
/// ("SLux" of thesis Tables 2.3 and 2.4): > 0, = 0 or < 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MandibularSubluxation {
    /// SLux > 0: lower incisors can be brought in front of the upper incisors.
    BeyondUpperIncisors,
    /// SLux = 0: at best edge to edge.
    EdgeToEdge,
    /// SLux < 0: lower incisors stay behind the upper incisors.
    BehindUpperIncisors,
}

/// Upper lip bite test class (Khan et al. 2003; thesis section 2.2.3). JSON: "I", "II", "III".
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum UpperLipBiteClass {
    /// Lower incisors bite the upper lip above the vermilion line.
    #[serde(rename = "I")]
    ClassI,
    /// Lower incisors bite the upper lip below the vermilion line.
    #[serde(rename = "II")]
    ClassII,
    /// Lower incisors cannot bite the upper lip (predicts difficult laryngoscopy).
    #[serde(rename = "III")]
    ClassIII,
}

/// Normal / moderate / severe grading of receding mandible and buck teeth (thesis Table 2.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Severity {
    Normal,
    Moderate,
    Severe,
}

/// History of a previous difficult intubation. El-Ganzouri et al. (1996) distinguish a
/// questionable from a definite history; Arné's "previous knowledge of difficult intubation"
/// (Table 2.4) counts only a definite one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PreviousDifficultIntubation {
    None,
    Questionable,
    Definite,
}

/// Generates `deserialize_with` functions that prefix any error with the field's JSON path, so
/// that a bad value names its field even when its type is shared by several fields (e.g.
/// `Severity` for both `receding_mandible` and `buck_teeth`). serde_json keeps the line and
/// column of the original error.
macro_rules! deserialize_naming_field {
    ($($function:ident: $ty:ty => $path:expr;)*) => {$(
        fn $function<'de, D: Deserializer<'de>>(deserializer: D) -> Result<Option<$ty>, D::Error> {
            Option::<$ty>::deserialize(deserializer)
                .map_err(|error| serde::de::Error::custom(format_args!("{}: {error}", $path)))
        }
    )*};
}

deserialize_naming_field! {
    height_cm: Centimetres => field::HEIGHT;
    weight_kg: Kilograms => field::WEIGHT;
    previous_difficult_intubation: PreviousDifficultIntubation => field::PREVIOUS_DIFFICULT_INTUBATION;
    diseases: bool => field::DISEASES;
    airway_symptoms: bool => field::AIRWAY_SYMPTOMS;
    mallampati_class: MallampatiClass => field::MALLAMPATI;
    thyromental_distance: Centimetres => field::THYROMENTAL;
    interincisor_gap: Centimetres => field::INTERINCISOR;
    mandibular_subluxation: MandibularSubluxation => field::SUBLUXATION;
    head_neck_movement: Degrees => field::HEAD_NECK;
    upper_lip_bite_class: UpperLipBiteClass => field::UPPER_LIP_BITE;
    neck_circumference: Centimetres => field::NECK_CIRCUMFERENCE;
    thyrosternal_distance: Centimetres => field::THYROSTERNAL;
    receding_mandible: Severity => field::RECEDING_MANDIBLE;
    buck_teeth: Severity => field::BUCK_TEETH;
}

/// History items used by the Arné and El-Ganzouri scores (thesis Table 2.4). `None` = not asked.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct History {
    #[serde(default, deserialize_with = "previous_difficult_intubation")]
    pub previous_difficult_intubation: Option<PreviousDifficultIntubation>,
    /// Diseases associated with difficult intubation (e.g. acromegaly, rheumatoid arthritis of
    /// the cervical spine, ankylosing spondylitis, diabetes with stiff joints).
    #[serde(default, deserialize_with = "diseases")]
    pub diseases_associated_with_difficult_intubation: Option<bool>,
    /// Clinical symptoms of airway pathology (dysphagia, dysphonia, dyspnoea, stridor).
    #[serde(default, deserialize_with = "airway_symptoms")]
    pub airway_pathology_symptoms: Option<bool>,
}

/// Bedside airway measurements of one visit (thesis section 2.2). `None` = not measured.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BedsideMeasurements {
    #[serde(default, deserialize_with = "mallampati_class")]
    pub mallampati_class: Option<MallampatiClass>,
    /// Thyroid notch to chin tip, head fully extended (Patil–Aldreti, section 2.2.1).
    #[serde(default, deserialize_with = "thyromental_distance")]
    pub thyromental_distance_cm: Option<Centimetres>,
    /// Distance between upper and lower incisors, mouth fully open ("IG").
    #[serde(default, deserialize_with = "interincisor_gap")]
    pub interincisor_gap_cm: Option<Centimetres>,
    #[serde(default, deserialize_with = "mandibular_subluxation")]
    pub mandibular_subluxation: Option<MandibularSubluxation>,
    /// Maximal range of head-and-neck flexion–extension.
    #[serde(default, deserialize_with = "head_neck_movement")]
    pub head_neck_movement_deg: Option<Degrees>,
    #[serde(default, deserialize_with = "upper_lip_bite_class")]
    pub upper_lip_bite_class: Option<UpperLipBiteClass>,
    #[serde(default, deserialize_with = "neck_circumference")]
    pub neck_circumference_cm: Option<Centimetres>,
    /// Thyroid notch to the upper border of the manubrium, head fully extended.
    #[serde(default, deserialize_with = "thyrosternal_distance")]
    pub thyrosternal_distance_cm: Option<Centimetres>,
    #[serde(default, deserialize_with = "receding_mandible")]
    pub receding_mandible: Option<Severity>,
    #[serde(default, deserialize_with = "buck_teeth")]
    pub buck_teeth: Option<Severity>,
}

/// Everything the five bedside scores read: body size, history and measurements.
/// This is also the JSON document that `airway-booth scores --json FILE` reads; every field
/// may be omitted or `null` (not measured), unknown fields are refused. Example
/// (`src/domain/assessment_example.json`, scored by hand in the tests of this module):
///
#[doc = concat!("```json\n", include_str!("assessment_example.json"), "```")]
///
/// Enumerations: `previous_difficult_intubation` none | questionable | definite;
/// `mandibular_subluxation` beyond_upper_incisors | edge_to_edge | behind_upper_incisors;
/// `upper_lip_bite_class` I | II | III; `receding_mandible`, `buck_teeth` normal | moderate |
/// severe; `mallampati_class` 1–4.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BedsideAssessment {
    #[serde(default, deserialize_with = "height_cm")]
    pub height_cm: Option<Centimetres>,
    #[serde(default, deserialize_with = "weight_kg")]
    pub weight_kg: Option<Kilograms>,
    #[serde(default)]
    pub history: History,
    #[serde(default)]
    pub measurements: BedsideMeasurements,
}

/// One preoperative consultation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Consultation {
    pub visit_date: NaiveDate,
    /// Anaesthetist who examined the patient.
    pub operator: String,
    /// Age stated by the patient, used only when the date of birth is unknown.
    pub stated_age_years: Option<u32>,
    pub dentures: Option<bool>,
    pub beard: Option<bool>,
    pub assessment: BedsideAssessment,
}

impl BedsideAssessment {
    /// Body mass index in kg/m², when both weight and height are known.
    pub fn body_mass_index(&self) -> Option<f64> {
        body_mass_index(self.weight_kg?, self.height_cm?)
    }

    /// Checks every present value against the bounds in the module documentation.
    pub fn validate(&self) -> Result<(), ValidationErrors> {
        let mut errors = ValidationErrors::default();
        self.collect_problems("", &mut errors);
        errors.into_result()
    }

    pub(crate) fn collect_problems(&self, prefix: &str, errors: &mut ValidationErrors) {
        let at = |name: &str| join(prefix, name);
        let m = &self.measurements;
        let lengths = [
            (field::HEIGHT, self.height_cm, 50.0, 250.0),
            (field::THYROMENTAL, m.thyromental_distance_cm, 1.0, 15.0),
            (field::INTERINCISOR, m.interincisor_gap_cm, 0.0, 8.0),
            (
                field::NECK_CIRCUMFERENCE,
                m.neck_circumference_cm,
                15.0,
                80.0,
            ),
            (field::THYROSTERNAL, m.thyrosternal_distance_cm, 1.0, 20.0),
        ];
        for (name, value, min, max) in lengths {
            if let Some(Centimetres(cm)) = value {
                errors.check_range(&at(name), cm, min, max, "cm");
            }
        }
        if let Some(Kilograms(kg)) = self.weight_kg {
            errors.check_range(&at(field::WEIGHT), kg, 2.0, 500.0, "kg");
        }
        if let Some(Degrees(deg)) = m.head_neck_movement_deg {
            errors.check_range(&at(field::HEAD_NECK), deg, 0.0, 180.0, "degrees");
        }
    }
}

impl Consultation {
    /// Age at the visit: derived from the date of birth when it is known, otherwise the age
    /// the patient stated. `None` when neither is available (or the visit predates the birth,
    /// which validation rejects).
    pub fn age_at_visit(&self, date_of_birth: Option<NaiveDate>) -> Option<u32> {
        match date_of_birth {
            Some(birth) => age_in_years(birth, self.visit_date),
            None => self.stated_age_years,
        }
    }

    /// Validates the consultation against the patient's date of birth (when known): field
    /// bounds, a visit before birth, and a stated age that contradicts the birth date.
    pub fn validate(&self, date_of_birth: Option<NaiveDate>) -> Result<(), ValidationErrors> {
        let mut errors = ValidationErrors::default();
        self.collect_problems("consultation", date_of_birth, &mut errors);
        errors.into_result()
    }

    pub(crate) fn collect_problems(
        &self,
        prefix: &str,
        date_of_birth: Option<NaiveDate>,
        errors: &mut ValidationErrors,
    ) {
        errors.check_not_blank(&join(prefix, "operator"), &self.operator);
        if let Some(stated) = self.stated_age_years {
            errors.check_count(&join(prefix, "stated_age_years"), stated, 0, MAX_AGE_YEARS);
        }
        if let Some(birth) = date_of_birth {
            match age_in_years(birth, self.visit_date) {
                None => errors.push(
                    join(prefix, "visit_date"),
                    format!("{} is before the date of birth {birth}", self.visit_date),
                ),
                Some(derived) => {
                    if derived > MAX_AGE_YEARS {
                        errors.push(
                            join(prefix, "visit_date"),
                            format!("gives an age of {derived} years, above {MAX_AGE_YEARS}"),
                        );
                    }
                    if let Some(stated) = self.stated_age_years {
                        if stated != derived {
                            errors.push(
                                join(prefix, "stated_age_years"),
                                format!(
                                    "{stated} disagrees with the age {derived} derived from the date of birth {birth}"
                                ),
                            );
                        }
                    }
                }
            }
        }
        self.assessment
            .collect_problems(&join(prefix, "assessment"), errors);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn date(y: i32, m: u32, d: u32) -> NaiveDate {
        NaiveDate::from_ymd_opt(y, m, d).unwrap()
    }

    fn consultation() -> Consultation {
        Consultation {
            visit_date: date(2016, 4, 12),
            operator: "Dr Martin".into(),
            stated_age_years: None,
            dentures: Some(false),
            beard: Some(true),
            assessment: BedsideAssessment {
                height_cm: Some(Centimetres(178.0)),
                weight_kg: Some(Kilograms(82.0)),
                history: History::default(),
                measurements: BedsideMeasurements {
                    mallampati_class: Some(MallampatiClass::Class2),
                    thyromental_distance_cm: Some(Centimetres(7.5)),
                    ..BedsideMeasurements::default()
                },
            },
        }
    }

    #[test]
    fn a_plausible_consultation_is_valid() {
        assert_eq!(consultation().validate(Some(date(1960, 1, 1))), Ok(()));
    }

    #[test]
    fn visit_before_birth_is_rejected() {
        let errors = consultation().validate(Some(date(2017, 1, 1))).unwrap_err();
        assert_eq!(errors.fields(), ["consultation.visit_date"]);
    }

    #[test]
    fn age_is_derived_from_birth_date_and_falls_back_to_stated_age() {
        let mut c = consultation();
        // 1960-06-01 → 2016-04-12: the 2016 birthday has not come yet, 55 years.
        assert_eq!(c.age_at_visit(Some(date(1960, 6, 1))), Some(55));
        assert_eq!(c.age_at_visit(None), None);
        c.stated_age_years = Some(54);
        assert_eq!(c.age_at_visit(None), Some(54));
        let errors = c.validate(Some(date(1960, 6, 1))).unwrap_err();
        assert_eq!(errors.fields(), ["consultation.stated_age_years"]);
    }

    #[test]
    fn out_of_range_values_are_all_reported_at_once() {
        let mut c = consultation();
        c.operator = " ".into();
        let a = &mut c.assessment;
        a.height_cm = Some(Centimetres(251.0));
        a.weight_kg = Some(Kilograms(0.0));
        a.measurements.thyromental_distance_cm = Some(Centimetres(-6.0));
        a.measurements.interincisor_gap_cm = Some(Centimetres(45.0)); // millimetres typed as cm
        a.measurements.neck_circumference_cm = Some(Centimetres(f64::INFINITY));
        a.measurements.thyrosternal_distance_cm = Some(Centimetres(0.5));
        a.measurements.head_neck_movement_deg = Some(Degrees(-5.0));
        let errors = c.validate(None).unwrap_err();
        assert_eq!(
            errors.fields(),
            [
                "consultation.operator",
                "consultation.assessment.height_cm",
                "consultation.assessment.measurements.thyromental_distance_cm",
                "consultation.assessment.measurements.interincisor_gap_cm",
                "consultation.assessment.measurements.neck_circumference_cm",
                "consultation.assessment.measurements.thyrosternal_distance_cm",
                "consultation.assessment.weight_kg",
                "consultation.assessment.measurements.head_neck_movement_deg",
            ]
        );
        assert_eq!(
            errors.problem_for("consultation.assessment.height_cm"),
            Some("must be between 50 and 250 cm, got 251 cm")
        );
    }

    #[test]
    fn bounds_are_inclusive() {
        let mut a = BedsideAssessment {
            height_cm: Some(Centimetres(50.0)),
            weight_kg: Some(Kilograms(2.0)),
            ..BedsideAssessment::default()
        };
        a.measurements.interincisor_gap_cm = Some(Centimetres(0.0));
        a.measurements.head_neck_movement_deg = Some(Degrees(180.0));
        assert_eq!(a.validate(), Ok(()));
        a.height_cm = Some(Centimetres(49.9));
        assert_eq!(a.validate().unwrap_err().fields(), ["height_cm"]);
    }

    #[test]
    fn bmi_is_derived_only_from_both_values() {
        let c = consultation();
        // 82 / 1.78² = 82 / 3.1684 = 25.880…
        let bmi = c.assessment.body_mass_index().unwrap();
        assert!((bmi - 25.880).abs() < 1e-3, "{bmi}");
        let mut a = c.assessment.clone();
        a.height_cm = None;
        assert_eq!(a.body_mass_index(), None);
    }

    #[test]
    fn assessment_json_uses_unit_names_and_rejects_typos() {
        let json = r#"{
            "height_cm": 170, "weight_kg": 95.5,
            "history": {"previous_difficult_intubation": "questionable"},
            "measurements": {"mallampati_class": 3, "mandibular_subluxation": "edge_to_edge",
                             "upper_lip_bite_class": "II", "receding_mandible": "moderate"}
        }"#;
        let a: BedsideAssessment = serde_json::from_str(json).unwrap();
        assert_eq!(a.weight_kg, Some(Kilograms(95.5)));
        assert_eq!(
            a.measurements.mallampati_class,
            Some(MallampatiClass::Class3)
        );
        assert_eq!(
            a.measurements.upper_lip_bite_class,
            Some(UpperLipBiteClass::ClassII)
        );
        assert_eq!(
            a.history.previous_difficult_intubation,
            Some(PreviousDifficultIntubation::Questionable)
        );

        let typo = r#"{"measurements": {"thyromental_distanse_cm": 6}}"#;
        let error = serde_json::from_str::<BedsideAssessment>(typo).unwrap_err();
        assert!(
            error
                .to_string()
                .contains("unknown field `thyromental_distanse_cm`"),
            "{error}"
        );
    }

    #[test]
    fn documented_example_is_scored_as_worked_by_hand() {
        let a: BedsideAssessment =
            serde_json::from_str(include_str!("assessment_example.json")).unwrap();
        assert_eq!(a.validate(), Ok(()));
        let scores = crate::domain::BedsideScores::compute(&a);
        // Wilson: 102 kg → 1, 95° → 1, IG 3.8 cm < 5 with SLux = 0 → 1, mandible normal → 0,
        // buck teeth moderate → 1: 4 (≥ 4, difficult).
        assert_eq!(scores.wilson.value(), Some(4.0));
        // Arné: questionable history → 0, no disease, no symptom, IG 3.5–5 with SLux = 0 → 3,
        // TMD 6.2 < 6.5 → 4, 95° → 2, class 3 → 6: 15 (> 11, difficult).
        assert_eq!(scores.arne.value(), Some(15.0));
        // Naguib I: 4.9504 + 1.1003·6.5 − 2.6076·3 + 0.9684·6.2 − 0.3966·44 = −7.16677,
        // reported to the coefficients' four decimals: −7.1668.
        assert!((scores.naguib_i.value().unwrap() - -7.1668).abs() < 1e-9);
        // Naguib II: 0.2262 − 0.4621·6.2 + 2.5516·3 − 1.1461·3.8 + 0.0433·168 = 7.9352.
        assert!((scores.naguib_ii.value().unwrap() - 7.9352).abs() < 1e-9);
        // El-Ganzouri: IG < 4 → 1, TMD 6.0–6.5 → 1, class 3 → 2, 95° > 90 → 0, cannot
        // prognath → 1, 90–110 kg → 1, questionable history → 1: 7 (≥ 4, difficult).
        assert_eq!(scores.el_ganzouri.value(), Some(7.0));
        assert!(scores
            .all()
            .iter()
            .all(|s| s.predicts_difficult() == Some(true)));
    }

    #[test]
    fn mallampati_outside_1_to_4_is_rejected_naming_the_field() {
        for bad in ["0", "5", "-1", "300"] {
            let json = format!(r#"{{"measurements": {{"mallampati_class": {bad}}}}}"#);
            let error = serde_json::from_str::<BedsideAssessment>(&json).unwrap_err();
            assert!(
                error
                    .to_string()
                    .contains("measurements.mallampati_class: must be 1, 2, 3 or 4"),
                "{bad}: {error}"
            );
        }
    }

    #[test]
    fn a_bad_value_of_a_shared_type_names_its_own_field_and_position() {
        let json = "{\"measurements\": {\n  \"receding_mandible\": \"normal\",\n  \"buck_teeth\": \"mild\"}}";
        let error = serde_json::from_str::<BedsideAssessment>(json)
            .unwrap_err()
            .to_string();
        assert!(
            error.starts_with("measurements.buck_teeth: unknown variant `mild`"),
            "{error}"
        );
        assert!(error.contains("line 3"), "{error}");
        for (json, path) in [
            (r#"{"weight_kg": "80"}"#, "weight_kg: invalid type"),
            (
                r#"{"history": {"airway_pathology_symptoms": "yes"}}"#,
                "history.airway_pathology_symptoms: invalid type",
            ),
            (
                r#"{"measurements": {"mandibular_subluxation": "positive"}}"#,
                "measurements.mandibular_subluxation: unknown variant",
            ),
            (
                r#"{"measurements": {"upper_lip_bite_class": "IV"}}"#,
                "measurements.upper_lip_bite_class: unknown variant",
            ),
            (
                r#"{"measurements": {"mallampati_class": "3"}}"#,
                "measurements.mallampati_class: invalid type",
            ),
        ] {
            let error = serde_json::from_str::<BedsideAssessment>(json)
                .unwrap_err()
                .to_string();
            assert!(error.starts_with(path), "{json}: {error}");
        }
    }

    #[test]
    fn json_round_trip_keeps_every_field() {
        let c = consultation();
        let text = serde_json::to_string(&c).unwrap();
        let back: Consultation = serde_json::from_str(&text).unwrap();
        assert_eq!(back, c);
    }
}

#[cfg(test)]
mod properties {
    use super::*;
    use proptest::prelude::*;

    /// (JSON field, lower bound, upper bound, setter) for every bounded measurement.
    type Setter = fn(&mut BedsideAssessment, f64);
    const BOUNDED: [(&str, f64, f64, Setter); 7] = [
        (field::HEIGHT, 50.0, 250.0, |a, v| {
            a.height_cm = Some(Centimetres(v))
        }),
        (field::WEIGHT, 2.0, 500.0, |a, v| {
            a.weight_kg = Some(Kilograms(v))
        }),
        (field::THYROMENTAL, 1.0, 15.0, |a, v| {
            a.measurements.thyromental_distance_cm = Some(Centimetres(v))
        }),
        (field::INTERINCISOR, 0.0, 8.0, |a, v| {
            a.measurements.interincisor_gap_cm = Some(Centimetres(v))
        }),
        (field::NECK_CIRCUMFERENCE, 15.0, 80.0, |a, v| {
            a.measurements.neck_circumference_cm = Some(Centimetres(v))
        }),
        (field::THYROSTERNAL, 1.0, 20.0, |a, v| {
            a.measurements.thyrosternal_distance_cm = Some(Centimetres(v))
        }),
        (field::HEAD_NECK, 0.0, 180.0, |a, v| {
            a.measurements.head_neck_movement_deg = Some(Degrees(v))
        }),
    ];

    proptest! {
        #[test]
        fn a_value_outside_its_bounds_is_rejected_naming_exactly_that_field(
            which in 0..BOUNDED.len(),
            below in any::<bool>(),
            distance in 1e-6..1e6f64,
        ) {
            let (name, min, max, set) = BOUNDED[which];
            let mut a = BedsideAssessment::default();
            set(&mut a, if below { min - distance } else { max + distance });
            let errors = a.validate().unwrap_err();
            prop_assert_eq!(errors.fields(), vec![name]);
        }

        #[test]
        fn a_value_inside_its_bounds_is_accepted(which in 0..BOUNDED.len(), fraction in 0.0..=1.0f64) {
            let (_, min, max, set) = BOUNDED[which];
            let mut a = BedsideAssessment::default();
            set(&mut a, min + fraction * (max - min));
            prop_assert_eq!(a.validate(), Ok(()));
        }
    }
}
