//! The audit viewer (administrator): filter by patient, account, table, action and date,
//! export the result as CSV. The store refuses every other role.

use std::path::PathBuf;

use super::file_dialog::{Choice, FileDialogs};
use crate::domain::StudyId;
use crate::store::audit::{action_text, write_audit_csv, AuditAction, AuditEntry, AuditFilter};
use crate::store::Store;

const ACTIONS: [AuditAction; 6] = [
    AuditAction::Insert,
    AuditAction::Update,
    AuditAction::Delete,
    AuditAction::Erase,
    AuditAction::SignIn,
    AuditAction::SignInFailed,
];

#[derive(Default)]
pub struct AuditScreen {
    patient: String,
    account: String,
    table: String,
    action: Option<AuditAction>,
    from: String,
    to: String,
    export_path: String,
    /// The CSV file chooser (off the UI thread; remembers its last folder).
    dialogs: FileDialogs,
    entries: Vec<AuditEntry>,
    message: Option<(bool, String)>,
    loaded: bool,
}

impl AuditScreen {
    pub fn ui(&mut self, ui: &mut egui::Ui, store: &Store) {
        if !self.loaded {
            self.reload(store);
        }
        ui.heading("Audit log");
        let mut apply = false;
        ui.horizontal_wrapped(|ui| {
            for (label, value, hint) in [
                ("Patient", &mut self.patient, "study id"),
                ("Account", &mut self.account, "name"),
                ("Table", &mut self.table, "e.g. consultations"),
                ("From", &mut self.from, "YYYY-MM-DD"),
                ("To", &mut self.to, "YYYY-MM-DD"),
            ] {
                let label = ui.label(label);
                ui.add(
                    egui::TextEdit::singleline(value)
                        .hint_text(hint)
                        .desired_width(120.0),
                )
                .labelled_by(label.id);
            }
            egui::ComboBox::from_label("Action")
                .selected_text(self.action.map_or("any".to_owned(), action_text))
                .show_ui(ui, |ui| {
                    ui.selectable_value(&mut self.action, None, "any");
                    for action in ACTIONS {
                        ui.selectable_value(&mut self.action, Some(action), action_text(action));
                    }
                });
            apply = ui.button("Apply").clicked();
        });
        if apply {
            self.reload(store);
        }
        ui.horizontal(|ui| {
            let label = ui.label("Export CSV to");
            ui.add(
                egui::TextEdit::singleline(&mut self.export_path)
                    .hint_text("/path/to/audit.csv")
                    .desired_width(320.0),
            )
            .labelled_by(label.id);
            self.dialogs.browse_button(
                ui,
                "audit_export",
                "Export the audit log as CSV",
                Choice::Save {
                    filters: &[("CSV", &["csv"])],
                    file_name: "audit.csv",
                },
                &mut self.export_path,
            );
            if ui.button("Export").clicked() {
                self.export();
            }
        });
        if let Some((ok, message)) = &self.message {
            let color = if *ok {
                ui.visuals().text_color()
            } else {
                ui.visuals().error_fg_color
            };
            ui.colored_label(color, message);
        }
        ui.label(format!("{} entries", self.entries.len()));
        egui::ScrollArea::vertical().show(ui, |ui| {
            egui::Grid::new("audit_table")
                .striped(true)
                .num_columns(5)
                .spacing([16.0, 4.0])
                .show(ui, |ui| {
                    for title in ["When", "Account", "Action", "Table", "Row"] {
                        ui.strong(title);
                    }
                    ui.end_row();
                    for entry in &self.entries {
                        ui.label(&entry.at);
                        ui.label(&entry.actor);
                        ui.label(action_text(entry.action));
                        ui.label(&entry.table_name);
                        ui.label(&entry.row_id);
                        ui.end_row();
                    }
                });
        });
    }

    fn filter(&self, store: &Store) -> Result<AuditFilter, String> {
        let text = |value: &str| Some(value.trim().to_owned()).filter(|v| !v.is_empty());
        let date = |value: &str, field: &str| match text(value) {
            None => Ok(None),
            Some(value) => chrono::NaiveDate::parse_from_str(&value, "%Y-%m-%d")
                .map(Some)
                .map_err(|_| format!("{field}: {value:?} is not a date YYYY-MM-DD")),
        };
        let patient = match text(&self.patient) {
            None => None,
            Some(value) => {
                let study_id = StudyId::parse(&value).map_err(|e| format!("Patient: {e}"))?;
                let record = store
                    .patient_by_study_id(&study_id)
                    .map_err(|e| e.to_string())?
                    .ok_or_else(|| format!("Patient: no patient {study_id}"))?;
                Some(record.id)
            }
        };
        Ok(AuditFilter {
            patient,
            account: text(&self.account),
            table: text(&self.table),
            action: self.action,
            from: date(&self.from, "From")?,
            to: date(&self.to, "To")?,
        })
    }

    fn reload(&mut self, store: &Store) {
        self.loaded = true;
        match self
            .filter(store)
            .and_then(|filter| store.audit_entries(&filter).map_err(|e| e.to_string()))
        {
            Ok(entries) => {
                self.entries = entries;
                self.message = None;
            }
            Err(error) => self.message = Some((false, error)),
        }
    }

    fn export(&mut self) {
        let path = PathBuf::from(self.export_path.trim());
        if path.as_os_str().is_empty() {
            self.message = Some((false, "Choose a file to export to.".into()));
            return;
        }
        let result = std::fs::File::create(&path)
            .map_err(|e| e.to_string())
            .and_then(|file| write_audit_csv(&self.entries, file).map_err(|e| e.to_string()));
        self.message = Some(match result {
            Ok(()) => (
                true,
                format!(
                    "{} entries exported to {}",
                    self.entries.len(),
                    path.display()
                ),
            ),
            Err(error) => (
                false,
                format!("Cannot export to {}: {error}", path.display()),
            ),
        });
    }
}
