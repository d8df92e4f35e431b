//! Patients: the pseudonymous `patients` row, the identifying `patient_identities` row and
//! the append-only `consents` history.

use rusqlite::{params, Connection};
use serde::{Deserialize, Serialize};

use crate::domain::{Consent, Identity, Patient, Sex, StudyId, ValidationErrors};

use super::audit::AuditAction;
use super::ids::RowId;
use super::roles::Action;
use super::sql;
use super::{Store, StoreError, Writer};

/// A stored patient with its row metadata.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PatientRecord {
    pub id: RowId,
    pub patient: Patient,
    /// Site where the patient was enrolled.
    pub site_id: RowId,
    pub created_at: String,
    pub created_by: String,
    /// The consent row currently in force.
    pub consent_id: RowId,
    /// The identity was erased ([`super::erasure`]): `patient.identity` is blank.
    pub identity_erased: bool,
}

/// One line of `patients list`: no identifying field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PatientSummary {
    pub id: RowId,
    pub study_id: StudyId,
    pub sex: Option<Sex>,
    pub consent_given: bool,
    pub consultations: u32,
    pub created_at: String,
}

/// Audit representation of a `patients` row.
#[derive(Serialize)]
struct PatientRowAudit<'a> {
    study_id: &'a StudyId,
    sex: Option<Sex>,
    site_id: RowId,
}

/// Audit representation of a `consents` row.
#[derive(Serialize)]
struct ConsentAudit<'a> {
    patient_id: RowId,
    supersedes: Option<RowId>,
    consent: &'a Consent,
}

