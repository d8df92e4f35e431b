//! Patients: a pseudonymous study id kept apart from the identifying fields.
//!
//! Everything that leaves the application for research (cohort exports, model training sets)
//! carries only the [`StudyId`]; the [`Identity`] (name, date of birth, hospital record number)
//! is a separate struct so that dropping it is a matter of not copying one field, and so that
//! the type system shows exactly where identifying data flows.

use chrono::NaiveDate;
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::fmt;

use super::validation::{join, ValidationError, ValidationErrors};

/// Crockford base-32 alphabet: no I, L, O or U, so ids survive being read aloud or handwritten.
const CROCKFORD_ALPHABET: &[u8; 32] = b"0123456789ABCDEFGHJKMNPQRSTVWXYZ";
const STUDY_ID_PREFIX: &str = "AB-";
/// 10 symbols × 5 bits = 50 random bits: among 100 000 patients the chance that any two draws
/// collide is about n²/2⁵¹ ≈ 4·10⁻⁶, and the store's unique constraint turns that residual
/// case into a retry rather than a merge of two patients.
const STUDY_ID_SYMBOLS: usize = 10;

/// Pseudonymous study identifier, `AB-` followed by 10 Crockford base-32 symbols.
///
/// It carries no information about the patient (it is drawn at random, not derived from the
/// name or record number), so it can be printed on exports and capture file names.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct StudyId(String);

impl StudyId {
    /// Draws a fresh id from `rng`. Production code passes an OS-seeded RNG; tests pass a
    /// seeded `ChaCha8Rng` so that they are deterministic.
    pub fn generate<R: Rng + ?Sized>(rng: &mut R) -> Self {
        let mut id = String::with_capacity(STUDY_ID_PREFIX.len() + STUDY_ID_SYMBOLS);
        id.push_str(STUDY_ID_PREFIX);
        for _ in 0..STUDY_ID_SYMBOLS {
            let index = rng.random_range(0..CROCKFORD_ALPHABET.len());
            id.push(char::from(CROCKFORD_ALPHABET[index]));
        }
        StudyId(id)
    }

    /// Parses an id typed by a person: case-insensitive, and the Crockford look-alikes
    /// I/L → 1 and O → 0 are normalised, so `ab-0o1il…` and `AB-00111…` are the same id.
    pub fn parse(text: &str) -> Result<Self, ValidationError> {
        let invalid = |problem: String| ValidationError::new("patient.study_id", problem);
        let trimmed = text.trim();
        let upper = trimmed.to_ascii_uppercase();
        let Some(body) = upper.strip_prefix(STUDY_ID_PREFIX) else {
            return Err(invalid(format!(
                "must start with \"{STUDY_ID_PREFIX}\", got {trimmed:?}"
            )));
        };
        if body.chars().count() != STUDY_ID_SYMBOLS {
            return Err(invalid(format!(
                "must have {STUDY_ID_SYMBOLS} symbols after \"{STUDY_ID_PREFIX}\", got {trimmed:?}"
            )));
        }
        let mut id = String::from(STUDY_ID_PREFIX);
        for symbol in body.chars() {
            let normalised = match symbol {
                'I' | 'L' => '1',
                'O' => '0',
                other => other,
            };
            if !normalised.is_ascii() || !CROCKFORD_ALPHABET.contains(&(normalised as u8)) {
                return Err(invalid(format!(
                    "contains {symbol:?}, which is not a Crockford base-32 symbol, in {trimmed:?}"
                )));
            }
            id.push(normalised);
        }
        Ok(StudyId(id))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for StudyId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl TryFrom<String> for StudyId {
    type Error = ValidationError;
    fn try_from(text: String) -> Result<Self, Self::Error> {
        StudyId::parse(&text)
    }
}

impl From<StudyId> for String {
    fn from(id: StudyId) -> String {
        id.0
    }
}

/// Sex as recorded at the visit (bedside scores do not use it; morphometric models may).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sex {
    Female,
    Male,
    Other,
}

/// The identifying fields, kept out of every export.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Identity {
    pub full_name: String,
    pub date_of_birth: Option<NaiveDate>,
    pub hospital_record_number: Option<String>,
}

/// Informed consent to take part in the study.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Consent {
    pub given: bool,
    /// Date the consent was signed; required when `given`.
    pub date: Option<NaiveDate>,
    /// Staff member who took the consent; required when `given`.
    pub recorded_by: Option<String>,
}

