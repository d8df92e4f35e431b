//! Consultations and their bedside measurements (`consultations`, `bedside_measurements`).

use rusqlite::{params, Connection};
use serde::{Deserialize, Serialize};

use crate::domain::{
    BedsideAssessment, BedsideMeasurements, Centimetres, Consultation, Degrees, History, Kilograms,
};

use super::ids::RowId;
use super::patients::get_patient;
use super::roles::Action;
use super::sql;
use super::{Store, StoreError, Writer};

/// A stored consultation with its row metadata.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConsultationRecord {
    pub id: RowId,
    pub patient_id: RowId,
    pub consultation: Consultation,
    pub created_at: String,
    pub created_by: String,
}

/// Audit representation of a `consultations` + `bedside_measurements` pair.
#[derive(Serialize)]
struct ConsultationAudit<'a> {
    patient_id: RowId,
    consultation: &'a Consultation,
}

impl Writer<'_> {
    /// Records a consultation with its bedside measurements for `patient_id`, validated
    /// against the patient's date of birth (a visit before birth is rejected).
    pub fn add_consultation(
        &mut self,
        patient_id: RowId,
        consultation: &Consultation,
    ) -> Result<RowId, StoreError> {
        self.authorize(Action::EditConsultations)?;
        let patient = get_patient(&self.tx, patient_id)
            .map_err(self.sqlite_error("read patient"))?
            .ok_or_else(|| StoreError::NotFound {
                entity: "patient",
                id: patient_id.to_string(),
            })?;
        consultation.validate(patient.patient.identity.date_of_birth)?;
        let id = RowId::new();
        let a = &consultation.assessment;
        let h = &a.history;
        self.tx
            .execute(
                "INSERT INTO consultations (id, patient_id, visit_date, operator, stated_age_years, dentures, beard,
                    height_cm, weight_kg, previous_difficult_intubation, diseases_associated_with_difficult_intubation,
                    airway_pathology_symptoms, created_at, created_by)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14)",
                params![
                    id,
                    patient_id,
                    consultation.visit_date.to_string(),
                    consultation.operator,
                    consultation.stated_age_years,
                    consultation.dentures,
                    consultation.beard,
                    a.height_cm.map(|v| v.0),
                    a.weight_kg.map(|v| v.0),
                    sql::opt_enum_text(&h.previous_difficult_intubation),
                    h.diseases_associated_with_difficult_intubation,
                    h.airway_pathology_symptoms,
                    self.now,
                    self.actor
                ],
            )
            .map_err(self.sqlite_error("insert consultation"))?;
        self.tx
            .execute(
                "INSERT INTO bedside_measurements (consultation_id) VALUES (?1)",
                params![id],
            )
            .map_err(self.sqlite_error("insert bedside measurements"))?;
        self.write_measurements(id, &a.measurements)?;
        self.audit_insert(
            "consultations",
            &id.to_string(),
            &ConsultationAudit {
                patient_id,
                consultation,
            },
        )?;
        Ok(id)
    }

    /// Replaces a consultation's fields and measurements (corrections of a form); the audit
    /// log keeps the previous values.
    pub fn update_consultation(
        &mut self,
        id: RowId,
        consultation: &Consultation,
    ) -> Result<(), StoreError> {
        self.authorize(Action::EditConsultations)?;
        let current = get_consultation(&self.tx, id)
            .map_err(self.sqlite_error("read consultation"))?
            .ok_or_else(|| StoreError::NotFound {
                entity: "consultation",
                id: id.to_string(),
            })?;
        let patient = get_patient(&self.tx, current.patient_id)
            .map_err(self.sqlite_error("read patient"))?
            .ok_or_else(|| StoreError::NotFound {
                entity: "patient",
                id: current.patient_id.to_string(),
            })?;
        consultation.validate(patient.patient.identity.date_of_birth)?;
        let a = &consultation.assessment;
        let h = &a.history;
        self.tx
            .execute(
                "UPDATE consultations SET visit_date = ?2, operator = ?3, stated_age_years = ?4, dentures = ?5, beard = ?6,
                    height_cm = ?7, weight_kg = ?8, previous_difficult_intubation = ?9,
                    diseases_associated_with_difficult_intubation = ?10, airway_pathology_symptoms = ?11
                 WHERE id = ?1",
                params![
                    id,
                    consultation.visit_date.to_string(),
                    consultation.operator,
                    consultation.stated_age_years,
                    consultation.dentures,
                    consultation.beard,
                    a.height_cm.map(|v| v.0),
                    a.weight_kg.map(|v| v.0),
                    sql::opt_enum_text(&h.previous_difficult_intubation),
                    h.diseases_associated_with_difficult_intubation,
                    h.airway_pathology_symptoms
                ],
            )
            .map_err(self.sqlite_error("update consultation"))?;
        self.write_measurements(id, &a.measurements)?;
        self.audit_update(
            "consultations",
            &id.to_string(),
            &ConsultationAudit {
                patient_id: current.patient_id,
                consultation: &current.consultation,
            },
            &ConsultationAudit {
                patient_id: current.patient_id,
                consultation,
            },
        )
    }

    fn write_measurements(&self, id: RowId, m: &BedsideMeasurements) -> Result<(), StoreError> {
        self.tx
            .execute(
                "UPDATE bedside_measurements SET mallampati_class = ?2, thyromental_distance_cm = ?3,
                    interincisor_gap_cm = ?4, mandibular_subluxation = ?5, head_neck_movement_deg = ?6,
                    upper_lip_bite_class = ?7, neck_circumference_cm = ?8, thyrosternal_distance_cm = ?9,
                    receding_mandible = ?10, buck_teeth = ?11
                 WHERE consultation_id = ?1",
                params![
                    id,
                    m.mallampati_class.map(|class| class.number()),
                    m.thyromental_distance_cm.map(|v| v.0),
                    m.interincisor_gap_cm.map(|v| v.0),
                    sql::opt_enum_text(&m.mandibular_subluxation),
                    m.head_neck_movement_deg.map(|v| v.0),
                    sql::opt_enum_text(&m.upper_lip_bite_class),
                    m.neck_circumference_cm.map(|v| v.0),
                    m.thyrosternal_distance_cm.map(|v| v.0),
                    sql::opt_enum_text(&m.receding_mandible),
                    sql::opt_enum_text(&m.buck_teeth)
                ],
            )
            .map_err(self.sqlite_error("write bedside measurements"))?;
        Ok(())
    }
}