impl Writer<'_> {
    /// A study id not yet used in this database (the domain draws 50 random bits; the loop
    /// only guards the astronomically rare collision).
    pub fn new_study_id(&self) -> Result<StudyId, StoreError> {
        self.authorize(Action::EditPatients)?;
        let mut rng = rand::rng();
        loop {
            let candidate = StudyId::generate(&mut rng);
            if find_patient_id(&self.tx, &candidate)
                .map_err(self.sqlite_error("look up study id"))?
                .is_none()
            {
                return Ok(candidate);
            }
        }
    }

    /// Enrols a patient at this site, with its identity and consent.
    pub fn create_patient(&mut self, patient: &Patient) -> Result<RowId, StoreError> {
        self.authorize(Action::EditPatients)?;
        patient.validate()?;
        if find_patient_id(&self.tx, &patient.study_id)
            .map_err(self.sqlite_error("look up study id"))?
            .is_some()
        {
            return Err(StoreError::Invalid {
                field: "patient.study_id".into(),
                reason: format!("{} is already used by another patient", patient.study_id),
            });
        }
        let id = RowId::new();
        self.tx
            .execute(
                "INSERT INTO patients (id, study_id, sex, site_id, created_at, created_by) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
                params![id, patient.study_id.as_str(), sql::opt_enum_text(&patient.sex), self.local_site, self.now, self.actor],
            )
            .map_err(self.sqlite_error("insert patient"))?;
        self.audit_insert(
            "patients",
            &id.to_string(),
            &PatientRowAudit {
                study_id: &patient.study_id,
                sex: patient.sex,
                site_id: self.local_site,
            },
        )?;
        self.insert_identity(id, &patient.identity)?;
        self.append_consent(id, None, &patient.consent)?;
        Ok(id)
    }

    /// Replaces a patient's sex, identity and consent. The study id is a permanent pseudonym
    /// and cannot change. A changed consent is appended as a new row superseding the old one.
    pub fn update_patient(&mut self, id: RowId, patient: &Patient) -> Result<(), StoreError> {
        self.authorize(Action::EditPatients)?;
        patient.validate()?;
        let current = get_patient(&self.tx, id)
            .map_err(self.sqlite_error("read patient"))?
            .ok_or_else(|| StoreError::NotFound {
                entity: "patient",
                id: id.to_string(),
            })?;
        if current.identity_erased {
            return Err(StoreError::Invalid {
                field: "patient".into(),
                reason: format!("the identity of {} was erased", current.patient.study_id),
            });
        }
        if current.patient.study_id != patient.study_id {
            return Err(StoreError::Invalid {
                field: "patient.study_id".into(),
                reason: format!(
                    "is permanent: {} cannot become {}",
                    current.patient.study_id, patient.study_id
                ),
            });
        }
        if current.patient.sex != patient.sex {
            self.tx
                .execute(
                    "UPDATE patients SET sex = ?2 WHERE id = ?1",
                    params![id, sql::opt_enum_text(&patient.sex)],
                )
                .map_err(self.sqlite_error("update patient"))?;
            self.audit_update(
                "patients",
                &id.to_string(),
                &PatientRowAudit {
                    study_id: &current.patient.study_id,
                    sex: current.patient.sex,
                    site_id: current.site_id,
                },
                &PatientRowAudit {
                    study_id: &patient.study_id,
                    sex: patient.sex,
                    site_id: current.site_id,
                },
            )?;
        }
        if current.patient.identity != patient.identity {
            let identity = &patient.identity;
            if identity.date_of_birth != current.patient.identity.date_of_birth {
                self.check_birth_date_against_visits(id, identity.date_of_birth)?;
            }
            self.tx
                .execute(
                    "UPDATE patient_identities SET full_name = ?2, date_of_birth = ?3, hospital_record_number = ?4
                     WHERE patient_id = ?1",
                    params![id, identity.full_name, identity.date_of_birth.map(|d| d.to_string()), identity.hospital_record_number],
                )
                .map_err(self.sqlite_error("update patient identity"))?;
            self.audit_fields(
                "patient_identities",
                &id.to_string(),
                AuditAction::Update,
                &changed_identity_fields(&current.patient.identity, identity),
            )?;
        }
        if current.patient.consent != patient.consent {
            self.append_consent(id, Some(current.consent_id), &patient.consent)?;
        }
        Ok(())
    }

    /// A corrected date of birth must stay consistent with the visits already recorded
    /// (none before birth, stated ages agreeing), as when each visit was entered.
    fn check_birth_date_against_visits(
        &self,
        id: RowId,
        date_of_birth: Option<chrono::NaiveDate>,
    ) -> Result<(), StoreError> {
        let visits = super::consultations::list_consultations(&self.tx, Some(id))
            .map_err(self.sqlite_error("read consultations"))?;
        let mut errors = ValidationErrors::default();
        for visit in &visits {
            if let Err(problems) = visit.consultation.validate(date_of_birth) {
                for problem in problems.problems {
                    errors.push(
                        "patient.identity.date_of_birth",
                        format!(
                            "contradicts the consultation of {}: {problem}",
                            visit.consultation.visit_date
                        ),
                    );
                }
            }
        }
        errors.into_result().map_err(StoreError::from)
    }

    fn insert_identity(&self, patient_id: RowId, identity: &Identity) -> Result<(), StoreError> {
        self.tx
            .execute(
                "INSERT INTO patient_identities (patient_id, full_name, date_of_birth, hospital_record_number)
                 VALUES (?1, ?2, ?3, ?4)",
                params![patient_id, identity.full_name, identity.date_of_birth.map(|d| d.to_string()), identity.hospital_record_number],
            )
            .map_err(self.sqlite_error("insert patient identity"))?;
        self.audit_fields(
            "patient_identities",
            &patient_id.to_string(),
            AuditAction::Insert,
            &changed_identity_fields(
                &Identity {
                    full_name: String::new(),
                    date_of_birth: None,
                    hospital_record_number: None,
                },
                identity,
            ),
        )
    }

    pub(super) fn append_consent(
        &self,
        patient_id: RowId,
        supersedes: Option<RowId>,
        consent: &Consent,
    ) -> Result<RowId, StoreError> {
        let id = RowId::new();
        self.tx
            .execute(
                "INSERT INTO consents (id, patient_id, supersedes, given, signed_on, taken_by, recorded_at, recorded_by)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
                params![
                    id,
                    patient_id,
                    supersedes,
                    consent.given,
                    consent.date.map(|d| d.to_string()),
                    consent.recorded_by,
                    self.now,
                    self.actor
                ],
            )
            .map_err(self.sqlite_error("insert consent"))?;
        self.audit_insert(
            "consents",
            &id.to_string(),
            &ConsentAudit {
                patient_id,
                supersedes,
                consent,
            },
        )?;
        Ok(id)
    }
}

