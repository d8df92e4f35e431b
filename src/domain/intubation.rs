//! The intubation record entered after the operation, and Adnet's Intubation Difficulty Scale
//! (thesis section 2.1.2, Tables 2.1 and 2.2; Adnet et al. 1997).
//!
//! Fields that the IDS needs are optional because, as the thesis reports (section 4.3.3), the
//! ground-truth form is often left incomplete: only 34.4 % of its patients had a computable IDS
//! and 51.4 % a laryngoscopic grade. [`IntubationRecord::ids`] names what is missing instead of
//! assuming the ideal value.

use chrono::{NaiveDate, NaiveTime, Timelike};
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::collections::HashSet;
use std::fmt;

use super::validation::{join, ValidationError, ValidationErrors};

/// JSON names of the record's fields, used in validation messages and "needs …" lists.
pub mod field {
    pub const ATTEMPTS: &str = "attempts";
    pub const OPERATORS: &str = "operators";
    pub const ALTERNATIVE_TECHNIQUES: &str = "alternative_techniques";
    pub const CORMACK_LEHANE: &str = "cormack_lehane_grade";
    pub const LIFTING_FORCE: &str = "lifting_force";
    pub const LARYNGEAL_PRESSURE: &str = "laryngeal_pressure";
    pub const VOCAL_CORDS: &str = "vocal_cords";
    pub const ACCESSORIES: &str = "accessories";
    pub const BLADE_SIZE: &str = "blade.size";
    pub const TRAINING_YEARS: &str = "intubator_training_years";
    pub const AIRWAY_INJURIES: &str = "airway_injuries";
    pub const INTUBATION_DATE: &str = "intubation_date";
    pub const INTUBATION_TIME: &str = "intubation_time";
    pub const INTUBATOR: &str = "intubator";
    pub const BLIND_SUCCESS: &str = "blind_intubation_success";
    pub const IMPOSSIBLE: &str = "impossible_intubation";
    pub const MASK_VENTILATION: &str = "mask_ventilation";
    pub const BLADE: &str = "blade";
    pub const NOTES: &str = "notes";

    /// The ground-truth form's label for a field, so that what a clinician reads ("needs
    /// Number of operators") uses the words on the form, never the JSON path. Accepts the
    /// bare name or the `intubation.` path; an unknown name is returned unchanged.
    pub fn label(name: &str) -> &str {
        match name.strip_prefix("intubation.").unwrap_or(name) {
            ATTEMPTS => "Number of attempts",
            OPERATORS => "Number of operators",
            ALTERNATIVE_TECHNIQUES => "Alternative techniques",
            CORMACK_LEHANE => "Cormack\u{2013}Lehane grade",
            LIFTING_FORCE => "Lifting force",
            LARYNGEAL_PRESSURE => "Laryngeal pressure",
            VOCAL_CORDS => "Vocal cords",
            ACCESSORIES => "Accessories",
            BLADE | "blade.kind" => "Blade",
            BLADE_SIZE => "Blade size",
            TRAINING_YEARS => "Intubator's years of training",
            AIRWAY_INJURIES => "Injuries",
            INTUBATION_DATE => "Intubation date",
            INTUBATION_TIME => "Intubation time",
            INTUBATOR => "Intubator",
            BLIND_SUCCESS => "Blind intubation success",
            IMPOSSIBLE => "Impossible intubation",
            MASK_VENTILATION => "Mask ventilation",
            NOTES => "Notes",
            _ => name,
        }
    }

    /// "needs Number of operators, Lifting force": the missing fields in the form's words.
    pub fn needs(names: &[&str]) -> String {
        let labels: Vec<&str> = names.iter().map(|name| label(name)).collect();
        format!("needs {}", labels.join(", "))
    }
}

/// One item of Adnet's scale as Table 2.1 states it: the symbol, the record field it reads
/// and the rule printed beside the field on the form.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AdnetItem {
    pub symbol: &'static str,
    pub field: &'static str,
    pub rule: &'static str,
}

