//! Clinical domain model: patients, consultations, bedside measurements, bedside scores,
//! intubation records and the ground-truth label (thesis chapter 2 and section 4.3.3).
//!
//! Pure computation and validation only: nothing here touches files, the clock, devices or the
//! database. JSON is parsed by callers; the serde representations defined here are designed for
//! humans (snake_case, units in the field names) and reject unknown fields so that typos are
//! caught instead of silently ignored.

pub mod cohort;
pub mod consultation;
pub mod ground_truth;
pub mod intubation;
pub mod intubation_csv;
pub mod patient;
pub mod provenance;
pub mod scores;
pub mod units;
pub mod validation;

pub use cohort::CohortRow;
pub use consultation::{
    BedsideAssessment, BedsideMeasurements, Consultation, History, MallampatiClass,
    MandibularSubluxation, NotAMallampatiClass, PreviousDifficultIntubation, Severity,
    UpperLipBiteClass,
};
pub use ground_truth::{ground_truth_label, GroundTruth, GroundTruthLabel};
pub use intubation::{
    Accessory, AdnetItem, AirwayInjury, AlternativeTechnique, Blade, BladeKind, CormackLehane,
    DifficultyDegree, Ids, IntubationRecord, LaryngealPressure, LiftingForce, MaskVentilationGrade,
    VocalCords, ADNET_ITEMS,
};
pub use patient::{Consent, Identity, Patient, Sex, StudyId};
pub use provenance::{CaptureSource, SourceKind, SourceSummary};
pub use scores::{BedsideScores, ScoreName, ScoreOutcome, ScoreResult, Threshold, ThresholdRule};
pub use units::{Centimetres, Degrees, Kilograms};
pub use validation::{ValidationError, ValidationErrors};
