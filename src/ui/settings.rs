//! Settings screen (administrator): which device or recording feeds each camera role, the
//! landmark model, the protocol file, the idle lock time and the calibration board; saved in the data directory,
//! each change audited with the account that made it. The data directory itself is chosen at
//! start (`--data-dir`, `AIRWAY_BOOTH_DATA`) because it holds the open database. Every path
//! can be typed or chosen in the desktop's file dialog ([`super::file_dialog`]).

use std::path::PathBuf;

use super::file_dialog::{Choice, FileDialogs};

use crate::booth::settings::{SettingsFile, MAX_IDLE_LOCK_MINUTES};
use crate::booth::BoothSettings;
use crate::store::Store;

pub struct SettingsScreen {
    /// The settings as last saved (or loaded): what a change is audited against.
    saved: SettingsFile,
    edited: SettingsFile,
    protocol_text: String,
    model_text: String,
    message: Option<Result<String, String>>,
    dialogs: FileDialogs,
}

const MODEL_FILTERS: &[(&str, &[&str])] = &[
    ("Shape predictor (dlib .dat or native)", &["dat"]),
    ("All files", &["*"]),
];
const PROTOCOL_FILTERS: &[(&str, &[&str])] = &[("Protocol (JSON)", &["json"])];

impl SettingsScreen {
    /// The form on the saved settings; when they cannot be read, the form shows the defaults
    /// and says why (file and field), and saving replaces the file.
    pub fn new(
        loaded: Result<SettingsFile, crate::booth::settings::SettingsError>,
    ) -> SettingsScreen {
        let (current, unreadable) = match loaded {
            Ok(current) => (current, None),
            Err(e) => (SettingsFile::default(), Some(e)),
        };
        if let Some(problem) = unreadable {
            let mut screen = SettingsScreen::new(Ok(current));
            screen.message = Some(Err(format!(
                "The saved settings cannot be read: {problem}. The form shows the defaults; saving replaces the file."
            )));
            return screen;
        }
        SettingsScreen {
            protocol_text: current
                .protocol_file
                .as_ref()
                .map(|p| p.display().to_string())
                .unwrap_or_default(),
            model_text: current.landmark_model.display().to_string(),
            message: current.to_booth().err().map(|e| {
                Err(format!(
                    "The saved settings cannot be used, and the booth will not start until they are fixed: {e}"
                ))
            }),
            saved: current.clone(),
            edited: current,
            dialogs: FileDialogs::default(),
        }
    }

    /// The idle lock time of the settings as saved (the default when they cannot be used).
    pub fn idle_lock(&self) -> std::time::Duration {
        self.saved
            .idle_lock()
            .unwrap_or(super::sign_in::DEFAULT_IDLE_LOCK)
    }

    /// The calibration board of the settings as saved, or why it cannot be used.
    pub fn board(&self) -> Result<crate::capture::calibration::Board, String> {
        self.saved.board().map_err(|e| e.to_string())
    }