impl Store {
    /// Enrols a patient in its own transaction.
    pub fn create_patient(&mut self, actor: &str, patient: &Patient) -> Result<RowId, StoreError> {
        self.write(actor, |writer| writer.create_patient(patient))
    }

    pub fn update_patient(
        &mut self,
        actor: &str,
        id: RowId,
        patient: &Patient,
    ) -> Result<(), StoreError> {
        self.write(actor, |writer| writer.update_patient(id, patient))
    }

    pub fn patient(&self, id: RowId) -> Result<Option<PatientRecord>, StoreError> {
        self.authorize(Action::ReadIdentity)?;
        get_patient(&self.conn, id)
            .map_err(|source| StoreError::sqlite(&self.path, "read patient", source))
    }

    pub fn patient_by_study_id(
        &self,
        study_id: &StudyId,
    ) -> Result<Option<PatientRecord>, StoreError> {
        self.authorize(Action::ReadIdentity)?;
        let read = |source| StoreError::sqlite(&self.path, "read patient", source);
        match find_patient_id(&self.conn, study_id).map_err(read)? {
            Some(id) => get_patient(&self.conn, id).map_err(read),
            None => Ok(None),
        }
    }

    /// All patients by study id, without identifying fields.
    pub fn list_patients(&self) -> Result<Vec<PatientSummary>, StoreError> {
        self.authorize(Action::ReadPatients)?;
        list_patients(&self.conn)
            .map_err(|source| StoreError::sqlite(&self.path, "list patients", source))
    }

    /// The consent history of a patient, oldest first.
    pub fn consent_history(&self, patient_id: RowId) -> Result<Vec<Consent>, StoreError> {
        self.authorize(Action::ReadPatients)?;
        let mut statement = self
            .conn
            .prepare("SELECT given, signed_on, taken_by FROM consents WHERE patient_id = ?1 ORDER BY rowid")
            .map_err(|source| StoreError::sqlite(&self.path, "read consents", source))?;
        let rows = statement
            .query_map(params![patient_id], read_consent)
            .and_then(|rows| rows.collect::<rusqlite::Result<Vec<_>>>())
            .map_err(|source| StoreError::sqlite(&self.path, "read consents", source))?;
        Ok(rows)
    }
}

/// The identity fields that differ between `old` and `new`, by column name: what the audit
/// log records instead of the values (issue 11).
fn changed_identity_fields(old: &Identity, new: &Identity) -> Vec<&'static str> {
    let mut fields = Vec::new();
    if old.full_name != new.full_name {
        fields.push("full_name");
    }
    if old.date_of_birth != new.date_of_birth {
        fields.push("date_of_birth");
    }
    if old.hospital_record_number != new.hospital_record_number {
        fields.push("hospital_record_number");
    }
    fields
}

fn find_patient_id(conn: &Connection, study_id: &StudyId) -> rusqlite::Result<Option<RowId>> {
    sql::optional(conn.query_row(
        "SELECT id FROM patients WHERE study_id = ?1",
        params![study_id.as_str()],
        |row| row.get(0),
    ))
}

fn read_consent(row: &rusqlite::Row<'_>) -> rusqlite::Result<Consent> {
    Ok(Consent {
        given: row.get(0)?,
        date: sql::opt_date_column(row, 1, "consents.signed_on")?,
        recorded_by: row.get(2)?,
    })
}

