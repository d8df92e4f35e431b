//! The eframe application: thin screens over the store and the pipeline (rerun-style: the
//! store holds the data, the viewer only renders it and forwards the user's intents).

mod capture;
pub mod consultation;
mod models;
mod patients;
pub mod prediction_panel;
mod scans;
mod settings;
pub mod viewer;

use crate::booth::settings::SettingsFile;
use crate::booth::{BoothRunner, BoothSettings};
use crate::store::{DataDir, Store};
use capture::CaptureScreen;
use consultation::ConsultationScreen;
use models::ModelsScreen;
use patients::PatientsScreen;
use scans::ScansScreen;
use settings::SettingsScreen;

/// Starts the GUI on `data_dir`, opening (and migrating) its database first so that a refused
/// or corrupt database is reported on the terminal before any window opens.
pub fn run(data_dir: DataDir) -> anyhow::Result<()> {
    let store = Store::open(&data_dir)?;
    // Settings that no longer work (a model or protocol file moved) are reported on the
    // Settings screen; the booth falls back to the embedded defaults meanwhile.
    let file = crate::booth::settings::SettingsFile::load(data_dir.root());
    let settings = file.as_ref().ok().and_then(|f| f.to_booth().ok());
    let settings = match settings {
        Some(settings) => settings,
        None => BoothSettings::demo()?,
    };
    eframe::run_native(
        "airway-booth",
        native_options(),
        Box::new(move |cc| {
            let app = BoothApp::new(store, operator_from_environment(), settings);
            Ok(Box::new(match cc.wgpu_render_state.as_ref() {
                Some(render_state) => app.with_viewer_gpu(render_state, &native_options()),
                None => app,
            }))
        }),
    )
    .map_err(|e| anyhow::anyhow!("cannot open the application window: {e}"))
}

/// The window's options: the wgpu renderer, which the scan viewer's paint callbacks need
/// (`ui::viewer::gpu`); egui's pass keeps eframe's defaults (no depth buffer, no MSAA), the
/// viewer renders its 3D scene into its own targets.
pub fn native_options() -> eframe::NativeOptions {
    eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_title("airway-booth")
            .with_inner_size([1280.0, 800.0])
            .with_min_inner_size([800.0, 500.0]),
        renderer: eframe::Renderer::Wgpu,
        ..Default::default()
    }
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
    capture: Option<CaptureScreen>,
    settings: BoothSettings,
    settings_screen: SettingsScreen,
    models: ModelsScreen,
    scans: ScansScreen,
    screen: Screen,
    error: Option<String>,
}

/// Which screen fills the window.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Screen {
    Patients,
    Consultation,
    Capture,
    Models,
    Scans,
    Settings,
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
            scans: ScansScreen::new(false),
            screen: Screen::Patients,
            error: None,
        }
    }

    /// Draws one frame; separate from `eframe::App` so UI tests can drive it with kittest.
    pub fn ui(&mut self, ui: &mut egui::Ui) {
        self.models.poll(ui.ctx(), &self.store);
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
                ui.selectable_value(&mut self.screen, Screen::Scans, "Scans");
                ui.selectable_value(&mut self.screen, Screen::Settings, "Settings");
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
                (Screen::Models, _, _) => self.models.ui(ui, &self.store, &self.operator),
                (Screen::Scans, _, _) => self.scans.ui(ui, &mut self.store, &self.operator),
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

    /// Installs the scan viewer's renderer in `render_state`, whose egui pass is built from
    /// `options` (eframe) — or, for tests, [`BoothApp::with_viewer_pass`].
    pub fn with_viewer_gpu(
        self,
        render_state: &egui_wgpu::RenderState,
        options: &eframe::NativeOptions,
    ) -> Self {
        let pass = viewer::gpu::PassFormat::of_native(render_state.target_format, options);
        self.with_viewer_pass(render_state, pass)
    }

    /// Installs the scan viewer's renderer for an egui pass of format `pass`.
    pub fn with_viewer_pass(
        mut self,
        render_state: &egui_wgpu::RenderState,
        pass: viewer::gpu::PassFormat,
    ) -> Self {
        viewer::gpu::ViewerGpu::install(render_state, pass);
        self.scans = ScansScreen::new(true);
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
