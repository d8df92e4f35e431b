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
        }
    }
}
