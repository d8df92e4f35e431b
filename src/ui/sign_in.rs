//! The sign-in screen, the first start of a site, and the lock screen.
//!
//! Argon2id (the passphrase's 64 MiB derivation, each password check) takes a noticeable
//! fraction of a second, so every check runs on a worker thread with its own store
//! connection and the window keeps drawing ("Checking…").

use std::sync::mpsc::{self, Receiver, TryRecvError};
use std::time::{Duration, Instant};

use crate::store::{DataDir, Store, StoreError};

/// What the data directory needs before a session exists.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Start {
    /// No database yet: choose the site passphrase and create the administrator.
    NewSite,
    /// A plain database without accounts (from before sign-in existed): create the administrator.
    FirstAdministrator,
    /// Sign in (after the passphrase when the directory is encrypted).
    SignIn { encrypted: bool },
}

/// The screen shown until an account has signed in.
pub struct SignInScreen {
    data_dir: DataDir,
    start: Start,
    passphrase: String,
    passphrase_again: String,
    name: String,
    password: String,
    password_again: String,
    error: Option<String>,
    pending: Option<Receiver<Result<Store, StoreError>>>,
}

impl SignInScreen {
    pub fn new(data_dir: DataDir) -> Self {
        let start = if data_dir.is_encrypted() {
            if data_dir.database_path().exists() {
                Start::SignIn { encrypted: true }
            } else {
                Start::NewSite
            }
        } else if !data_dir.database_path().exists() {
            Start::NewSite
        } else {
            match Store::default_administrator(&data_dir) {
                Ok(None) => Start::FirstAdministrator,
                _ => Start::SignIn { encrypted: false },
            }
        };
        SignInScreen {
            data_dir,
            start,
            passphrase: String::new(),
            passphrase_again: String::new(),
            name: String::new(),
            password: String::new(),
            password_again: String::new(),
            error: None,
            pending: None,
        }
    }

    /// Draws the screen; returns the signed-in store once a check succeeded.
    pub fn ui(&mut self, ui: &mut egui::Ui) -> Option<Store> {
        if let Some(store) = self.poll(ui.ctx()) {
            return Some(store);
        }
        ui.vertical_centered(|ui| {
            ui.add_space(60.0);
            ui.heading("airway-booth");
            ui.label(format!("data: {}", self.data_dir.root().display()));
            ui.add_space(16.0);
            let (title, new_site) = match self.start {
                Start::NewSite => ("First start: create this site", true),
                Start::FirstAdministrator => ("First start: create the administrator", false),
                Start::SignIn { .. } => ("Sign in with your account", false),
            };
            ui.heading(title);
            ui.add_space(8.0);
            let mut submit = false;
            // A fixed-width block, so the form sits centred under the heading.
            ui.allocate_ui(egui::vec2(400.0, 0.0), |ui| {
                egui::Grid::new("sign_in_form")
                    .num_columns(2)
                    .spacing([12.0, 8.0])
                    .show(ui, |ui| {
                        if matches!(
                            self.start,
                            Start::NewSite | Start::SignIn { encrypted: true }
                        ) {
                            submit |= secret_row(ui, "Site passphrase", &mut self.passphrase);
                            if new_site {
                                submit |=
                                    secret_row(ui, "Passphrase again", &mut self.passphrase_again);
                            }
                        }
                        let label = ui.label(if matches!(self.start, Start::SignIn { .. }) {
                            "Account"
                        } else {
                            "Administrator name"
                        });
                        ui.add(egui::TextEdit::singleline(&mut self.name).desired_width(260.0))
                            .labelled_by(label.id);
                        ui.end_row();
                        submit |= secret_row(ui, "Password", &mut self.password);
                        if !matches!(self.start, Start::SignIn { .. }) {
                            submit |= secret_row(ui, "Password again", &mut self.password_again);
                        }
                    });
            });
            ui.add_space(8.0);
            if self.pending.is_some() {
                ui.horizontal(|ui| {
                    ui.spinner();
                    ui.label("Checking…");
                });
            } else {
                let button = if matches!(self.start, Start::SignIn { .. }) {
                    "Sign in"
                } else {
                    "Create and sign in"
                };
                if ui.button(button).clicked() || submit {
                    self.submit(ui.ctx());
                }
            }
            if let Some(error) = &self.error {
                ui.colored_label(ui.visuals().error_fg_color, error);
            }
        });
        None
    }

    fn submit(&mut self, ctx: &egui::Context) {
        let new_site = self.start == Start::NewSite;
        let creating = !matches!(self.start, Start::SignIn { .. });
        if new_site && self.passphrase != self.passphrase_again {
            self.error = Some("The two passphrases differ.".into());
            return;
        }
        if creating && self.password != self.password_again {
            self.error = Some("The two passwords differ.".into());
            return;
        }
        self.error = None;
        let (sender, receiver) = mpsc::channel();
        let data_dir = self.data_dir.clone();
        let start = self.start;
        let passphrase = std::mem::take(&mut self.passphrase);
        self.passphrase_again.clear();
        let name = self.name.trim().to_owned();
        let password = std::mem::take(&mut self.password);
        self.password_again.clear();
        let ctx = ctx.clone();
        std::thread::spawn(move || {
            let result = (|| {
                let data_dir = match start {
                    Start::NewSite => data_dir.create_encrypted(&passphrase)?,
                    Start::SignIn { encrypted: true } => data_dir.unlock(&passphrase)?,
                    _ => data_dir,
                };
                if creating {
                    Store::open(&data_dir)?.create_first_administrator(&name, &password)?;
                }
                Store::sign_in(&data_dir, &name, &password)
            })();
            let _ = sender.send(result);
            ctx.request_repaint();
        });
        self.pending = Some(receiver);
    }