impl Consent {
    pub fn not_given() -> Self {
        Consent {
            given: false,
            date: None,
            recorded_by: None,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Patient {
    pub study_id: StudyId,
    pub identity: Identity,
    pub sex: Option<Sex>,
    pub consent: Consent,
}

/// Whole years between `birth` and `on` (the birthday counts on the day itself; someone born
/// on 29 February turns a year older on 1 March in non-leap years). `None` if `on < birth`.
pub fn age_in_years(birth: NaiveDate, on: NaiveDate) -> Option<u32> {
    on.years_since(birth)
}

/// Oldest verified human lifespan is 122 years; anything beyond 130 is a typing error.
pub const MAX_AGE_YEARS: u32 = 130;

impl Patient {
    /// Checks the patient's own fields; every problem is reported with its `patient.` path.
    pub fn validate(&self) -> Result<(), ValidationErrors> {
        let mut errors = ValidationErrors::default();
        self.collect_problems("patient", &mut errors);
        errors.into_result()
    }

    pub(crate) fn collect_problems(&self, prefix: &str, errors: &mut ValidationErrors) {
        let identity = join(prefix, "identity");
        errors.check_not_blank(&join(&identity, "full_name"), &self.identity.full_name);
        if let Some(number) = &self.identity.hospital_record_number {
            errors.check_not_blank(&join(&identity, "hospital_record_number"), number);
        }
        let consent = join(prefix, "consent");
        if self.consent.given {
            if self.consent.date.is_none() {
                errors.push(join(&consent, "date"), "is required when consent is given");
            }
            match &self.consent.recorded_by {
                None => errors.push(
                    join(&consent, "recorded_by"),
                    "is required when consent is given",
                ),
                Some(name) => errors.check_not_blank(&join(&consent, "recorded_by"), name),
            }
        }
        if let (Some(birth), Some(signed)) = (self.identity.date_of_birth, self.consent.date) {
            if signed < birth {
                errors.push(
                    join(&consent, "date"),
                    format!("{signed} is before the date of birth {birth}"),
                );
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn date(y: i32, m: u32, d: u32) -> NaiveDate {
        NaiveDate::from_ymd_opt(y, m, d).unwrap()
    }

    fn patient() -> Patient {
        Patient {
            study_id: StudyId::parse("AB-0123456789").unwrap(),
            identity: Identity {
                full_name: "Jane Doe".into(),
                date_of_birth: Some(date(1970, 5, 17)),
                hospital_record_number: Some("H-99812".into()),
            },
            sex: Some(Sex::Female),
            consent: Consent {
                given: true,
                date: Some(date(2016, 3, 1)),
                recorded_by: Some("Dr Martin".into()),
            },
        }
    }

    #[test]
    fn generated_ids_are_deterministic_for_a_seed_and_well_formed() {
        let a = StudyId::generate(&mut ChaCha8Rng::seed_from_u64(7));
        let b = StudyId::generate(&mut ChaCha8Rng::seed_from_u64(7));
        assert_eq!(a, b);
        assert_eq!(a.as_str().len(), 13);
        assert_eq!(StudyId::parse(a.as_str()).unwrap(), a);
    }

    #[test]
    fn ten_thousand_generated_ids_are_distinct() {
        // 50 random bits: P(any collision among 10⁴) ≈ 10⁸ / 2⁵¹ ≈ 4·10⁻⁸, so a duplicate
        // here means the generator is broken, not unlucky.
        let mut rng = ChaCha8Rng::seed_from_u64(2017);
        let ids: std::collections::HashSet<_> =
            (0..10_000).map(|_| StudyId::generate(&mut rng)).collect();
        assert_eq!(ids.len(), 10_000);
    }

    #[test]
    fn parsing_normalises_case_and_look_alike_symbols() {
        let id = StudyId::parse(" ab-0o1il23456 ").unwrap();
        assert_eq!(id.as_str(), "AB-0011123456");
    }

    #[test]
    fn parsing_rejects_malformed_ids_naming_the_field() {
        for bad in [
            "XY-0123456789",
            "AB-012345678",
            "AB-01234567890",
            "AB-01234U6789",
            "AB-0123é56789",
        ] {
            let error = StudyId::parse(bad).unwrap_err();
            assert_eq!(error.field, "patient.study_id", "{bad}");
        }
        let json = serde_json::from_str::<StudyId>("\"AB-123\"").unwrap_err();
        assert!(json.to_string().contains("patient.study_id"), "{json}");
    }

    #[test]
    fn a_complete_patient_is_valid() {
        assert_eq!(patient().validate(), Ok(()));
    }

    #[test]
    fn consent_given_without_date_or_recorder_is_rejected() {
        let mut p = patient();
        p.consent.date = None;
        p.consent.recorded_by = Some("  ".into());
        let errors = p.validate().unwrap_err();
        assert_eq!(
            errors.fields(),
            ["patient.consent.date", "patient.consent.recorded_by"]
        );
    }

    #[test]
    fn consent_before_birth_and_blank_name_are_rejected_together() {
        let mut p = patient();
        p.identity.full_name = String::new();
        p.consent.date = Some(date(1969, 1, 1));
        let errors = p.validate().unwrap_err();
        assert_eq!(
            errors.fields(),
            ["patient.identity.full_name", "patient.consent.date"]
        );
    }

    #[test]
    fn refused_consent_needs_no_date() {
        let mut p = patient();
        p.consent = Consent::not_given();
        assert_eq!(p.validate(), Ok(()));
    }

    #[test]
    fn age_counts_whole_years() {
        assert_eq!(age_in_years(date(1970, 5, 17), date(2016, 5, 16)), Some(45));
        assert_eq!(age_in_years(date(1970, 5, 17), date(2016, 5, 17)), Some(46));
        assert_eq!(age_in_years(date(2000, 2, 29), date(2001, 2, 28)), Some(0));
        assert_eq!(age_in_years(date(2000, 2, 29), date(2001, 3, 1)), Some(1));
        assert_eq!(age_in_years(date(2016, 1, 2), date(2016, 1, 1)), None);
    }

    #[test]
    fn unknown_json_fields_are_rejected() {
        let json = r#"{"full_name":"A","date_of_birth":null,"hospital_record_number":null,"nickname":"x"}"#;
        let error = serde_json::from_str::<Identity>(json).unwrap_err();
        assert!(
            error.to_string().contains("unknown field `nickname`"),
            "{error}"
        );
    }
}
