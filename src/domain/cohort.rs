//! One row of the research cohort export: a consultation with its demographics, bedside
//! measurements, the five bedside scores, the IDS, the laryngoscopic grade and the
//! thesis 4.3.3 label.
//!
//! The row is flat (CSV-friendly) and is built from a [`Patient`] without copying any field of
//! its [`super::patient::Identity`]: no name, date of birth or hospital record number can
//! reach an export, only the pseudonymous study id and the age at the visit.

use serde::{Deserialize, Serialize};

use super::consultation::{
    Consultation, MallampatiClass, MandibularSubluxation, PreviousDifficultIntubation, Severity,
    UpperLipBiteClass,
};
use super::ground_truth::{ground_truth_label, GroundTruthLabel};
use super::intubation::{CormackLehane, DifficultyDegree, Ids, IntubationRecord};
use super::patient::{Patient, Sex, StudyId};
use super::scores::BedsideScores;
use super::units::{Centimetres, Degrees, Kilograms};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CohortRow {
    pub study_id: StudyId,
    /// 1 for the patient's first consultation, 2 for the next… (visit dates are left out:
    /// together with the age they would narrow down the date of birth).
    pub consultation_number: u32,
    pub sex: Option<Sex>,
    pub age_years: Option<u32>,
    pub height_cm: Option<Centimetres>,
    pub weight_kg: Option<Kilograms>,
    pub bmi_kg_m2: Option<f64>,
    pub dentures: Option<bool>,
    pub beard: Option<bool>,
    pub previous_difficult_intubation: Option<PreviousDifficultIntubation>,
    pub diseases_associated_with_difficult_intubation: Option<bool>,
    pub airway_pathology_symptoms: Option<bool>,
    pub mallampati_class: Option<MallampatiClass>,
    pub thyromental_distance_cm: Option<Centimetres>,
    pub interincisor_gap_cm: Option<Centimetres>,
    pub mandibular_subluxation: Option<MandibularSubluxation>,
    pub head_neck_movement_deg: Option<Degrees>,
    pub upper_lip_bite_class: Option<UpperLipBiteClass>,
    pub neck_circumference_cm: Option<Centimetres>,
    pub thyrosternal_distance_cm: Option<Centimetres>,
    pub receding_mandible: Option<Severity>,
    pub buck_teeth: Option<Severity>,
    pub wilson_risk_sum: Option<f64>,
    pub arne_score: Option<f64>,
    pub naguib_i: Option<f64>,
    pub naguib_ii: Option<f64>,
    pub el_ganzouri_index: Option<f64>,
    pub ids: Option<Ids>,
    pub ids_difficulty: Option<DifficultyDegree>,
    pub cormack_lehane_grade: Option<CormackLehane>,
    pub label: GroundTruthLabel,
    /// Where the consultation's captures in force came from
    /// ([`super::provenance::SourceSummary::column_text`]): `device`, `recording`, `demo`,
    /// `synthetic`, `unknown`, joined by `+`; empty without captures. Filled by the store,
    /// which knows the captures.
    #[serde(default)]
    pub source: String,
}

