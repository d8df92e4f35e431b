//! Cohort export: one row per consultation for research (the thesis's cohort of section 4.2.2
//! and the labels of section 4.3.3), without any identifying field.
//!
//! Only patients whose consent currently in force is given are exported: the thesis's data
//! were collected from patients who gave written consent (section 4.2), and a patient who
//! refused or withdrew must not appear in a research data set.
//!
//! The row type and its scores come from `domain::cohort`, which builds a row without copying
//! the patient's identity; the store only supplies the data. All rows are read in one read
//! transaction, so an export taken while the booth is writing is a consistent snapshot.

use std::io::Write;

use crate::domain::CohortRow;

use super::consultations::list_consultations;
use super::intubations::latest_version;
use super::patients::get_patient;
use super::roles::Action;
use super::{Store, StoreError};

/// The rows of an export and what was left out.
#[derive(Debug, Clone, PartialEq)]
pub struct CohortExport {
    pub rows: Vec<CohortRow>,
    /// The consultation each row comes from (same order as `rows`), for training on the store;
    /// never written to an export file.
    pub consultation_ids: Vec<super::RowId>,
    /// Patients left out because their consent is not given.
    pub patients_without_consent: usize,
    /// Where each row's captures came from (same order as `rows`; the `source` column).
    pub sources: Vec<crate::domain::SourceSummary>,
}

impl Store {
    /// Every consultation of a consenting patient as a cohort row, ordered by study id, then
    /// visit (consultations are numbered per patient in visit order).
    pub fn cohort_export(&self) -> Result<CohortExport, StoreError> {
        self.authorize(Action::ExportCohort)?;
        let read = |source| StoreError::sqlite(&self.path, "read cohort", source);
        let snapshot = self.conn.unchecked_transaction().map_err(read)?;
        let consultations = list_consultations(&snapshot, None).map_err(read)?;
        let sources = self.consultation_sources()?;
        let mut rows = Vec::with_capacity(consultations.len());
        let mut current_patient = None;
        let mut number = 0u32;
        let mut without_consent = std::collections::HashSet::new();
        for record in consultations {
            if current_patient
                .as_ref()
                .is_none_or(|(id, _)| *id != record.patient_id)
            {
                let patient = get_patient(&snapshot, record.patient_id)
                    .map_err(read)?
                    .ok_or_else(|| StoreError::NotFound {
                        entity: "patient",
                        id: record.patient_id.to_string(),
                    })?;
                current_patient = Some((record.patient_id, patient));
                number = 0;
            }
            number += 1;
            let intubation = latest_version(&snapshot, record.id).map_err(read)?;
            if let Some((_, patient)) = &current_patient {
                if !patient.patient.consent.given {
                    without_consent.insert(patient.id);
                    continue;
                }
                let mut row = CohortRow::new(
                    &patient.patient,
                    number,
                    &record.consultation,
                    intubation.as_ref().map(|version| &version.record),
                );
                row.source = sources
                    .get(&record.id)
                    .map(|summary| summary.column_text())
                    .unwrap_or_default();
                rows.push((record.id, row));
            }
        }
        let patients_without_consent = without_consent.len()
            + count_patients_without_consultations_or_consent(&snapshot).map_err(read)?;
        snapshot.finish().map_err(read)?;
        rows.sort_by(|(_, a), (_, b)| {
            (&a.study_id, a.consultation_number).cmp(&(&b.study_id, b.consultation_number))
        });
        let (consultation_ids, rows): (Vec<_>, Vec<_>) = rows.into_iter().unzip();
        let sources = consultation_ids
            .iter()
            .map(|id| sources.get(id).cloned().unwrap_or_default())
            .collect();
        Ok(CohortExport {
            rows,
            consultation_ids,
            patients_without_consent,
            sources,
        })
    }
}

/// Patients without consent that the consultation loop never met (no consultation yet).
fn count_patients_without_consultations_or_consent(
    conn: &rusqlite::Connection,
) -> rusqlite::Result<usize> {
    conn.query_row(
        "SELECT count(*) FROM patients p
         WHERE NOT EXISTS (SELECT 1 FROM consultations k WHERE k.patient_id = p.id)
           AND NOT EXISTS (SELECT 1 FROM consents c WHERE c.patient_id = p.id AND c.given = 1
                             AND NOT EXISTS (SELECT 1 FROM consents n WHERE n.supersedes = c.id))",
        [],
        |row| row.get(0),
    )
}

/// Writes rows as CSV with a header line (column names are the row's field names).
pub fn write_cohort_csv(rows: &[CohortRow], output: impl Write) -> Result<(), csv::Error> {
    let mut writer = csv::Writer::from_writer(output);
    for row in rows {
        writer.serialize(row)?;
    }
    if rows.is_empty() {
        writer.write_record(COHORT_COLUMNS)?;
    }
    writer.flush()?;
    Ok(())
}

/// The header of an empty export (csv only derives it from a first row).
const COHORT_COLUMNS: &[&str] = &[
    "study_id",
    "consultation_number",
    "sex",
    "age_years",
    "height_cm",
    "weight_kg",
    "bmi_kg_m2",
    "dentures",
    "beard",
    "previous_difficult_intubation",
    "diseases_associated_with_difficult_intubation",
    "airway_pathology_symptoms",
    "mallampati_class",
    "thyromental_distance_cm",
    "interincisor_gap_cm",
    "mandibular_subluxation",
    "head_neck_movement_deg",
    "upper_lip_bite_class",
    "neck_circumference_cm",
    "thyrosternal_distance_cm",
    "receding_mandible",
    "buck_teeth",
    "wilson_risk_sum",
    "arne_score",
    "naguib_i",
    "naguib_ii",
    "el_ganzouri_index",
    "ids",
    "ids_difficulty",
    "cormack_lehane_grade",
    "label",
    "source",
];
