//! Capture screen: the live streams side by side with the landmark overlay, the current step's
//! instruction, gate indicators saying what the patient must do, the countdown, fps and
//! latency, and big keyboard-operable controls for an operator standing beside the patient
//! (space = capture now, R = retake, N = skip). Then the review of every captured step.

use std::sync::Arc;

use super::prediction_panel::{PredictionPanel, RefreshKey};
use super::review::ReviewPanel;
use crate::booth::fuser::{FuseRequest, ScanFuser};
use crate::booth::{BoothCommand, BoothRunner, BoothView, StreamView};
use crate::capture::calibration::IntrinsicsOrigin;
use crate::domain::{CaptureSource, SourceKind};
use crate::protocol::{Phase, StepOutcome};
use crate::store::{RowId, Store};

/// The 68-point fit's dots on the live image.
const FIT_68_COLOUR: egui::Color32 = egui::Color32::from_rgb(80, 230, 120);
/// The booth template's rings on the live image (frontal 99, profile 52).
const TEMPLATE_COLOUR: egui::Color32 = egui::Color32::from_rgb(255, 80, 220);

/// A texture cached per stream, re-uploaded only when the booth publishes a new frame.
struct StreamTexture {
    source: Arc<image::RgbImage>,
    texture: egui::TextureHandle,
}

pub struct CaptureScreen {
    runner: BoothRunner,
    consultation: RowId,
    reason: String,
    reason_missing: bool,
    textures: Vec<(crate::capture::StreamRole, StreamTexture)>,
    /// Step illustrations by file, or why a file could not be shown.
    illustrations: Vec<(std::path::PathBuf, Result<egui::TextureHandle, String>)>,
    review: Option<ReviewPanel>,
    prediction: PredictionPanel,
    /// Streams the settings feed from the demo or a synthetic sensor (role, what), known
    /// before the booth thread has identified the sources.
    non_patient: Vec<(&'static str, &'static str)>,
    /// Depth clips of this booth run handed to the fusion worker (a prefix of
    /// `BoothView::depth_clips_stored`; the rest wait for room in its queue).
    fusions_submitted: usize,
}

impl CaptureScreen {
    pub fn new(
        runner: BoothRunner,
        consultation: RowId,
        non_patient: Vec<(&'static str, &'static str)>,
    ) -> CaptureScreen {
        CaptureScreen {
            runner,
            consultation,
            reason: String::new(),
            reason_missing: false,
            textures: Vec::new(),
            illustrations: Vec::new(),
            review: None,
            prediction: PredictionPanel::new(consultation),
            non_patient,
            fusions_submitted: 0,
        }
    }

    /// The booth's latest state.
    pub fn booth_view(&self) -> BoothView {
        self.runner.view()
    }

    /// Sends an operator command to the booth, as the screen's buttons do.
    pub fn send(&self, command: BoothCommand) {
        self.runner.send(command);
    }

    /// Draws the screen; `models_generation` changes when a model is trained, so that the
    /// prediction panel reads the prediction again.
    pub fn ui(
        &mut self,
        ui: &mut egui::Ui,
        store: &mut Store,
        operator: &str,
        models_generation: u64,
        fuser: Option<&ScanFuser>,
    ) {
        let view = self.runner.view();
        if let Some(fuser) = fuser {
            self.submit_fusions(&view, fuser);
        }
        // Keep the live view moving while the booth runs.
        ui.ctx()
            .request_repaint_after(std::time::Duration::from_millis(30));
        if let Some(fatal) = &view.fatal {
            ui.colored_label(
                ui.visuals().error_fg_color,
                format!("The booth stopped: {fatal}"),
            );
        }
        self.provenance_banner_ui(ui, &view);
        // The review grid lists every step with its outcome, so the review leaves out the step
        // list and gives its width to the grid beside the prediction panel.
        if !view.finished {
            egui::Panel::left("steps")
                .resizable(false)
                .default_size(230.0)
                .show(ui, |ui| steps_ui(ui, &view));
        }
        egui::Panel::bottom("controls").show(ui, |ui| self.controls_ui(ui, &view));
        let refresh = RefreshKey {
            captures_stored: view.captures_stored,
            models_generation,
        };
        egui::Panel::right("prediction")
            .resizable(false)
            .default_size(300.0)
            .show(ui, |ui| {
                egui::ScrollArea::vertical().show(ui, |ui| self.prediction.ui(ui, store, refresh))
            });
        egui::CentralPanel::default().show(ui, |ui| {
            if view.finished {
                let review = self
                    .review
                    .get_or_insert_with(|| ReviewPanel::new(self.consultation, store));
                if let Some(step_id) = review.ui(ui, &view, store, operator, fuser) {
                    self.runner.send(BoothCommand::Retake { step_id });
                }
            } else {
                ui.horizontal_top(|ui| {
                    self.illustration_ui(ui, &view);
                    ui.vertical(|ui| instruction_ui(ui, &view));
                });
                self.streams_ui(ui, &view);
            }
        });
    }