/// The seven items N1…N7 of Table 2.1, in the table's order.
pub const ADNET_ITEMS: [AdnetItem; 7] = [
    AdnetItem {
        symbol: "N1",
        field: field::ATTEMPTS,
        rule: "Every additional attempt adds 1 pt",
    },
    AdnetItem {
        symbol: "N2",
        field: field::OPERATORS,
        rule: "Every additional operator adds 1 pt",
    },
    AdnetItem {
        symbol: "N3",
        field: field::ALTERNATIVE_TECHNIQUES,
        rule: "Each alternative technique adds 1 pt",
    },
    AdnetItem {
        symbol: "N4",
        field: field::CORMACK_LEHANE,
        rule: "Cormack grade \u{2212} 1 for the first oral attempt; successful blind intubation: N4 = 0",
    },
    AdnetItem {
        symbol: "N5",
        field: field::LIFTING_FORCE,
        rule: "Normal: 0, increased: 1",
    },
    AdnetItem {
        symbol: "N6",
        field: field::LARYNGEAL_PRESSURE,
        rule: "Not applied: 0, applied: 1; Sellick's manoeuvre adds no points",
    },
    AdnetItem {
        symbol: "N7",
        field: field::VOCAL_CORDS,
        rule: "Abduction: 0, adduction: 1",
    },
];

/// Cormack–Lehane grade of the laryngoscopic view at the first oral attempt, with Yentis and
/// Lee's split of grade 2 (thesis section 2.1.1). JSON: "1", "2a", "2b", "3" or "4".
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum CormackLehane {
    Grade1,
    Grade2a,
    Grade2b,
    Grade3,
    Grade4,
}

impl CormackLehane {
    /// The original (unsplit) grade 1–4: 2a and 2b are both grade 2.
    pub fn grade(self) -> u8 {
        match self {
            CormackLehane::Grade1 => 1,
            CormackLehane::Grade2a | CormackLehane::Grade2b => 2,
            CormackLehane::Grade3 => 3,
            CormackLehane::Grade4 => 4,
        }
    }

    /// Grade III or IV: the classical definition of a difficult laryngoscopy.
    pub fn is_difficult_laryngoscopy(self) -> bool {
        self.grade() >= 3
    }

    pub fn as_str(self) -> &'static str {
        match self {
            CormackLehane::Grade1 => "1",
            CormackLehane::Grade2a => "2a",
            CormackLehane::Grade2b => "2b",
            CormackLehane::Grade3 => "3",
            CormackLehane::Grade4 => "4",
        }
    }

    /// Parses "1", "2a", "2b", "3", "4" (case-insensitive). An unsplit "2" is refused: the
    /// split matters for grading and cannot be recovered afterwards.
    pub fn parse(text: &str) -> Result<Self, ValidationError> {
        match text.trim().to_ascii_lowercase().as_str() {
            "1" => Ok(CormackLehane::Grade1),
            "2a" => Ok(CormackLehane::Grade2a),
            "2b" => Ok(CormackLehane::Grade2b),
            "3" => Ok(CormackLehane::Grade3),
            "4" => Ok(CormackLehane::Grade4),
            _ => Err(ValidationError::new(
                join("intubation", field::CORMACK_LEHANE),
                format!("must be one of \"1\", \"2a\", \"2b\", \"3\", \"4\", got {text:?}"),
            )),
        }
    }
}

impl fmt::Display for CormackLehane {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl TryFrom<String> for CormackLehane {
    type Error = ValidationError;
    fn try_from(text: String) -> Result<Self, Self::Error> {
        CormackLehane::parse(&text)
    }
}

impl From<CormackLehane> for String {
    fn from(grade: CormackLehane) -> String {
        grade.as_str().to_owned()
    }
}

/// Lifting force applied during laryngoscopy (Table 2.1, N5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LiftingForce {
    Normal,
    Increased,
}

/// External laryngeal pressure (Table 2.1, N6). Sellick's manoeuvre (cricoid pressure against
/// aspiration) is recorded separately because Adnet gives it no point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LaryngealPressure {
    NotApplied,
    SellickOnly,
    Applied,
}

/// Vocal cord position at intubation (Table 2.1, N7). `NotVisible` (grade III/IV view, blind or
/// fibreoptic technique) adds no point: Adnet scores an observed adduction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VocalCords {
    Abducted,
    Adducted,
    NotVisible,
}

/// An alternative technique in Adnet's sense (N3): each distinct one adds one point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlternativeTechnique {
    PatientRepositioning,
    BladeChange,
    TubeChange,
    StyletAdded,
    BougieAdded,
    Videolaryngoscope,
    NasotrachealApproach,
    FibreopticIntubation,
    IntubatingLaryngealMask,
    RetrogradeIntubation,
    SurgicalAirway,
}

/// Equipment used during the intubation (descriptive; adds no IDS point by itself — a device
/// brought in after a failed attempt is entered as an [`AlternativeTechnique`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Accessory {
    ExternalLaryngealManipulation,
    Bougie,
    Stylet,
    Videolaryngoscope,
}

