//! Capture screen: the live streams side by side with the landmark overlay, the current step's
//! instruction, gate indicators saying what the patient must do, the countdown, fps and
//! latency, and big keyboard-operable controls for an operator standing beside the patient
//! (space = capture now, R = retake, N = skip). Then the review of every captured step.

use std::sync::Arc;

use super::prediction_panel::{PredictionPanel, RefreshKey};
use crate::booth::{BoothCommand, BoothRunner, BoothView, StreamView};
use crate::protocol::{Phase, StepOutcome};
use crate::store::steps::StepVerdict;
use crate::store::{RowId, Store};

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
    review_message: Option<String>,
    prediction: PredictionPanel,
}

impl CaptureScreen {
    pub fn new(runner: BoothRunner, consultation: RowId) -> CaptureScreen {
        CaptureScreen {
            runner,
            consultation,
            reason: String::new(),
            reason_missing: false,
            textures: Vec::new(),
            illustrations: Vec::new(),
            review_message: None,
            prediction: PredictionPanel::new(consultation),
        }
    }

    /// The booth's latest state.
    pub fn booth_view(&self) -> BoothView {
        self.runner.view()
    }

    /// Draws the screen; `models_generation` changes when a model is trained, so that the
    /// prediction panel reads the prediction again.
    pub fn ui(
        &mut self,
        ui: &mut egui::Ui,
        store: &mut Store,
        operator: &str,
        models_generation: u64,
    ) {
        let view = self.runner.view();
        // Keep the live view moving while the booth runs.
        ui.ctx()
            .request_repaint_after(std::time::Duration::from_millis(30));
        if let Some(fatal) = &view.fatal {
            ui.colored_label(
                ui.visuals().error_fg_color,
                format!("The booth stopped: {fatal}"),
            );
        }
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
                self.review_ui(ui, &view, store, operator);
            } else {
                ui.horizontal_top(|ui| {
                    self.illustration_ui(ui, &view);
                    ui.vertical(|ui| instruction_ui(ui, &view));
                });
                self.streams_ui(ui, &view);
            }
        });
    }

    fn controls_ui(&mut self, ui: &mut egui::Ui, view: &BoothView) {
        let typing = ui.ctx().memory(|m| m.focused().is_some());
        let (space, r, n) = ui.input(|i| {
            (
                i.key_pressed(egui::Key::Space),
                i.key_pressed(egui::Key::R),
                i.key_pressed(egui::Key::N),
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
            ui.vertical(|ui| {
                let label = ui.label("Reason (needed to capture by hand or skip):");
                let edit = ui.add(
                    egui::TextEdit::singleline(&mut self.reason)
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
            ui.colored_label(ui.visuals().warn_fg_color, message);
        }
        ui.add_space(6.0);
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
        for [x, y] in &stream.landmarks {
            let p = response.rect.min + egui::vec2(*x as f32 * scale, *y as f32 * scale);
            painter.circle_filled(p, 2.0, egui::Color32::from_rgb(80, 230, 120));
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

    /// Every step with its captures: accept, retake, or flag for annotation.
    fn review_ui(
        &mut self,
        ui: &mut egui::Ui,
        view: &BoothView,
        store: &mut Store,
        operator: &str,
    ) {
        ui.heading("Review");
        ui.label("Every step of the protocol has an outcome. Accept the captures, retake a step, or flag it for the annotators.");
        if let Some(message) = &self.review_message {
            ui.label(message);
        }
        let captures = store
            .current_captures(self.consultation)
            .unwrap_or_default();
        let verdicts = store.step_verdicts(self.consultation).unwrap_or_default();
        egui::ScrollArea::vertical().show(ui, |ui| {
            egui::Grid::new("review_grid")
                .num_columns(5)
                .striped(true)
                .spacing([16.0, 8.0])
                .show(ui, |ui| {
                    for title in ["Step", "Outcome", "Frames stored", "Landmarks", ""] {
                        ui.strong(title);
                    }
                    ui.end_row();
                    for step in &view.steps {
                        let of_step: Vec<_> = captures
                            .iter()
                            .filter(|c| c.capture.protocol_step == step.id)
                            .collect();
                        let landmarks: usize = of_step
                            .iter()
                            .filter(|c| {
                                c.capture.quality.get("best_frame")
                                    == Some(&serde_json::Value::Bool(true))
                            })
                            .filter_map(|c| store.landmark_sets_of(c.id).ok())
                            .map(|sets| sets.len())
                            .sum();
                        ui.label(&step.title);
                        let verdict = verdicts
                            .iter()
                            .find(|(id, _)| *id == step.id)
                            .map(|(_, v)| *v);
                        ui.label(match verdict {
                            Some(StepVerdict::Accepted) => {
                                format!("{} — accepted", outcome_text(step.outcome.as_ref()))
                            }
                            Some(StepVerdict::FlaggedForAnnotation) => {
                                format!(
                                    "{} — flagged for annotation",
                                    outcome_text(step.outcome.as_ref())
                                )
                            }
                            None => outcome_text(step.outcome.as_ref()),
                        });
                        ui.label(of_step.len().to_string());
                        ui.label(if landmarks > 0 {
                            format!("{landmarks} set(s)")
                        } else {
                            "–".into()
                        });
                        ui.horizontal(|ui| {
                            let captured = !of_step.is_empty();
                            if ui
                                .add_enabled(captured, egui::Button::new("Accept"))
                                .clicked()
                            {
                                self.record(store, operator, &step.id, StepVerdict::Accepted);
                            }
                            if ui.button("Retake").clicked() {
                                self.runner.send(BoothCommand::Retake {
                                    step_id: step.id.clone(),
                                });
                            }
                            if ui
                                .add_enabled(captured, egui::Button::new("Flag for annotation"))
                                .clicked()
                            {
                                self.record(
                                    store,
                                    operator,
                                    &step.id,
                                    StepVerdict::FlaggedForAnnotation,
                                );
                            }
                        });
                        ui.end_row();
                    }
                });
        });
    }

    fn record(&mut self, store: &mut Store, operator: &str, step: &str, verdict: StepVerdict) {
        self.review_message = Some(
            match store.review_step(operator, self.consultation, step, verdict, None) {
                Ok(_) => format!("{step}: saved."),
                Err(e) => format!("{step}: not saved: {e}"),
            },
        );
    }
}

fn outcome_text(outcome: Option<&StepOutcome>) -> String {
    match outcome {
        None => "to do".into(),
        Some(StepOutcome::Captured) => "captured".into(),
        Some(StepOutcome::CapturedManually { reason }) => format!("captured by hand: {reason}"),
        Some(StepOutcome::Skipped { reason }) => format!("skipped: {reason}"),
    }
}

fn steps_ui(ui: &mut egui::Ui, view: &BoothView) {
    ui.heading("Protocol");
    for (index, step) in view.steps.iter().enumerate() {
        // Words rather than symbols: the default fonts have no check marks, and a word is
        // clearer from a step away.
        let marker = match (&step.outcome, view.current == Some(index)) {
            (_, true) => "NOW",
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
}

fn instruction_ui(ui: &mut egui::Ui, view: &BoothView) {
    if let Some(index) = view.current {
        ui.label(egui::RichText::new(&view.steps[index].title).size(18.0));
    }
    ui.label(egui::RichText::new(&view.instruction).size(26.0).strong());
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
