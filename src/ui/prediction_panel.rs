//! Live prediction panel of the capture and review screens (issue 6, "In the application"):
//! the probability of difficult intubation for the current consultation, the decision at the
//! model's threshold (thesis 4.3.3: eq. 4.5, distance to (0,1) or Youden), the bedside scores of
//! thesis 2.2.4–2.2.6 beside it, and the features that pushed this patient's prediction most.
//! Honest about what it rests on: no model, a model whose inputs are not captured yet, or a demo
//! model (framed by [`crate::predict::cohort::DEMO_BANNER`]) are each said in words.
//!
//! The prediction is recomputed only when the caller's refresh key changes (a capture stored,
//! a model trained), not every frame.

use crate::domain::scores::BedsideScores;
use crate::predict::service::{self, ConsultationPrediction, PredictionAvailability};
use crate::store::{RowId, Store};

/// Shown while no difficulty model exists: the application never makes up a prediction.
pub const NO_MODEL_TEXT: &str =
    "No difficulty model trained on real ground truth yet — no clinical prediction";

/// How many of the features that pushed the decision are listed.
const SHOWN_CONTRIBUTIONS: usize = 5;

/// What the prediction depends on besides the store's content at the time it was read: when
/// either changes, the panel reads the prediction again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RefreshKey {
    /// Frames the booth has stored for the consultation so far.
    pub captures_stored: u64,
    /// Models stored from the Models screen so far.
    pub models_generation: u64,
}

pub struct PredictionPanel {
    consultation: RowId,
    /// The refresh key the shown prediction was computed for.
    computed_for: Option<RefreshKey>,
    availability: Option<Result<PredictionAvailability, String>>,
}

impl PredictionPanel {
    pub fn new(consultation: RowId) -> PredictionPanel {
        PredictionPanel {
            consultation,
            computed_for: None,
            availability: None,
        }
    }

    /// Draws the panel; re-reads the prediction when `refresh` differs from the last call's.
    pub fn ui(&mut self, ui: &mut egui::Ui, store: &Store, refresh: RefreshKey) {
        if self.computed_for != Some(refresh) {
            self.availability = Some(
                service::predict_consultation(store, self.consultation).map_err(|e| e.to_string()),
            );
            self.computed_for = Some(refresh);
        }
        ui.heading("Difficult intubation");
        match &self.availability {
            None => {}
            Some(Err(e)) => {
                ui.colored_label(ui.visuals().error_fg_color, format!("No prediction: {e}"));
            }
            Some(Ok(PredictionAvailability::NoModel)) => {
                ui.add(egui::Label::new(egui::RichText::new(NO_MODEL_TEXT).strong()).wrap());
            }
            Some(Ok(PredictionAvailability::MissingInputs {
                model_version,
                missing,
            })) => {
                ui.add(
                    egui::Label::new(format!(
                        "Difficulty model version {model_version} needs {}.",
                        missing_in_words(missing)
                    ))
                    .wrap(),
                );
                egui::CollapsingHeader::new("Details for the annotators")
                    .id_salt("missing_inputs_details")
                    .show(ui, |ui| {
                        for input in missing {
                            ui.add(
                                egui::Label::new(format!("{}: {}", input.name, input.reason))
                                    .wrap(),
                            );
                        }
                    });
            }
            Some(Ok(PredictionAvailability::Ready(prediction))) => {
                // A prediction from demo or synthetic captures is not about this patient: it is
                // framed like a demo model's, whatever model made it.
                let source_warning = (!prediction.capture_source.is_patient_data())
                    .then(|| prediction.capture_source.warning())
                    .flatten();
                match (&prediction.banner, source_warning) {
                    (Some(banner), Some(warning)) => {
                        demo_frame_ui(ui, &[banner, &warning], |ui| prediction_ui(ui, prediction));
                    }
                    (Some(banner), None) => {
                        demo_frame_ui(ui, &[banner], |ui| prediction_ui(ui, prediction));
                    }
                    (None, Some(warning)) => {
                        demo_frame_ui(ui, &[&warning], |ui| prediction_ui(ui, prediction));
                    }
                    (None, None) => {
                        if let Some(note) = prediction.capture_source.warning() {
                            ui.add(egui::Label::new(note).wrap());
                        }
                        prediction_ui(ui, prediction)
                    }
                }
            }
        }
    }
}