pub(crate) fn get_patient(conn: &Connection, id: RowId) -> rusqlite::Result<Option<PatientRecord>> {
    let found = sql::optional(conn.query_row(
        "SELECT p.study_id, p.sex, p.site_id, p.created_at, p.created_by,
                i.full_name, i.date_of_birth, i.hospital_record_number
         FROM patients p LEFT JOIN patient_identities i ON i.patient_id = p.id
         WHERE p.id = ?1",
        params![id],
        |row| {
            let study_id: String = row.get(0)?;
            let study_id = StudyId::parse(&study_id).map_err(|error| {
                rusqlite::Error::FromSqlConversionFailure(
                    0,
                    rusqlite::types::Type::Text,
                    Box::new(error),
                )
            })?;
            Ok((
                study_id,
                sql::opt_enum_column::<Sex>(row, 1, "patients.sex")?,
                row.get::<_, RowId>(2)?,
                row.get::<_, String>(3)?,
                row.get::<_, String>(4)?,
                match row.get::<_, Option<String>>(5)? {
                    Some(full_name) => Some(Identity {
                        full_name,
                        date_of_birth: sql::opt_date_column(
                            row,
                            6,
                            "patient_identities.date_of_birth",
                        )?,
                        hospital_record_number: row.get(7)?,
                    }),
                    None => None,
                },
            ))
        },
    ))?;
    let Some((study_id, sex, site_id, created_at, created_by, identity)) = found else {
        return Ok(None);
    };
    // Only an erasure removes the identity row (see super::erasure).
    let erased = identity.is_none();
    let identity = identity.unwrap_or(Identity {
        full_name: String::new(),
        date_of_birth: None,
        hospital_record_number: None,
    });
    let (consent_id, consent) = conn.query_row(
        "SELECT id, given, signed_on, taken_by FROM consents c
         WHERE patient_id = ?1 AND NOT EXISTS (SELECT 1 FROM consents n WHERE n.supersedes = c.id)",
        params![id],
        |row| {
            Ok((
                row.get::<_, RowId>(0)?,
                Consent {
                    given: row.get(1)?,
                    date: sql::opt_date_column(row, 2, "consents.signed_on")?,
                    recorded_by: row.get(3)?,
                },
            ))
        },
    )?;
    Ok(Some(PatientRecord {
        id,
        patient: Patient {
            study_id,
            identity,
            sex,
            consent,
        },
        site_id,
        created_at,
        created_by,
        consent_id,
        identity_erased: erased,
    }))
}

fn list_patients(conn: &Connection) -> rusqlite::Result<Vec<PatientSummary>> {
    let mut statement = conn.prepare(
        "SELECT p.id, p.study_id, p.sex, p.created_at,
                (SELECT c.given FROM consents c WHERE c.patient_id = p.id
                   AND NOT EXISTS (SELECT 1 FROM consents n WHERE n.supersedes = c.id)),
                (SELECT count(*) FROM consultations k WHERE k.patient_id = p.id)
         FROM patients p ORDER BY p.study_id",
    )?;
    let rows = statement.query_map([], |row| {
        let study_id: String = row.get(1)?;
        let study_id = StudyId::parse(&study_id).map_err(|error| {
            rusqlite::Error::FromSqlConversionFailure(
                1,
                rusqlite::types::Type::Text,
                Box::new(error),
            )
        })?;
        Ok(PatientSummary {
            id: row.get(0)?,
            study_id,
            sex: sql::opt_enum_column(row, 2, "patients.sex")?,
            created_at: row.get(3)?,
            consent_given: row.get::<_, Option<bool>>(4)?.unwrap_or(false),
            consultations: sql::opt_u32_column(row, 5, "consultations")?.unwrap_or(0),
        })
    })?;
    rows.collect()
}