/// Airway injury observed after the intubation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AirwayInjury {
    Dental,
    Lip,
    Tongue,
    Pharyngeal,
    Laryngeal,
    Tracheal,
    Other,
}

/// Mask ventilation grade of Han et al. (2004): 1 ventilated by mask, 2 with an oral airway or
/// other adjuvant, 3 difficult (inadequate, unstable or two-person), 4 impossible.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MaskVentilationGrade {
    Easy,
    WithAdjuvant,
    Difficult,
    Impossible,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BladeKind {
    Macintosh,
    Miller,
    McCoy,
    Hyperangulated,
    Other,
}

/// Laryngoscope blade. Sizes 0–5 cover Macintosh and Miller adult and paediatric blades.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Blade {
    pub kind: BladeKind,
    pub size: u8,
}

/// What happened at intubation, entered after the operation. Records are versioned by the
/// store (a correction is a new version, never an overwrite).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntubationRecord {
    pub intubation_date: Option<NaiveDate>,
    /// Local time of the intubation, "HH:MM" in JSON.
    #[serde(default, with = "hh_mm")]
    pub intubation_time: Option<NaiveTime>,
    /// Who intubated (the operator of the first attempt); `intubator_training_years` is theirs.
    #[serde(default)]
    pub intubator: Option<String>,
    /// Number of laryngoscopies / tube insertion attempts (≥ 1).
    pub attempts: Option<u32>,
    /// Number of operators directly attempting the intubation (≥ 1, ≤ attempts).
    pub operators: Option<u32>,
    /// Alternative techniques used; `Some(vec![])` = none used, `None` = not recorded.
    pub alternative_techniques: Option<Vec<AlternativeTechnique>>,
    /// Grade of the first oral attempt.
    pub cormack_lehane_grade: Option<CormackLehane>,
    /// Successful blind (e.g. blind nasal) intubation: N4 = 0 whatever the oral view.
    #[serde(default)]
    pub blind_intubation_success: bool,
    pub lifting_force: Option<LiftingForce>,
    pub laryngeal_pressure: Option<LaryngealPressure>,
    pub vocal_cords: Option<VocalCords>,
    /// Intubation failed altogether: IDS = ∞ (Table 2.2).
    #[serde(default)]
    pub impossible_intubation: bool,
    pub mask_ventilation: Option<MaskVentilationGrade>,
    pub blade: Option<Blade>,
    pub intubator_training_years: Option<u32>,
    #[serde(default)]
    pub accessories: Vec<Accessory>,
    #[serde(default)]
    pub airway_injuries: Vec<AirwayInjury>,
    pub notes: Option<String>,
}

/// Intubation Difficulty Scale value: a sum of points, or ∞ for an impossible intubation.
/// Modelled as an enum so that "impossible" can never be confused with a large count.
/// JSON: the integer, or the string "impossible".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Ids {
    Points(u32),
    Impossible,
}

/// Degree of difficulty for an IDS value (thesis Table 2.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DifficultyDegree {
    /// IDS = 0.
    Easy,
    /// 0 < IDS ≤ 5.
    SlightDifficulty,
    /// 5 < IDS.
    ModerateToMajorDifficulty,
    /// IDS = ∞.
    Impossible,
}

impl Ids {
    /// Table 2.2.
    pub fn difficulty(self) -> DifficultyDegree {
        match self {
            Ids::Points(0) => DifficultyDegree::Easy,
            Ids::Points(1..=5) => DifficultyDegree::SlightDifficulty,
            Ids::Points(_) => DifficultyDegree::ModerateToMajorDifficulty,
            Ids::Impossible => DifficultyDegree::Impossible,
        }
    }

    /// IDS > 5, counting ∞ (the "difficult" half of the thesis 4.3.3 definition).
    pub fn exceeds_five(self) -> bool {
        match self {
            Ids::Points(points) => points > 5,
            Ids::Impossible => true,
        }
    }
}

impl fmt::Display for Ids {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Ids::Points(points) => write!(f, "{points}"),
            Ids::Impossible => f.write_str("impossible"),
        }
    }
}

impl Serialize for Ids {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        match self {
            Ids::Points(points) => serializer.serialize_u32(*points),
            Ids::Impossible => serializer.serialize_str("impossible"),
        }
    }
}