/// The captures a model's missing features come from, in the protocol's step titles ("the
/// landmarked Mouth wide open and Tongue out (Mallampati view) captures"): a feature is named
/// `<step>.<measure>` (`morphometry::features`), which means nothing to a clinician.
fn missing_in_words(missing: &[crate::morphometry::MissingFeature]) -> String {
    let protocol = crate::protocol::Protocol::default_booth().ok();
    let mut steps: Vec<String> = Vec::new();
    for feature in missing {
        let step = feature.name.split('.').next().unwrap_or(&feature.name);
        let title = protocol
            .as_ref()
            .and_then(|p| p.step(step))
            .map_or_else(|| step.replace('_', " "), |s| s.title.clone());
        if !steps.contains(&title) {
            steps.push(title);
        }
    }
    match steps.as_slice() {
        [] => "inputs that are not captured yet".into(),
        [one] => format!("the landmarked {one} capture"),
        [rest @ .., last] => format!("the landmarked {} and {last} captures", rest.join(", ")),
    }
}

/// Draws `content` inside a red frame with the demo banner above and below it, so that no
/// part of a demo prediction can be read (or photographed) without it.
fn demo_frame_ui(ui: &mut egui::Ui, banners: &[&str], content: impl FnOnce(&mut egui::Ui)) {
    let red = egui::Color32::from_rgb(200, 30, 30);
    egui::Frame::new()
        .stroke(egui::Stroke::new(3.0, red))
        .inner_margin(egui::Margin::same(8))
        .corner_radius(4.0)
        .show(ui, |ui| {
            for banner in banners {
                super::models::demo_banner_ui(ui, banner);
            }
            content(ui);
            for banner in banners {
                super::models::demo_banner_ui(ui, banner);
            }
        });
}

fn prediction_ui(ui: &mut egui::Ui, prediction: &ConsultationPrediction) {
    let result = &prediction.prediction;
    ui.label(
        egui::RichText::new(format!(
            "P(difficult) = {:.2}",
            result.probability_difficult
        ))
        .size(26.0)
        .strong(),
    );
    let threshold = format!(
        "threshold {:.3}, {}",
        result.threshold.value,
        super::models::threshold_text(result.threshold.method)
    );
    if result.difficult {
        ui.colored_label(
            egui::Color32::from_rgb(230, 120, 60),
            egui::RichText::new(format!("Predicted DIFFICULT ({threshold})"))
                .size(18.0)
                .strong(),
        );
    } else {
        ui.label(egui::RichText::new(format!("Predicted not difficult ({threshold})")).size(18.0));
    }
    ui.label(format!(
        "Model version {}, feature set {}",
        prediction.model_version, prediction.feature_set
    ));
    if !prediction.contributions.is_empty() {
        ui.add_space(6.0);
        ui.strong("What pushed this prediction");
        egui::Grid::new("contributions_grid")
            .num_columns(3)
            .spacing([12.0, 4.0])
            .striped(true)
            .show(ui, |ui| {
                for contribution in prediction.contributions.iter().take(SHOWN_CONTRIBUTIONS) {
                    ui.label(&contribution.feature);
                    ui.label(format!("{:.3}", contribution.value));
                    let text = format!("{:+.3}", contribution.effect);
                    if contribution.effect > 0.0 {
                        ui.colored_label(egui::Color32::from_rgb(230, 120, 60), text);
                    } else {
                        ui.label(text);
                    }
                    ui.end_row();
                }
            });
        ui.weak(
            "Effect: change of P(difficult) if the feature took the training cohort's median; \
             positive pushes towards difficult.",
        );
    }
    ui.add_space(6.0);
    bedside_scores_ui(ui, &prediction.bedside);
}

/// The five bedside scores next to the model's prediction, as on the consultation screen.
fn bedside_scores_ui(ui: &mut egui::Ui, scores: &BedsideScores) {
    ui.strong("Bedside scores");
    egui::Grid::new("panel_scores_grid")
        .num_columns(2)
        .spacing([12.0, 4.0])
        .show(ui, |ui| {
            for score in scores.all() {
                ui.label(score.name.title());
                match (score.value(), score.predicts_difficult()) {
                    (Some(value), Some(true)) => ui.colored_label(
                        egui::Color32::from_rgb(230, 120, 60),
                        format!("{value} — predicts difficult"),
                    ),
                    (Some(value), _) => ui.label(format!("{value} — does not predict difficult")),
                    (None, _) => ui.weak("incomplete"),
                };
                ui.end_row();
            }
        });
}
