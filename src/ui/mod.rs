//! The eframe application: thin screens over the store and the pipeline (rerun-style: the
//! store holds the data, the viewer only renders it and forwards the user's intents).

pub mod consultation;
mod patients;

use crate::store::{DataDir, Store};
use consultation::ConsultationScreen;
use patients::PatientsScreen;

/// Starts the GUI on `data_dir`, opening (and migrating) its database first so that a refused
/// or corrupt database is reported on the terminal before any window opens.
pub fn run(data_dir: DataDir) -> anyhow::Result<()> {
    let store = Store::open(&data_dir)?;
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_title("airway-booth")
            .with_inner_size([1280.0, 800.0])
            .with_min_inner_size([800.0, 500.0]),
        ..Default::default()
    };
    eframe::run_native(
        "airway-booth",
        options,
        Box::new(move |_cc| Ok(Box::new(BoothApp::new(store, operator_from_environment())))),
    )
    .map_err(|e| anyhow::anyhow!("cannot open the application window: {e}"))
}

/// The acting user written to the audit log: the login name until sign-in exists.
fn operator_from_environment() -> String {
    std::env::var("USER")
        .or_else(|_| std::env::var("USERNAME"))
        .unwrap_or_else(|_| "unknown-operator".to_string())
}

/// The application state shared by every screen.
pub struct BoothApp {
    store: Store,
    operator: String,
    patients: PatientsScreen,
    consultation: Option<ConsultationScreen>,
    screen: Screen,
    error: Option<String>,
}

/// Which screen fills the window.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Screen {
    Patients,
    Consultation,
}

impl BoothApp {
    pub fn new(store: Store, operator: String) -> BoothApp {
        let mut patients = PatientsScreen::default();
        patients.reload(&store);
        BoothApp { store, operator, patients, consultation: None, screen: Screen::Patients, error: None }
    }

    /// Draws one frame; separate from `eframe::App` so UI tests can drive it with kittest.
    pub fn ui(&mut self, ui: &mut egui::Ui) {
        egui::Panel::top("top_bar").show(ui, |ui| {
            ui.horizontal(|ui| {
                ui.heading("airway-booth");
                ui.separator();
                ui.selectable_value(&mut self.screen, Screen::Patients, "Patients");
                if self.consultation.is_some() {
                    ui.selectable_value(&mut self.screen, Screen::Consultation, "Consultation");
                }
                ui.with_layout(egui::Layout::right_to_left(egui::Align::Center), |ui| {
                    ui.label(format!("operator: {}", self.operator));
                    ui.separator();
                    ui.label(format!("data: {}", self.store.data_dir().root().display()));
                });
            });
        });
        egui::CentralPanel::default().show(ui, |ui| {
            if let Some(error) = &self.error {
                ui.colored_label(ui.visuals().error_fg_color, error);
            }
            match (self.screen, self.consultation.as_mut()) {
                (Screen::Consultation, Some(screen)) => screen.ui(ui, &mut self.store, &self.operator),
                _ => {
                    if let Some(patient) = self.patients.ui(ui, &mut self.store, &self.operator) {
                        let today = chrono::Local::now().date_naive();
                        match ConsultationScreen::open(&self.store, patient, today, &self.operator) {
                            Ok(screen) => {
                                self.consultation = Some(screen);
                                self.screen = Screen::Consultation;
                                self.error = None;
                            }
                            Err(e) => self.error = Some(format!("Cannot open the consultations: {e}")),
                        }
                    }
                }
            }
        });
    }
}

impl eframe::App for BoothApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        BoothApp::ui(self, ui);
    }
}