    /// Hands every newly stored depth clip to the fusion worker, in order; a clip the full
    /// queue does not take is offered again on the next frame.
    fn submit_fusions(&mut self, view: &BoothView, fuser: &ScanFuser) {
        for (step_id, step_title) in view.depth_clips_stored.iter().skip(self.fusions_submitted) {
            let request = FuseRequest {
                consultation: self.consultation,
                step_id: step_id.clone(),
                step_title: step_title.clone(),
            };
            if fuser.submit(request).is_err() {
                break;
            }
            self.fusions_submitted += 1;
        }
    }

    fn controls_ui(&mut self, ui: &mut egui::Ui, view: &BoothView) {
        let typing = ui.ctx().memory(|m| m.focused().is_some());
        let (space, r, n, enter) = ui.input(|i| {
            (
                i.key_pressed(egui::Key::Space),
                i.key_pressed(egui::Key::R),
                i.key_pressed(egui::Key::N),
                i.key_pressed(egui::Key::Enter),
            )
        });
        ui.add_space(6.0);
        ui.horizontal(|ui| {
            let big = |text: &str| {
                egui::Button::new(egui::RichText::new(text).size(22.0))
                    .min_size(egui::vec2(190.0, 48.0))
            };
            let capture = ui
                .add_enabled(!view.finished, big("Capture now (Space)"))
                .clicked()
                || (space && !typing);
            let retake = ui
                .add_enabled(view.current.is_some() || view.finished, big("Retake (R)"))
                .clicked()
                || (r && !typing);
            let skip = ui.add_enabled(!view.finished, big("Skip (N)")).clicked() || (n && !typing);
            if view.confirmation.is_some() {
                let ready = view.phase == Some(Phase::AwaitingConfirmation);
                let confirm = ui
                    .add_enabled(ready, big("Confirm pose (Enter)"))
                    .on_disabled_hover_text("Every check must show OK first")
                    .clicked()
                    || (enter && ready && !typing);
                if confirm {
                    self.runner.send(BoothCommand::ConfirmPose);
                }
            }
            ui.vertical(|ui| {
                let label = ui.label("Reason (needed to capture by hand or skip):");
                // A fixed id: the Confirm button appears before this field on the steps the
                // operator confirms, which would shift an automatic id, drop the focus while
                // the reason is typed, and turn its letters into the shortcuts (N skips, R
                // retakes the previous step).
                let edit = ui.add(
                    egui::TextEdit::singleline(&mut self.reason)
                        .id(egui::Id::unique("booth-manual-capture-reason"))
                        .desired_width(360.0)
                        .hint_text("e.g. patient cannot open the mouth wider"),
                );
                edit.labelled_by(label.id);
                if self.reason_missing {
                    ui.colored_label(ui.visuals().error_fg_color, "Type the reason first.");
                }
            });
            if capture || skip {
                let reason = self.reason.trim().to_string();
                if reason.is_empty() {
                    self.reason_missing = true;
                } else {
                    self.reason_missing = false;
                    self.runner.send(if capture {
                        BoothCommand::ManualCapture { reason }
                    } else {
                        BoothCommand::Skip { reason }
                    });
                    self.reason.clear();
                }
            }
            if retake {
                // R retakes the step just captured (or the current one, restarting its gates).
                let step = view
                    .current
                    .and_then(|i| i.checked_sub(1).or(Some(i)))
                    .or(view.steps.len().checked_sub(1))
                    .and_then(|i| view.steps.get(i));
                if let Some(step) = step {
                    self.runner.send(BoothCommand::Retake {
                        step_id: step.id.clone(),
                    });
                }
            }
        });
        if let Some(message) = &view.message {
            ui.add(
                egui::Label::new(egui::RichText::new(message).color(ui.visuals().warn_fg_color))
                    .wrap(),
            );
        }
        ui.add_space(6.0);
    }