    fn poll(&mut self, ctx: &egui::Context) -> Option<Store> {
        let receiver = self.pending.as_ref()?;
        match receiver.try_recv() {
            Ok(Ok(store)) => {
                self.pending = None;
                Some(store)
            }
            Ok(Err(error)) => {
                self.pending = None;
                if self.start == Start::NewSite && self.data_dir.is_encrypted() {
                    // The key was written; what remains is the administrator.
                    self.start = Start::SignIn { encrypted: true };
                }
                self.error = Some(error.to_string());
                None
            }
            Err(TryRecvError::Empty) => {
                ctx.request_repaint_after(Duration::from_millis(50));
                None
            }
            Err(TryRecvError::Disconnected) => {
                self.pending = None;
                self.error = Some("The sign-in check stopped unexpectedly.".into());
                None
            }
        }
    }
}

fn secret_row(ui: &mut egui::Ui, label: &str, value: &mut String) -> bool {
    let label = ui.label(label);
    let response = ui
        .add(
            egui::TextEdit::singleline(value)
                .password(true)
                .desired_width(260.0),
        )
        .labelled_by(label.id);
    ui.end_row();
    response.lost_focus() && ui.input(|i| i.key_pressed(egui::Key::Enter))
}

/// Default idle time before the screen locks (issue 11).
pub const DEFAULT_IDLE_LOCK: Duration = Duration::from_secs(5 * 60);

/// The lock over a signed-in window: idle timer, lock on demand, unlock with the password.
/// Locking hides the screens but keeps their state: an unsaved form stays as typed and a
/// running booth keeps recording to the store on its own thread.
pub struct Lock {
    idle_limit: Duration,
    last_activity: Instant,
    locked: bool,
    password: String,
    error: Option<String>,
    pending: Option<Receiver<Result<(), StoreError>>>,
}

impl Lock {
    pub fn new(idle_limit: Duration) -> Self {
        Lock {
            idle_limit,
            last_activity: Instant::now(),
            locked: false,
            password: String::new(),
            error: None,
            pending: None,
        }
    }

    pub fn set_idle_limit(&mut self, idle_limit: Duration) {
        self.idle_limit = idle_limit;
    }

    pub fn idle_limit(&self) -> Duration {
        self.idle_limit
    }

    pub fn is_locked(&self) -> bool {
        self.locked
    }

    pub fn lock(&mut self) {
        self.locked = true;
        self.password.clear();
        self.error = None;
    }

    /// Notes input and locks after the idle limit; schedules the repaint that will lock.
    pub fn watch(&mut self, ctx: &egui::Context) {
        if self.locked {
            return;
        }
        let active = ctx.input(|i| !i.events.is_empty() || i.pointer.is_moving());
        let now = Instant::now();
        if active {
            self.last_activity = now;
        }
        let idle = now.saturating_duration_since(self.last_activity);
        if idle >= self.idle_limit {
            self.lock();
        } else {
            ctx.request_repaint_after(self.idle_limit - idle);
        }
    }

    /// The lock screen; unlocking checks `account`'s password on a worker with its own
    /// connection to `data_dir` (rate-limited and audited like a sign-in).
    pub fn ui(&mut self, ui: &mut egui::Ui, data_dir: &DataDir, account: &str) {
        if let Some(receiver) = &self.pending {
            match receiver.try_recv() {
                Ok(Ok(())) => {
                    self.pending = None;
                    self.locked = false;
                    self.last_activity = Instant::now();
                    return;
                }
                Ok(Err(error)) => {
                    self.pending = None;
                    self.error = Some(error.to_string());
                }
                Err(TryRecvError::Empty) => {
                    ui.ctx().request_repaint_after(Duration::from_millis(50))
                }
                Err(TryRecvError::Disconnected) => {
                    self.pending = None;
                    self.error = Some("The password check stopped unexpectedly.".into());
                }
            }
        }
        ui.vertical_centered(|ui| {
            ui.add_space(80.0);
            ui.heading("Locked");
            ui.label(format!(
                "Signed in as {account}. Enter the password to continue."
            ));
            ui.add_space(8.0);
            let mut submit = false;
            ui.allocate_ui(egui::vec2(340.0, 0.0), |ui| {
                egui::Grid::new("unlock_form")
                    .num_columns(2)
                    .show(ui, |ui| {
                        submit = secret_row(ui, "Password", &mut self.password);
                    });
            });
            if self.pending.is_some() {
                ui.horizontal(|ui| {
                    ui.spinner();
                    ui.label("Checking…");
                });
            } else if ui.button("Unlock").clicked() || submit {
                let (sender, receiver) = mpsc::channel();
                let data_dir = data_dir.clone();
                let password = std::mem::take(&mut self.password);
                let ctx = ui.ctx().clone();
                std::thread::spawn(move || {
                    let result = Store::open(&data_dir)
                        .and_then(|mut store| store.confirm_password(&password));
                    let _ = sender.send(result);
                    ctx.request_repaint();
                });
                self.pending = Some(receiver);
                self.error = None;
            }
            if let Some(error) = &self.error {
                ui.colored_label(ui.visuals().error_fg_color, error);
            }
        });
    }
}