impl CohortRow {
    /// Builds the row for one consultation and the intubation record that followed it (the
    /// latest version, if any was entered). Scores are recomputed here so that an export
    /// always reflects the current scoring rules.
    pub fn new(
        patient: &Patient,
        consultation_number: u32,
        consultation: &Consultation,
        intubation: Option<&IntubationRecord>,
    ) -> Self {
        let assessment = &consultation.assessment;
        let m = &assessment.measurements;
        let h = &assessment.history;
        let scores = BedsideScores::compute(assessment);
        let ids = intubation.and_then(|record| record.ids().ok());
        let grade = intubation.and_then(|record| record.cormack_lehane_grade);
        CohortRow {
            study_id: patient.study_id.clone(),
            consultation_number,
            sex: patient.sex,
            age_years: consultation.age_at_visit(patient.identity.date_of_birth),
            height_cm: assessment.height_cm,
            weight_kg: assessment.weight_kg,
            bmi_kg_m2: assessment.body_mass_index(),
            dentures: consultation.dentures,
            beard: consultation.beard,
            previous_difficult_intubation: h.previous_difficult_intubation,
            diseases_associated_with_difficult_intubation: h
                .diseases_associated_with_difficult_intubation,
            airway_pathology_symptoms: h.airway_pathology_symptoms,
            mallampati_class: m.mallampati_class,
            thyromental_distance_cm: m.thyromental_distance_cm,
            interincisor_gap_cm: m.interincisor_gap_cm,
            mandibular_subluxation: m.mandibular_subluxation,
            head_neck_movement_deg: m.head_neck_movement_deg,
            upper_lip_bite_class: m.upper_lip_bite_class,
            neck_circumference_cm: m.neck_circumference_cm,
            thyrosternal_distance_cm: m.thyrosternal_distance_cm,
            receding_mandible: m.receding_mandible,
            buck_teeth: m.buck_teeth,
            wilson_risk_sum: scores.wilson.value(),
            arne_score: scores.arne.value(),
            naguib_i: scores.naguib_i.value(),
            naguib_ii: scores.naguib_ii.value(),
            el_ganzouri_index: scores.el_ganzouri.value(),
            ids,
            ids_difficulty: ids.map(Ids::difficulty),
            cormack_lehane_grade: grade,
            label: ground_truth_label(ids, grade),
            source: String::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::consultation::{BedsideAssessment, BedsideMeasurements, History};
    use crate::domain::intubation::{LaryngealPressure, LiftingForce, VocalCords};
    use crate::domain::patient::{Consent, Identity};
    use chrono::NaiveDate;

    const NAME: &str = "Jeanne Identifiable";
    const RECORD_NUMBER: &str = "HRN-4471902";

    fn patient() -> Patient {
        Patient {
            study_id: StudyId::parse("AB-7K3M9QXW2H").unwrap(),
            identity: Identity {
                full_name: NAME.into(),
                date_of_birth: NaiveDate::from_ymd_opt(1971, 8, 23),
                hospital_record_number: Some(RECORD_NUMBER.into()),
            },
            sex: Some(Sex::Female),
            consent: Consent {
                given: true,
                date: NaiveDate::from_ymd_opt(2016, 2, 1),
                recorded_by: Some("Dr Martin".into()),
            },
        }
    }

    fn consultation() -> Consultation {
        Consultation {
            visit_date: NaiveDate::from_ymd_opt(2016, 2, 1).unwrap(),
            operator: "Dr Martin".into(),
            stated_age_years: None,
            dentures: Some(false),
            beard: None,
            assessment: BedsideAssessment {
                height_cm: Some(Centimetres(165.0)),
                weight_kg: Some(Kilograms(70.0)),
                history: History::default(),
                measurements: BedsideMeasurements {
                    mallampati_class: Some(MallampatiClass::Class2),
                    thyromental_distance_cm: Some(Centimetres(7.0)),
                    thyrosternal_distance_cm: Some(Centimetres(8.0)),
                    neck_circumference_cm: Some(Centimetres(34.0)),
                    ..BedsideMeasurements::default()
                },
            },
        }
    }

    fn intubation() -> IntubationRecord {
        // Two attempts (N1 = 1), one operator, grade 2b (N4 = 1), laryngeal pressure (N6 = 1):
        // IDS = 3 → slight difficulty, label intermediate.
        IntubationRecord {
            attempts: Some(2),
            operators: Some(1),
            alternative_techniques: Some(vec![]),
            cormack_lehane_grade: Some(CormackLehane::Grade2b),
            lifting_force: Some(LiftingForce::Normal),
            laryngeal_pressure: Some(LaryngealPressure::Applied),
            vocal_cords: Some(VocalCords::Abducted),
            ..IntubationRecord::default()
        }
    }

    #[test]
    fn row_carries_demographics_scores_ids_and_label() {
        let row = CohortRow::new(&patient(), 1, &consultation(), Some(&intubation()));
        assert_eq!(row.study_id.as_str(), "AB-7K3M9QXW2H");
        // Born 1971-08-23, seen 2016-02-01: 44 years.
        assert_eq!(row.age_years, Some(44));
        // 70 / 1.65² = 25.71…
        assert!((row.bmi_kg_m2.unwrap() - 25.712).abs() < 1e-3);
        // Naguib I = 4.9504 + 1.1003·8 − 2.6076·2 + 0.9684·7 − 0.3966·34
        //          = 4.9504 + 8.8024 − 5.2152 + 6.7788 − 13.4844 = 1.832.
        assert!((row.naguib_i.unwrap() - 1.832).abs() < 1e-9);
        assert_eq!(
            row.wilson_risk_sum, None,
            "Wilson inputs were not all measured"
        );
        assert_eq!(row.ids, Some(Ids::Points(3)));
        assert_eq!(row.ids_difficulty, Some(DifficultyDegree::SlightDifficulty));
        assert_eq!(row.cormack_lehane_grade, Some(CormackLehane::Grade2b));
        assert_eq!(row.label, GroundTruthLabel::Intermediate);
    }

    #[test]
    fn row_without_intubation_record_is_unlabeled() {
        let row = CohortRow::new(&patient(), 2, &consultation(), None);
        assert_eq!((row.ids, row.cormack_lehane_grade), (None, None));
        assert_eq!(row.label, GroundTruthLabel::Unlabeled);
    }

    #[test]
    fn no_identifying_field_reaches_the_csv() {
        let row = CohortRow::new(&patient(), 1, &consultation(), Some(&intubation()));
        let mut writer = csv::Writer::from_writer(Vec::new());
        writer.serialize(&row).unwrap();
        let text = String::from_utf8(writer.into_inner().unwrap()).unwrap();
        let header = text.lines().next().unwrap();
        for forbidden in ["name", "birth", "record", "visit_date"] {
            assert!(!header.contains(forbidden), "{forbidden} in {header}");
        }
        for value in [NAME, RECORD_NUMBER, "1971"] {
            assert!(!text.contains(value), "{value} leaked into {text}");
        }
        let data = text.lines().nth(1).unwrap();
        assert!(
            data.starts_with("AB-7K3M9QXW2H,1,female,44,165.0,70.0,"),
            "{data}"
        );
        assert!(
            data.ends_with(",3,slight_difficulty,2b,intermediate,"),
            "{data}"
        );
    }
}