    /// The mark of frames that are not live photographs of the patient, on every state of the
    /// screen (capture and review): demo and synthetic sources in the warning colour, a
    /// replayed recording as a plain note.
    fn provenance_banner_ui(&self, ui: &mut egui::Ui, view: &BoothView) {
        let mut not_patient: Vec<String> = view
            .sources
            .iter()
            .filter(|(_, s)| matches!(s.kind(), SourceKind::Demo | SourceKind::Synthetic))
            .map(|(role, s)| format!("{} stream: {}", role.name(), s.describe()))
            .collect();
        if not_patient.is_empty() {
            not_patient = self
                .non_patient
                .iter()
                .map(|(role, what)| format!("{role} stream: {what}"))
                .collect();
        }
        let recordings: Vec<String> = view
            .sources
            .iter()
            .filter(|(_, s)| matches!(s, CaptureSource::Recording { .. }))
            .map(|(role, s)| format!("{} stream: {}", role.name(), s.describe()))
            .collect();
        if !not_patient.is_empty() {
            egui::Frame::new()
                .fill(egui::Color32::from_rgb(120, 30, 20))
                .inner_margin(8.0)
                .show(ui, |ui| {
                    ui.set_width(ui.available_width());
                    ui.add(
                        egui::Label::new(
                            egui::RichText::new(format!(
                                "DEMO — these frames are not photographs of this patient ({}). They are stored marked DEMO and never train a model.",
                                not_patient.join("; ")
                            ))
                            .color(egui::Color32::WHITE)
                            .size(16.0)
                            .strong(),
                        )
                        .wrap(),
                    );
                });
        }
        if !recordings.is_empty() {
            ui.add(
                egui::Label::new(format!(
                    "RECORDING — replayed, not live: {}",
                    recordings.join("; ")
                ))
                .wrap(),
            );
        }
        calibration_ui(ui, view.calibration);
        if let Some(model) = &view.landmark_model {
            ui.label(model.describe());
        }
        if !view.template_models.is_empty() {
            let models: Vec<String> = view
                .template_models
                .iter()
                .map(|m| {
                    format!(
                        "{} v{} (model {})",
                        crate::morphometry::scheme_key(m.scheme),
                        m.version,
                        m.model_id
                    )
                })
                .collect();
            ui.label(format!(
                "Booth templates fitted with: {}",
                models.join(", ")
            ));
        }
    }

    fn streams_ui(&mut self, ui: &mut egui::Ui, view: &BoothView) {
        let count = view.streams.len().max(1) as f32;
        let width = (ui.available_width() - 12.0 * (count - 1.0)) / count;
        ui.horizontal_top(|ui| {
            for stream in &view.streams {
                ui.vertical(|ui| {
                    ui.set_width(width);
                    self.stream_ui(ui, stream, width);
                });
            }
        });
    }