    /// Draws the screen; returns the new booth settings once saved (the settings file is
    /// written and the change audited as the store's account).
    pub fn ui(&mut self, ui: &mut egui::Ui, store: &Store) -> Option<BoothSettings> {
        let data_dir = store.data_dir();
        let mut saved = None;
        ui.heading("Settings");
        ui.label(format!(
            "Data directory: {} (choose another with --data-dir or AIRWAY_BOOTH_DATA when starting the application)",
            data_dir.root().display()
        ));
        ui.separator();
        egui::Grid::new("settings_grid")
            .num_columns(2)
            .spacing([12.0, 8.0])
            .show(ui, |ui| {
                let hint = "demo, off, /dev/video0, a recording folder, openni2 or synthetic";
                let dialogs = &mut self.dialogs;
                for (label, value) in [
                    ("Frontal camera", &mut self.edited.frontal),
                    ("Profile camera", &mut self.edited.profile),
                    ("Depth sensor", &mut self.edited.depth),
                ] {
                    let label_response = ui.label(label);
                    ui.horizontal(|ui| {
                        ui.add(
                            egui::TextEdit::singleline(value)
                                .hint_text(hint)
                                .desired_width(420.0),
                        )
                        .labelled_by(label_response.id);
                        dialogs.browse_button(
                            ui,
                            label,
                            &format!("{label}: choose a recording folder"),
                            Choice::Folder,
                            value,
                        );
                    });
                    ui.end_row();
                }
                let label = ui.label("Landmark model");
                ui.horizontal(|ui| {
                    ui.add(egui::TextEdit::singleline(&mut self.model_text).desired_width(420.0))
                        .labelled_by(label.id);
                    dialogs.browse_button(
                        ui,
                        "Landmark model",
                        "Choose the landmark model",
                        Choice::File(MODEL_FILTERS),
                        &mut self.model_text,
                    );
                });
                ui.end_row();
                let label = ui.label("Protocol file");
                ui.horizontal(|ui| {
                    ui.add(
                        egui::TextEdit::singleline(&mut self.protocol_text)
                            .hint_text("empty: the thesis protocol shipped with the application")
                            .desired_width(420.0),
                    )
                    .labelled_by(label.id);
                    dialogs.browse_button(
                        ui,
                        "Protocol file",
                        "Choose the protocol file",
                        Choice::File(PROTOCOL_FILTERS),
                        &mut self.protocol_text,
                    );
                });
                ui.end_row();
                let label = ui.label("Lock after idle (minutes)");
                ui.add(
                    egui::DragValue::new(&mut self.edited.idle_lock_minutes)
                        .range(1..=MAX_IDLE_LOCK_MINUTES),
                )
                .labelled_by(label.id);
                ui.end_row();
                let board = &mut self.edited.calibration_board;
                let label = ui.label("Calibration board");
                ui.horizontal(|ui| {
                    ui.add(egui::DragValue::new(&mut board.cols).range(2..=64))
                        .labelled_by(label.id);
                    let rows = ui.label("× rows");
                    ui.add(egui::DragValue::new(&mut board.rows).range(2..=64))
                        .labelled_by(rows.id);
                    let square = ui.label("inner corners, squares of");
                    ui.add(
                        egui::DragValue::new(&mut board.square_mm)
                            .range(1.0..=200.0)
                            .speed(0.1),
                    )
                    .labelled_by(square.id);
                    ui.label("mm (the printed chessboard of the Calibration screen)");
                });
                ui.end_row();
            });
        if ui
            .add(egui::Button::new("Save settings").min_size(egui::vec2(160.0, 34.0)))
            .clicked()
        {
            self.edited.landmark_model = PathBuf::from(self.model_text.trim());
            self.edited.protocol_file = Some(self.protocol_text.trim())
                .filter(|t| !t.is_empty())
                .map(PathBuf::from);
            let result = store
                .authorize(crate::store::Action::ChangeSettings)
                .map_err(|e| e.to_string())
                .and_then(|()| {
                    let booth = self.edited.to_booth().map_err(|e| e.to_string())?;
                    self.edited
                        .save(data_dir.root())
                        .map_err(|e| e.to_string())?;
                    Ok(booth)
                });
            self.message = Some(match result {
                Ok(booth) => {
                    let json = |file: &SettingsFile| {
                        serde_json::to_value(file).unwrap_or(serde_json::Value::Null)
                    };
                    let audited =
                        store.record_settings_change(&json(&self.saved), &json(&self.edited));
                    self.saved = self.edited.clone();
                    saved = Some(booth);
                    match audited {
                        Ok(()) => Ok("Saved. The next capture uses these settings.".into()),
                        Err(e) => Err(format!("Saved, but the change could not be audited: {e}")),
                    }
                }
                Err(e) => Err(format!("Not saved: {e}")),
            });
        }
        match &self.message {
            Some(Ok(text)) => {
                ui.label(text);
            }
            Some(Err(text)) => {
                ui.add(
                    egui::Label::new(
                        egui::RichText::new(text.as_str()).color(ui.visuals().error_fg_color),
                    )
                    .wrap(),
                );
            }
            None => {}
        }
        saved
    }
}
