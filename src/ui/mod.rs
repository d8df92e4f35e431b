//! The eframe application: thin screens over the store and the pipeline (rerun-style: the
//! store holds the data, the viewer only renders it and forwards the user's intents).

mod audit;
mod capture;
pub mod consultation;
mod models;
mod patients;
pub mod prediction_panel;
mod settings;
pub mod sign_in;

use crate::booth::settings::SettingsFile;
use crate::booth::{BoothRunner, BoothSettings};
use crate::store::{DataDir, Store};
use capture::CaptureScreen;
use consultation::ConsultationScreen;
use models::ModelsScreen;
use patients::PatientsScreen;
use settings::SettingsScreen;

/// Starts the GUI on `data_dir`: the sign-in screen (or the first start of a new site),
/// then the application as the signed-in account.
pub fn run(data_dir: DataDir) -> anyhow::Result<()> {
    data_dir.create()?;
    // Settings that no longer work (a model or protocol file moved) are reported on the
    // Settings screen; the booth falls back to the embedded defaults meanwhile.
    let file = crate::booth::settings::SettingsFile::load(data_dir.root());
    let settings = file.as_ref().ok().and_then(|f| f.to_booth().ok());
    let settings = match settings {
        Some(settings) => settings,
        None => BoothSettings::demo()?,
    };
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
        Box::new(move |_cc| Ok(Box::new(Application::new(data_dir, settings)))),
    )
    .map_err(|e| anyhow::anyhow!("cannot open the application window: {e}"))
}

/// Environment variable that sets the idle time before the window locks, in minutes
/// (default [`sign_in::DEFAULT_IDLE_LOCK`]).
pub const IDLE_LOCK_ENV: &str = "AIRWAY_BOOTH_IDLE_LOCK_MINUTES";

/// The idle lock time from [`IDLE_LOCK_ENV`], or the default.
fn idle_lock_from_environment() -> std::time::Duration {
    std::env::var(IDLE_LOCK_ENV)
        .ok()
        .and_then(|text| text.trim().parse::<f64>().ok())
        .filter(|minutes| minutes.is_finite() && *minutes > 0.0)
        .map_or(sign_in::DEFAULT_IDLE_LOCK, |minutes| {
            std::time::Duration::from_secs_f64(minutes * 60.0)
        })
}

/// The window: the sign-in screen until an account has signed in, then the application.
pub struct Application {
    settings: BoothSettings,
    phase: Phase,
}

enum Phase {
    SignIn(sign_in::SignInScreen),
    Running(Box<BoothApp>),
}

impl Application {
    pub fn new(data_dir: DataDir, settings: BoothSettings) -> Self {
        Application {
            settings,
            phase: Phase::SignIn(sign_in::SignInScreen::new(data_dir)),
        }
    }

    /// The signed-in application, once there is one.
    pub fn booth_app(&mut self) -> Option<&mut BoothApp> {
        match &mut self.phase {
            Phase::Running(app) => Some(app),
            Phase::SignIn(_) => None,
        }
    }

    pub fn ui(&mut self, ui: &mut egui::Ui) {
        match &mut self.phase {
            Phase::Running(app) => app.ui(ui),
            Phase::SignIn(screen) => {
                let signed_in = egui::CentralPanel::default()
                    .show(ui, |ui| screen.ui(ui))
                    .inner;
                if let Some(store) = signed_in {
                    let account = store
                        .session()
                        .account_name()
                        .unwrap_or_default()
                        .to_owned();
                    let app = BoothApp::new(store, account, self.settings.clone());
                    self.phase = Phase::Running(Box::new(app));
                }
            }
        }
    }
}

impl eframe::App for Application {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        Application::ui(self, ui);
    }
}

/// Whether the store's session may do `action` (screens hide what it may not; the store
/// refuses it anyway).
fn may(store: &Store, action: crate::store::Action) -> bool {
    store.session().role().is_none_or(|role| role.may(action))
}

/// The application state shared by every screen.
pub struct BoothApp {
    store: Store,
    operator: String,
    patients: PatientsScreen,
    consultation: Option<ConsultationScreen>,
    capture: Option<CaptureScreen>,
    settings: BoothSettings,
    settings_screen: SettingsScreen,
    models: ModelsScreen,
    screen: Screen,
    error: Option<String>,
    lock: sign_in::Lock,
    audit: audit::AuditScreen,
}

/// Which screen fills the window.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Screen {
    Patients,
    Consultation,
    Capture,
    Models,
    Settings,
    Audit,
}

impl BoothApp {
    /// The application on `store`, acting as `operator`, capturing with `settings`.
    pub fn new(store: Store, operator: String, settings: BoothSettings) -> BoothApp {
        let mut patients = PatientsScreen::default();
        patients.reload(&store);
        let data_root = store.data_dir().root().to_path_buf();
        BoothApp {
            store,
            operator,
            patients,
            consultation: None,
            capture: None,
            settings,
            settings_screen: SettingsScreen::new(
                SettingsFile::load(&data_root).unwrap_or_default(),
            ),
            models: ModelsScreen::default(),
            screen: Screen::Patients,
            error: None,
            lock: sign_in::Lock::new(idle_lock_from_environment()),
            audit: audit::AuditScreen::default(),
        }
    }