impl Store {
    pub fn add_consultation(
        &mut self,
        actor: &str,
        patient_id: RowId,
        consultation: &Consultation,
    ) -> Result<RowId, StoreError> {
        self.write(actor, |writer| {
            writer.add_consultation(patient_id, consultation)
        })
    }

    pub fn update_consultation(
        &mut self,
        actor: &str,
        id: RowId,
        consultation: &Consultation,
    ) -> Result<(), StoreError> {
        self.write(actor, |writer| writer.update_consultation(id, consultation))
    }

    pub fn consultation(&self, id: RowId) -> Result<Option<ConsultationRecord>, StoreError> {
        self.authorize(Action::ReadConsultations)?;
        get_consultation(&self.conn, id)
            .map_err(|source| StoreError::sqlite(&self.path, "read consultation", source))
    }

    /// A patient's consultations, oldest visit first.
    pub fn consultations_of(
        &self,
        patient_id: RowId,
    ) -> Result<Vec<ConsultationRecord>, StoreError> {
        self.authorize(Action::ReadConsultations)?;
        list_consultations(&self.conn, Some(patient_id))
            .map_err(|source| StoreError::sqlite(&self.path, "list consultations", source))
    }
}

const SELECT_CONSULTATION: &str = "SELECT c.id, c.patient_id, c.visit_date, c.operator, c.stated_age_years, c.dentures, c.beard,
        c.height_cm, c.weight_kg, c.previous_difficult_intubation, c.diseases_associated_with_difficult_intubation,
        c.airway_pathology_symptoms, c.created_at, c.created_by,
        m.mallampati_class, m.thyromental_distance_cm, m.interincisor_gap_cm, m.mandibular_subluxation,
        m.head_neck_movement_deg, m.upper_lip_bite_class, m.neck_circumference_cm, m.thyrosternal_distance_cm,
        m.receding_mandible, m.buck_teeth
    FROM consultations c JOIN bedside_measurements m ON m.consultation_id = c.id";