    fn stream_ui(&mut self, ui: &mut egui::Ui, stream: &StreamView, width: f32) {
        ui.strong(format!("{} camera", stream.role.name()));
        let latency = stream
            .latency_ms
            .map(|ms| format!(", landmarks {ms:.0} ms after capture"))
            .unwrap_or_default();
        ui.label(format!(
            "{:.1} fps, {} dropped{latency}",
            stream.fps, stream.frames_dropped
        ));
        // Which model drew what, above the image so that it is never scrolled away.
        if let Some(template) = &stream.template {
            ui.horizontal_wrapped(|ui| {
                ui.colored_label(
                    TEMPLATE_COLOUR,
                    format!(
                        "rings: {} points of {} v{} (model {})",
                        template.points.len(),
                        crate::morphometry::scheme_key(template.model.scheme),
                        template.model.version,
                        template.model.model_id
                    ),
                );
                if !stream.landmarks.is_empty() {
                    ui.colored_label(FIT_68_COLOUR, "dots: 68-point fit");
                }
            });
        }
        let Some(preview) = &stream.preview else {
            ui.label("waiting for frames…");
            return;
        };
        let texture = self.texture_for(ui.ctx(), stream.role, preview);
        let size = egui::vec2(
            width,
            width * preview.height() as f32 / preview.width().max(1) as f32,
        );
        // Named for screen readers, and so that tests can find (and mask) the live image.
        let response = ui.add(
            egui::Image::new((texture.id(), size))
                .alt_text(format!("{} camera live image", stream.role.name())),
        );
        let scale = size.x / preview.width().max(1) as f32;
        let painter = ui.painter_at(response.rect);
        let at =
            |[x, y]: [f64; 2]| response.rect.min + egui::vec2(x as f32 * scale, y as f32 * scale);
        // The booth template: magenta rings under the 68-point fit's green dots, so both stay
        // readable where they overlap.
        if let Some(template) = &stream.template {
            for p in &template.points {
                painter.circle_stroke(at(*p), 3.0, egui::Stroke::new(1.0, TEMPLATE_COLOUR));
            }
        }
        for p in &stream.landmarks {
            painter.circle_filled(at(*p), 2.0, FIT_68_COLOUR);
        }
    }

    fn illustration_ui(&mut self, ui: &mut egui::Ui, view: &BoothView) {
        let Some(path) = &view.illustration else {
            return;
        };
        if !self.illustrations.iter().any(|(p, _)| p == path) {
            let loaded = image::open(path)
                .map(|image| {
                    let rgb = image.to_rgb8();
                    let color = egui::ColorImage::from_rgb(
                        [rgb.width() as usize, rgb.height() as usize],
                        rgb.as_raw(),
                    );
                    ui.ctx().load_texture(
                        path.display().to_string(),
                        color,
                        egui::TextureOptions::LINEAR,
                    )
                })
                .map_err(|e| format!("illustration {} unreadable: {e}", path.display()));
            self.illustrations.push((path.clone(), loaded));
        }
        match self
            .illustrations
            .iter()
            .find(|(p, _)| p == path)
            .map(|(_, t)| t)
        {
            Some(Ok(texture)) => {
                ui.add(egui::Image::new((texture.id(), egui::vec2(140.0, 140.0))));
            }
            Some(Err(problem)) => {
                ui.colored_label(ui.visuals().warn_fg_color, problem);
            }
            None => {}
        }
    }

    fn texture_for(
        &mut self,
        ctx: &egui::Context,
        role: crate::capture::StreamRole,
        image: &Arc<image::RgbImage>,
    ) -> egui::TextureHandle {
        if let Some((_, cached)) = self
            .textures
            .iter()
            .find(|(r, t)| *r == role && Arc::ptr_eq(&t.source, image))
        {
            return cached.texture.clone();
        }
        let color = egui::ColorImage::from_rgb(
            [image.width() as usize, image.height() as usize],
            image.as_raw(),
        );
        let texture = ctx.load_texture(
            format!("stream-{}", role.name()),
            color,
            egui::TextureOptions::LINEAR,
        );
        self.textures.retain(|(r, _)| *r != role);
        self.textures.push((
            role,
            StreamTexture {
                source: Arc::clone(image),
                texture: texture.clone(),
            },
        ));
        texture
    }
}