impl<'de> Deserialize<'de> for Ids {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Repr {
            Points(u32),
            Text(String),
        }
        match Repr::deserialize(deserializer)? {
            Repr::Points(points) => Ok(Ids::Points(points)),
            Repr::Text(text) if text == "impossible" => Ok(Ids::Impossible),
            Repr::Text(text) => Err(serde::de::Error::custom(format!(
                "IDS must be a non-negative integer or \"impossible\", got {text:?}"
            ))),
        }
    }
}

/// Upper bounds that reject typing errors: no intubation report in the literature approaches
/// 20 laryngoscopies or 10 operators, 0–5 covers every standard blade size, and a career
/// does not exceed 60 years.
const MAX_ATTEMPTS: u32 = 20;
const MAX_OPERATORS: u32 = 10;
const MAX_BLADE_SIZE: u8 = 5;
const MAX_TRAINING_YEARS: u32 = 60;

impl IntubationRecord {
    /// Adnet's IDS = N1 + … + N7 (thesis Table 2.1), or the names of the fields it needs.
    ///
    /// - N1 = attempts − 1; N2 = operators − 1; N3 = number of alternative techniques;
    /// - N4 = Cormack–Lehane grade − 1 for the first oral attempt, 2a and 2b both grade 2;
    ///   N4 = 0 after a successful blind intubation (the grade is then not needed);
    /// - N5 = 1 for an increased lifting force; N6 = 1 for external laryngeal pressure
    ///   (Sellick's manoeuvre adds nothing); N7 = 1 for adducted vocal cords;
    /// - an impossible intubation is IDS = ∞ whatever else was recorded.
    ///
    /// Assumes a validated record (attempts and operators ≥ 1); on an unvalidated zero the
    /// subtraction saturates at 0 rather than wrapping.
    pub fn ids(&self) -> Result<Ids, Vec<&'static str>> {
        if self.impossible_intubation {
            return Ok(Ids::Impossible);
        }
        let points = self.adnet_points();
        let missing: Vec<&'static str> = ADNET_ITEMS
            .iter()
            .zip(points)
            .filter(|(_, points)| points.is_none())
            .map(|(item, _)| item.field)
            .collect();
        if !missing.is_empty() {
            return Err(missing);
        }
        Ok(Ids::Points(
            points.into_iter().flatten().fold(0u32, u32::saturating_add),
        ))
    }

    /// The points of N1…N7 (Table 2.1, in [`ADNET_ITEMS`] order), `None` where the field an
    /// item needs is not recorded. The form shows them beside each field.
    pub fn adnet_points(&self) -> [Option<u32>; 7] {
        let n4 = if self.blind_intubation_success {
            Some(0)
        } else {
            self.cormack_lehane_grade
                .map(|grade| u32::from(grade.grade()) - 1)
        };
        [
            self.attempts.map(|attempts| attempts.saturating_sub(1)),
            self.operators.map(|operators| operators.saturating_sub(1)),
            self.alternative_techniques
                .as_ref()
                .map(|techniques| u32::try_from(techniques.len()).unwrap_or(u32::MAX)),
            n4,
            self.lifting_force
                .map(|force| u32::from(force == LiftingForce::Increased)),
            self.laryngeal_pressure
                .map(|pressure| u32::from(pressure == LaryngealPressure::Applied)),
            self.vocal_cords
                .map(|cords| u32::from(cords == VocalCords::Adducted)),
        ]
    }

    /// Checks counts, bounds and consistency; all problems at once, paths under `intubation.`.
    pub fn validate(&self) -> Result<(), ValidationErrors> {
        let mut errors = ValidationErrors::default();
        self.collect_problems("intubation", &mut errors);
        errors.into_result()
    }

    /// [`Self::validate`] plus the check that the intubation did not precede the preoperative
    /// consultation it follows (the same day is allowed: patients are often seen on the day
    /// of surgery).
    pub fn validate_after_visit(&self, visit_date: NaiveDate) -> Result<(), ValidationErrors> {
        let mut errors = ValidationErrors::default();
        self.collect_problems("intubation", &mut errors);
        if let Some(date) = self.intubation_date {
            if date < visit_date {
                errors.push(
                    "intubation.intubation_date",
                    format!("{date} is before the preoperative consultation of {visit_date}"),
                );
            }
        }
        errors.into_result()
    }

    pub(crate) fn collect_problems(&self, prefix: &str, errors: &mut ValidationErrors) {
        let at = |name: &str| join(prefix, name);
        if let Some(attempts) = self.attempts {
            errors.check_count(&at(field::ATTEMPTS), attempts, 1, MAX_ATTEMPTS);
        }
        if let Some(operators) = self.operators {
            errors.check_count(&at(field::OPERATORS), operators, 1, MAX_OPERATORS);
            if let Some(attempts) = self.attempts {
                if attempts >= 1 && operators > attempts {
                    errors.push(
                        at(field::OPERATORS),
                        format!(
                            "{operators} operators cannot share {attempts} attempt(s): each operator makes at least one"
                        ),
                    );
                }
            }
        }
        if let Some(techniques) = &self.alternative_techniques {
            check_distinct(errors, &at(field::ALTERNATIVE_TECHNIQUES), techniques);
        }
        check_distinct(errors, &at(field::ACCESSORIES), &self.accessories);
        check_distinct(errors, &at(field::AIRWAY_INJURIES), &self.airway_injuries);
        if let Some(blade) = self.blade {
            if blade.size > MAX_BLADE_SIZE {
                errors.push(
                    at(field::BLADE_SIZE),
                    format!("must be between 0 and {MAX_BLADE_SIZE}, got {}", blade.size),
                );
            }
        }
        if let Some(years) = self.intubator_training_years {
            errors.check_count(&at(field::TRAINING_YEARS), years, 0, MAX_TRAINING_YEARS);
        }
        if let Some(name) = &self.intubator {
            errors.check_not_blank(&at(field::INTUBATOR), name);
        }
        if let Some(time) = self.intubation_time {
            if time.second() != 0 || time.nanosecond() != 0 {
                errors.push(
                    at(field::INTUBATION_TIME),
                    format!("is recorded to the minute (HH:MM), got {time}"),
                );
            }
        }
        if self
            .accessories
            .contains(&Accessory::ExternalLaryngealManipulation)
            && matches!(
                self.laryngeal_pressure,
                Some(LaryngealPressure::NotApplied | LaryngealPressure::SellickOnly)
            )
        {
            errors.push(
                at(field::LARYNGEAL_PRESSURE),
                "external laryngeal manipulation is listed among the accessories, so laryngeal pressure was applied",
            );
        }
        if self.blind_intubation_success && self.impossible_intubation {
            errors.push(
                at(field::BLIND_SUCCESS),
                "contradicts Impossible intubation: a successful blind intubation is an intubation",
            );
        }
    }
}