pub(crate) fn get_consultation(
    conn: &Connection,
    id: RowId,
) -> rusqlite::Result<Option<ConsultationRecord>> {
    sql::optional(conn.query_row(
        &format!("{SELECT_CONSULTATION} WHERE c.id = ?1"),
        params![id],
        read_consultation,
    ))
}

/// Consultations of one patient, or of every patient (ordered by patient, then visit).
pub(crate) fn list_consultations(
    conn: &Connection,
    patient_id: Option<RowId>,
) -> rusqlite::Result<Vec<ConsultationRecord>> {
    let mut statement = conn.prepare(&format!(
        "{SELECT_CONSULTATION} WHERE ?1 IS NULL OR c.patient_id = ?1 ORDER BY c.patient_id, c.visit_date, c.rowid"
    ))?;
    let rows = statement.query_map(params![patient_id], read_consultation)?;
    rows.collect()
}

fn read_consultation(row: &rusqlite::Row<'_>) -> rusqlite::Result<ConsultationRecord> {
    let cm = |index: usize| -> rusqlite::Result<Option<Centimetres>> {
        Ok(row.get::<_, Option<f64>>(index)?.map(Centimetres))
    };
    Ok(ConsultationRecord {
        id: row.get(0)?,
        patient_id: row.get(1)?,
        consultation: Consultation {
            visit_date: sql::date_column(row, 2, "consultations.visit_date")?,
            operator: row.get(3)?,
            stated_age_years: sql::opt_u32_column(row, 4, "consultations.stated_age_years")?,
            dentures: row.get(5)?,
            beard: row.get(6)?,
            assessment: BedsideAssessment {
                height_cm: cm(7)?,
                weight_kg: row.get::<_, Option<f64>>(8)?.map(Kilograms),
                history: History {
                    previous_difficult_intubation: sql::opt_enum_column(
                        row,
                        9,
                        "consultations.previous_difficult_intubation",
                    )?,
                    diseases_associated_with_difficult_intubation: row.get(10)?,
                    airway_pathology_symptoms: row.get(11)?,
                },
                measurements: BedsideMeasurements {
                    mallampati_class: sql::opt_int_enum_column(
                        row,
                        14,
                        "bedside_measurements.mallampati_class",
                    )?,
                    thyromental_distance_cm: cm(15)?,
                    interincisor_gap_cm: cm(16)?,
                    mandibular_subluxation: sql::opt_enum_column(
                        row,
                        17,
                        "bedside_measurements.mandibular_subluxation",
                    )?,
                    head_neck_movement_deg: row.get::<_, Option<f64>>(18)?.map(Degrees),
                    upper_lip_bite_class: sql::opt_enum_column(
                        row,
                        19,
                        "bedside_measurements.upper_lip_bite_class",
                    )?,
                    neck_circumference_cm: cm(20)?,
                    thyrosternal_distance_cm: cm(21)?,
                    receding_mandible: sql::opt_enum_column(
                        row,
                        22,
                        "bedside_measurements.receding_mandible",
                    )?,
                    buck_teeth: sql::opt_enum_column(row, 23, "bedside_measurements.buck_teeth")?,
                },
            },
        },
        created_at: row.get(12)?,
        created_by: row.get(13)?,
    })
}