fn steps_ui(ui: &mut egui::Ui, view: &BoothView) {
    ui.heading("Protocol");
    for (index, step) in view.steps.iter().enumerate() {
        // Words rather than symbols: the default fonts have no check marks, and a word is
        // clearer from a step away.
        let marker = match (&step.outcome, view.current == Some(index)) {
            (_, true) => "NOW",
            (Some(_), false) if step.saving => "saving",
            (Some(StepOutcome::Captured), _) => "done",
            (Some(StepOutcome::CapturedManually { .. }), _) => "by hand",
            (Some(StepOutcome::Skipped { .. }), _) => "skipped",
            (None, _) => "to do",
        };
        let text = egui::RichText::new(format!("{marker}: {}", step.title));
        ui.label(if view.current == Some(index) {
            text.strong()
        } else {
            text
        });
    }
    ui.separator();
    ui.label(format!("{} frames stored", view.captures_stored));
    saving_ui(ui, &view.saving);
}

/// The writer's progress: captures handed over and not committed yet, and a capture held back
/// because the writer's queue is full (the booth waits on its step; nothing is dropped).
fn saving_ui(ui: &mut egui::Ui, saving: &crate::booth::SaveStatus) {
    if saving.jobs > 0 {
        ui.label(format!(
            "Saving {} capture{} ({} frames)…",
            saving.jobs,
            if saving.jobs == 1 { "" } else { "s" },
            saving.frames
        ));
    }
    if let Some(step) = &saving.held_back {
        ui.colored_label(
            ui.visuals().warn_fg_color,
            format!("Saving is behind: {step} waits for the earlier captures to be written."),
        );
    }
}

fn instruction_ui(ui: &mut egui::Ui, view: &BoothView) {
    if let Some(index) = view.current {
        ui.label(egui::RichText::new(&view.steps[index].title).size(18.0));
    }
    ui.add(egui::Label::new(egui::RichText::new(&view.instruction).size(26.0).strong()).wrap());
    if let Some(why) = &view.confirmation {
        ui.add(
            egui::Label::new(
                egui::RichText::new(format!("You confirm this pose: {why}")).size(16.0),
            )
            .wrap(),
        );
    }
    ui.horizontal_wrapped(|ui| {
        for gate in &view.gates {
            let (mark, colour) = if gate.satisfied {
                ("OK", egui::Color32::from_rgb(80, 200, 110))
            } else {
                ("NOT YET", egui::Color32::from_rgb(230, 120, 60))
            };
            ui.colored_label(
                colour,
                egui::RichText::new(format!("{mark}: {}", gate.label)).size(16.0),
            );
            ui.add_space(12.0);
        }
    });
    let hint = view.gates.iter().find_map(|g| g.hint.as_deref());
    match (&view.phase, view.countdown_remaining, hint) {
        (Some(Phase::AwaitingConfirmation), _, _) => {
            ui.label(
                egui::RichText::new(
                    "Checks hold: look at the patient, then press Enter to confirm the pose",
                )
                .size(26.0)
                .color(egui::Color32::from_rgb(80, 200, 110)),
            );
        }
        (Some(Phase::Holding { .. }), Some(left), _) => {
            ui.label(
                egui::RichText::new(format!("Hold it… {left:.1} s"))
                    .size(30.0)
                    .color(egui::Color32::from_rgb(80, 200, 110)),
            );
        }
        (_, _, Some(hint)) => {
            ui.label(
                egui::RichText::new(hint)
                    .size(30.0)
                    .color(egui::Color32::from_rgb(240, 180, 60)),
            );
        }
        _ => {}
    }
    ui.add_space(8.0);
}

/// Which intrinsics the booth's millimetres rest on (issue 14): an uncalibrated booth says so
/// in the warning colour, since every distance it measures comes from a nominal field of view.
pub fn calibration_ui(ui: &mut egui::Ui, origin: IntrinsicsOrigin) {
    match origin {
        IntrinsicsOrigin::Nominal => {
            ui.add(
                egui::Label::new(
                    egui::RichText::new(
                        "uncalibrated: nominal intrinsics — millimetres are estimates from a nominal field of view (calibrate the booth: airway-booth calibrate --save)",
                    )
                    .color(ui.visuals().warn_fg_color),
                )
                .wrap(),
            );
        }
        IntrinsicsOrigin::Calibrated(version) => {
            ui.label(format!("Cameras: booth calibration v{version}"));
        }
    }
}