/// `Option<NaiveTime>` as "HH:MM" (a form records the minute; seconds would be false precision).
mod hh_mm {
    use chrono::NaiveTime;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(time: &Option<NaiveTime>, s: S) -> Result<S::Ok, S::Error> {
        match time {
            Some(time) => s.serialize_str(&time.format("%H:%M").to_string()),
            None => s.serialize_none(),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<NaiveTime>, D::Error> {
        match Option::<String>::deserialize(d)? {
            None => Ok(None),
            Some(text) => super::parse_time(&text)
                .map(Some)
                .map_err(|error| serde::de::Error::custom(error.to_string())),
        }
    }
}

/// Parses an intubation time typed as "HH:MM" (24-hour clock).
pub fn parse_time(text: &str) -> Result<NaiveTime, ValidationError> {
    NaiveTime::parse_from_str(text.trim(), "%H:%M").map_err(|_| {
        ValidationError::new(
            join("intubation", field::INTUBATION_TIME),
            format!(
                "expected a time as HH:MM (24-hour clock), got {:?}",
                text.trim()
            ),
        )
    })
}

fn check_distinct<T: Eq + std::hash::Hash + fmt::Debug>(
    errors: &mut ValidationErrors,
    field: &str,
    items: &[T],
) {
    let mut seen = HashSet::new();
    for item in items {
        if !seen.insert(item) {
            errors.push(field, format!("lists {item:?} more than once"));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The ideal intubation of section 2.1.2: first attempt, one operator, grade 1, no force,
    /// no pressure, cords abducted — IDS 0.
    fn ideal() -> IntubationRecord {
        IntubationRecord {
            attempts: Some(1),
            operators: Some(1),
            alternative_techniques: Some(vec![]),
            cormack_lehane_grade: Some(CormackLehane::Grade1),
            lifting_force: Some(LiftingForce::Normal),
            laryngeal_pressure: Some(LaryngealPressure::NotApplied),
            vocal_cords: Some(VocalCords::Abducted),
            ..IntubationRecord::default()
        }
    }

    #[test]
    fn ideal_intubation_scores_zero() {
        assert_eq!(ideal().ids(), Ok(Ids::Points(0)));
        assert_eq!(Ids::Points(0).difficulty(), DifficultyDegree::Easy);
    }

    #[test]
    fn every_component_adds_its_points() {
        // N1 = 3 − 1 = 2, N2 = 2 − 1 = 1, N3 = 2 techniques, N4 = grade 3 − 1 = 2,
        // N5 = 1 (increased force), N6 = 1 (pressure applied), N7 = 1 (adducted):
        // IDS = 2 + 1 + 2 + 2 + 1 + 1 + 1 = 10.
        let record = IntubationRecord {
            attempts: Some(3),
            operators: Some(2),
            alternative_techniques: Some(vec![
                AlternativeTechnique::BladeChange,
                AlternativeTechnique::BougieAdded,
            ]),
            cormack_lehane_grade: Some(CormackLehane::Grade3),
            lifting_force: Some(LiftingForce::Increased),
            laryngeal_pressure: Some(LaryngealPressure::Applied),
            vocal_cords: Some(VocalCords::Adducted),
            ..IntubationRecord::default()
        };
        assert_eq!(record.ids(), Ok(Ids::Points(10)));
        assert_eq!(
            Ids::Points(10).difficulty(),
            DifficultyDegree::ModerateToMajorDifficulty
        );
    }

    #[test]
    fn grades_2a_and_2b_both_count_as_grade_2() {
        for grade in [CormackLehane::Grade2a, CormackLehane::Grade2b] {
            let record = IntubationRecord {
                cormack_lehane_grade: Some(grade),
                ..ideal()
            };
            // N4 = 2 − 1 = 1, every other N = 0.
            assert_eq!(record.ids(), Ok(Ids::Points(1)), "{grade}");
        }
        let grade4 = IntubationRecord {
            cormack_lehane_grade: Some(CormackLehane::Grade4),
            ..ideal()
        };
        assert_eq!(grade4.ids(), Ok(Ids::Points(3)));
    }

    #[test]
    fn sellick_manoeuvre_adds_nothing_but_laryngeal_pressure_adds_one() {
        let sellick = IntubationRecord {
            laryngeal_pressure: Some(LaryngealPressure::SellickOnly),
            ..ideal()
        };
        assert_eq!(sellick.ids(), Ok(Ids::Points(0)));
        let pressure = IntubationRecord {
            laryngeal_pressure: Some(LaryngealPressure::Applied),
            ..ideal()
        };
        assert_eq!(pressure.ids(), Ok(Ids::Points(1)));
    }

    #[test]
    fn unseen_cords_add_nothing() {
        let record = IntubationRecord {
            vocal_cords: Some(VocalCords::NotVisible),
            ..ideal()
        };
        assert_eq!(record.ids(), Ok(Ids::Points(0)));
    }

    #[test]
    fn blind_success_sets_n4_to_zero_even_without_or_with_a_bad_oral_view() {
        // Grade 4 at the oral attempt, then a blind nasal success: N4 = 0; the second attempt
        // N1 = 1 and the technique change N3 = 1 give IDS = 2.
        let record = IntubationRecord {
            attempts: Some(2),
            alternative_techniques: Some(vec![AlternativeTechnique::NasotrachealApproach]),
            cormack_lehane_grade: Some(CormackLehane::Grade4),
            blind_intubation_success: true,
            ..ideal()
        };
        assert_eq!(record.ids(), Ok(Ids::Points(2)));
        let without_grade = IntubationRecord {
            cormack_lehane_grade: None,
            ..record
        };
        assert_eq!(without_grade.ids(), Ok(Ids::Points(2)));
    }

    #[test]
    fn impossible_intubation_is_infinite_whatever_is_missing() {
        let record = IntubationRecord {
            impossible_intubation: true,
            ..IntubationRecord::default()
        };
        assert_eq!(record.ids(), Ok(Ids::Impossible));
        assert_eq!(Ids::Impossible.difficulty(), DifficultyDegree::Impossible);
        assert!(Ids::Impossible.exceeds_five());
    }

    #[test]
    fn missing_components_are_named() {
        let record = IntubationRecord {
            attempts: Some(1),
            vocal_cords: Some(VocalCords::Abducted),
            ..IntubationRecord::default()
        };
        assert_eq!(
            record.ids(),
            Err(vec![
                field::OPERATORS,
                field::ALTERNATIVE_TECHNIQUES,
                field::CORMACK_LEHANE,
                field::LIFTING_FORCE,
                field::LARYNGEAL_PRESSURE,
            ])
        );
    }

    #[test]
    fn table_2_2_boundaries() {
        assert_eq!(
            Ids::Points(1).difficulty(),
            DifficultyDegree::SlightDifficulty
        );
        assert_eq!(
            Ids::Points(5).difficulty(),
            DifficultyDegree::SlightDifficulty
        );
        assert_eq!(
            Ids::Points(6).difficulty(),
            DifficultyDegree::ModerateToMajorDifficulty
        );
        assert!(!Ids::Points(5).exceeds_five());
        assert!(Ids::Points(6).exceeds_five());
    }

    #[test]
    fn invalid_counts_and_inconsistencies_are_all_reported() {
        let record = IntubationRecord {
            attempts: Some(0),
            operators: Some(0),
            alternative_techniques: Some(vec![
                AlternativeTechnique::BladeChange,
                AlternativeTechnique::BladeChange,
            ]),
            blade: Some(Blade {
                kind: BladeKind::Macintosh,
                size: 9,
            }),
            intubator_training_years: Some(70),
            accessories: vec![Accessory::ExternalLaryngealManipulation],
            laryngeal_pressure: Some(LaryngealPressure::SellickOnly),
            blind_intubation_success: true,
            impossible_intubation: true,
            ..IntubationRecord::default()
        };
        let errors = record.validate().unwrap_err();
        assert_eq!(
            errors.fields(),
            [
                "intubation.attempts",
                "intubation.operators",
                "intubation.alternative_techniques",
                "intubation.blade.size",
                "intubation.intubator_training_years",
                "intubation.laryngeal_pressure",
                "intubation.blind_intubation_success",
            ]
        );
        assert_eq!(
            errors.problem_for("intubation.attempts"),
            Some("must be at least 1, got 0")
        );
    }

    #[test]
    fn intubation_before_the_consultation_is_rejected() {
        let visit = NaiveDate::from_ymd_opt(2016, 4, 12).unwrap();
        let record = IntubationRecord {
            intubation_date: visit.pred_opt(),
            attempts: Some(0),
            ..ideal()
        };
        assert_eq!(
            record.validate_after_visit(visit).unwrap_err().fields(),
            ["intubation.attempts", "intubation.intubation_date"]
        );
        let same_day = IntubationRecord {
            intubation_date: Some(visit),
            ..ideal()
        };
        assert_eq!(same_day.validate_after_visit(visit), Ok(()));
    }

    #[test]
    fn more_operators_than_attempts_is_inconsistent() {
        let record = IntubationRecord {
            attempts: Some(2),
            operators: Some(3),
            ..ideal()
        };
        assert_eq!(
            record.validate().unwrap_err().fields(),
            ["intubation.operators"]
        );
        assert_eq!(ideal().validate(), Ok(()));
    }

    #[test]
    fn grade_json_accepts_the_five_grades_and_rejects_others() {
        for (text, grade) in [
            ("\"1\"", CormackLehane::Grade1),
            ("\"2a\"", CormackLehane::Grade2a),
            ("\"2B\"", CormackLehane::Grade2b),
            ("\"3\"", CormackLehane::Grade3),
            ("\"4\"", CormackLehane::Grade4),
        ] {
            assert_eq!(serde_json::from_str::<CormackLehane>(text).unwrap(), grade);
        }
        for bad in ["\"5\"", "\"2\"", "\"0\"", "\"\""] {
            let error = serde_json::from_str::<IntubationRecord>(&format!(
                "{{\"cormack_lehane_grade\": {bad}}}"
            ))
            .unwrap_err();
            assert!(
                error
                    .to_string()
                    .contains("intubation.cormack_lehane_grade"),
                "{bad}: {error}"
            );
        }
    }

    #[test]
    fn ids_json_is_a_number_or_impossible() {
        assert_eq!(serde_json::to_string(&Ids::Points(4)).unwrap(), "4");
        assert_eq!(
            serde_json::to_string(&Ids::Impossible).unwrap(),
            "\"impossible\""
        );
        assert_eq!(serde_json::from_str::<Ids>("7").unwrap(), Ids::Points(7));
        assert_eq!(
            serde_json::from_str::<Ids>("\"impossible\"").unwrap(),
            Ids::Impossible
        );
        assert!(serde_json::from_str::<Ids>("\"infinite\"").is_err());
        assert!(serde_json::from_str::<Ids>("-1").is_err());
    }

    #[test]
    fn record_json_round_trip_and_unknown_fields() {
        let record = IntubationRecord {
            blade: Some(Blade {
                kind: BladeKind::Macintosh,
                size: 3,
            }),
            accessories: vec![Accessory::Stylet],
            airway_injuries: vec![AirwayInjury::Lip],
            mask_ventilation: Some(MaskVentilationGrade::WithAdjuvant),
            ..ideal()
        };
        let text = serde_json::to_string(&record).unwrap();
        assert_eq!(
            serde_json::from_str::<IntubationRecord>(&text).unwrap(),
            record
        );
        let error = serde_json::from_str::<IntubationRecord>(r#"{"atempts": 2}"#).unwrap_err();
        assert!(
            error.to_string().contains("unknown field `atempts`"),
            "{error}"
        );
    }
}

#[cfg(test)]
mod properties {
    use super::*;
    use proptest::prelude::*;

    fn grade() -> impl Strategy<Value = CormackLehane> {
        prop_oneof![
            Just(CormackLehane::Grade1),
            Just(CormackLehane::Grade2a),
            Just(CormackLehane::Grade2b),
            Just(CormackLehane::Grade3),
            Just(CormackLehane::Grade4),
        ]
    }

    /// Complete, valid records without impossible intubation.
    fn record() -> impl Strategy<Value = IntubationRecord> {
        (
            1u32..=MAX_ATTEMPTS,
            grade(),
            any::<bool>(),
            any::<bool>(),
            prop_oneof![
                Just(LaryngealPressure::NotApplied),
                Just(LaryngealPressure::SellickOnly),
                Just(LaryngealPressure::Applied),
            ],
            prop_oneof![
                Just(VocalCords::Abducted),
                Just(VocalCords::Adducted),
                Just(VocalCords::NotVisible),
            ],
            proptest::sample::subsequence(
                vec![
                    AlternativeTechnique::PatientRepositioning,
                    AlternativeTechnique::BladeChange,
                    AlternativeTechnique::BougieAdded,
                    AlternativeTechnique::FibreopticIntubation,
                ],
                0..=4,
            ),
        )
            .prop_flat_map(
                |(attempts, grade, blind, increased, pressure, cords, techniques)| {
                    (1u32..=attempts.min(MAX_OPERATORS)).prop_map(move |operators| {
                        IntubationRecord {
                            attempts: Some(attempts),
                            operators: Some(operators),
                            alternative_techniques: Some(techniques.clone()),
                            cormack_lehane_grade: Some(grade),
                            blind_intubation_success: blind,
                            lifting_force: Some(if increased {
                                LiftingForce::Increased
                            } else {
                                LiftingForce::Normal
                            }),
                            laryngeal_pressure: Some(pressure),
                            vocal_cords: Some(cords),
                            ..IntubationRecord::default()
                        }
                    })
                },
            )
    }

    fn points(record: &IntubationRecord) -> u32 {
        match record.ids() {
            Ok(Ids::Points(points)) => points,
            other => panic!("expected a finite IDS, got {other:?}"),
        }
    }

    proptest! {
        #[test]
        fn each_deviation_from_the_ideal_adds_exactly_one_point(r in record()) {
            prop_assert_eq!(r.validate(), Ok(()));
            let base = points(&r);
            let another_attempt = IntubationRecord { attempts: r.attempts.map(|a| a + 1), ..r.clone() };
            prop_assert_eq!(points(&another_attempt), base + 1);
            let mut another_technique = r.clone();
            if let Some(list) = another_technique.alternative_techniques.as_mut() {
                list.push(AlternativeTechnique::IntubatingLaryngealMask);
            }
            prop_assert_eq!(points(&another_technique), base + 1);
            let force = IntubationRecord { lifting_force: Some(LiftingForce::Increased), ..r.clone() };
            let no_force = IntubationRecord { lifting_force: Some(LiftingForce::Normal), ..r.clone() };
            prop_assert_eq!(points(&force), points(&no_force) + 1);
            let impossible = IntubationRecord { impossible_intubation: true, blind_intubation_success: false, ..r };
            prop_assert_eq!(impossible.ids(), Ok(Ids::Impossible));
        }

        #[test]
        fn the_grade_contributes_its_unsplit_grade_minus_one_unless_blind(r in record()) {
            let graded = IntubationRecord { blind_intubation_success: false, ..r.clone() };
            let blind = IntubationRecord { blind_intubation_success: true, ..r.clone() };
            let grade = r.cormack_lehane_grade.map(CormackLehane::grade).unwrap_or(1);
            prop_assert_eq!(points(&graded), points(&blind) + u32::from(grade) - 1);
        }
    }
}