    /// Sets the idle time after which the window locks.
    pub fn with_idle_lock(mut self, idle: std::time::Duration) -> Self {
        self.lock.set_idle_limit(idle);
        self
    }

    /// Whether the window is locked.
    pub fn is_locked(&self) -> bool {
        self.lock.is_locked()
    }

    /// Draws one frame; separate from `eframe::App` so UI tests can drive it with kittest.
    pub fn ui(&mut self, ui: &mut egui::Ui) {
        self.models.poll(ui.ctx(), &self.store);
        let signed_in = self.store.session().account_name().map(str::to_owned);
        if let Some(account) = &signed_in {
            self.lock.watch(ui.ctx());
            if self.lock.is_locked() {
                // Only the screen locks: the screens keep their state and the booth thread
                // keeps recording.
                let data_dir = self.store.data_dir().clone();
                egui::CentralPanel::default().show(ui, |ui| self.lock.ui(ui, &data_dir, account));
                return;
            }
        }
        egui::Panel::top("top_bar").show(ui, |ui| {
            ui.horizontal(|ui| {
                ui.heading("airway-booth");
                ui.separator();
                ui.selectable_value(&mut self.screen, Screen::Patients, "Patients");
                if self.consultation.is_some() {
                    ui.selectable_value(&mut self.screen, Screen::Consultation, "Consultation");
                }
                if self.capture.is_some() {
                    ui.selectable_value(&mut self.screen, Screen::Capture, "Capture");
                }
                ui.selectable_value(&mut self.screen, Screen::Models, "Models");
                ui.selectable_value(&mut self.screen, Screen::Settings, "Settings");
                if self.store.session().role().is_some()
                    && may(&self.store, crate::store::Action::ReadAudit)
                {
                    ui.selectable_value(&mut self.screen, Screen::Audit, "Audit");
                }
                ui.with_layout(egui::Layout::right_to_left(egui::Align::Center), |ui| {
                    if signed_in.is_some() && ui.button("Lock").clicked() {
                        self.lock.lock();
                    }
                    match self.store.session().role() {
                        Some(role) => ui.label(format!("signed in: {} ({role})", self.operator)),
                        None => ui.label(format!("operator: {}", self.operator)),
                    };
                    ui.separator();
                    ui.label(format!("data: {}", self.store.data_dir().root().display()));
                });
            });
        });
        egui::CentralPanel::default().show(ui, |ui| {
            if let Some(error) = &self.error {
                ui.colored_label(ui.visuals().error_fg_color, error);
            }
            match (
                self.screen,
                self.consultation.as_mut(),
                self.capture.as_mut(),
            ) {
                (Screen::Settings, _, _) => {
                    let data_dir = self.store.data_dir().clone();
                    if let Some(settings) = self.settings_screen.ui(ui, &data_dir) {
                        self.settings = settings;
                    }
                }
                (Screen::Audit, _, _) => self.audit.ui(ui, &self.store),
                (Screen::Models, _, _) => self.models.ui(ui, &self.store, &self.operator),
                (Screen::Capture, _, Some(capture)) => capture.ui(
                    ui,
                    &mut self.store,
                    &self.operator,
                    self.models.generation(),
                ),
                (Screen::Consultation, Some(screen), _) => {
                    if let Some(consultation) = screen.ui(ui, &mut self.store, &self.operator) {
                        self.start_capture(consultation);
                    }
                }
                _ => {
                    if let Some(patient) = self.patients.ui(ui, &mut self.store, &self.operator) {
                        let today = chrono::Local::now().date_naive();
                        match ConsultationScreen::open(&self.store, patient, today, &self.operator)
                        {
                            Ok(screen) => {
                                self.consultation = Some(screen);
                                self.screen = Screen::Consultation;
                                self.error = None;
                            }
                            Err(e) => {
                                self.error = Some(format!("Cannot open the consultations: {e}"))
                            }
                        }
                    }
                }
            }
        });
    }
}

impl BoothApp {
    /// Starts the booth on `consultation` (resuming at its first step without an outcome).
    pub fn start_capture(&mut self, consultation: crate::store::RowId) {
        self.capture = None;
        let data_dir = self.store.data_dir().clone();
        match BoothRunner::start(
            &data_dir,
            consultation,
            &self.operator,
            self.settings.clone(),
        ) {
            Ok(runner) => {
                self.capture = Some(CaptureScreen::new(runner, consultation));
                self.screen = Screen::Capture;
                self.error = None;
            }
            Err(e) => self.error = Some(format!("Cannot start the booth: {e}")),
        }
    }
}

impl BoothApp {
    /// Trains difficulty models with `protocol` instead of the thesis protocol: smaller forests
    /// for tests through the window; the partitions and seed chosen on the Models screen apply.
    pub fn with_training_protocol(
        mut self,
        protocol: crate::predict::protocol::ProtocolConfig,
    ) -> Self {
        self.models.set_protocol(protocol);
        self
    }

    /// The running booth's state, when the capture screen is open.
    pub fn booth_view(&self) -> Option<crate::booth::BoothView> {
        self.capture.as_ref().map(|c| c.booth_view())
    }
}

impl eframe::App for BoothApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        BoothApp::ui(self, ui);
    }
}
