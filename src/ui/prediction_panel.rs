//! Live prediction panel of the capture and review screens (issue 6, "In the application"):
//! the probability of difficult intubation for the current consultation, the decision at the
//! model's threshold (thesis 4.3.3: eq. 4.5, distance to (0,1) or Youden), the bedside scores of
//! thesis 2.2.4–2.2.6 beside it, and the features that pushed this patient's prediction most.
//! Honest about what it rests on: no model, a model whose inputs are not captured yet, or a demo
//! model (framed by [`crate::predict::cohort::DEMO_BANNER`]) are each said in words.
//!
//! The prediction — the model's JSON read and hash check, the JPEG decode, the warp, the
//! forest — runs on a worker thread with its own database connection, never on the UI thread
//! (issue 12); the panel says "computing" meanwhile. It is asked again only when the caller's
//! refresh key changes (a capture stored, a model trained), and the worker keeps its results
//! per consultation, difficulty model and captures stored, so a refresh that changes neither
//! the model nor the captures (another kind of model trained) is answered without recomputing.

use std::collections::VecDeque;

use crossbeam_channel::{Receiver, Sender};

use crate::domain::scores::BedsideScores;
use crate::predict::service::{
    self, ConsultationPrediction, PredictionAvailability, DIFFICULTY_MODEL_KIND,
};
use crate::store::{DataDir, RowId, Store};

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

/// Heading of the millimetre features measured on registered depth.
pub const MEASURED_HEADING: &str = "Measured from depth";

/// Shown while the worker computes the prediction.
pub const COMPUTING_TEXT: &str = "Computing the prediction…";

/// Results the worker keeps (a consultation's panel sees a few refreshes per capture step).
const CACHED_RESULTS: usize = 16;

type Availability = Result<PredictionAvailability, String>;

/// A question to the worker: the consultation's prediction as of `refresh`.
struct Request {
    consultation: RowId,
    refresh: RefreshKey,
}

struct Reply {
    refresh: RefreshKey,
    availability: Availability,
}

/// What the worker's cache is keyed by: the prediction depends on the consultation, the
/// difficulty model in force and the captures stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct CacheKey {
    consultation: RowId,
    model: Option<RowId>,
    captures_stored: u64,
}

/// The worker thread: its own connection (opened on the first request), its cache, and the
/// count of predictions it actually computed.
struct PredictionWorker {
    requests: Sender<Request>,
    replies: Receiver<Reply>,
    computed: std::sync::Arc<std::sync::atomic::AtomicU64>,
}

impl PredictionWorker {
    fn spawn(data_dir: DataDir) -> std::io::Result<PredictionWorker> {
        // Requests are few (one per refresh); the worker always answers the newest.
        let (requests, request_rx) = crossbeam_channel::bounded::<Request>(8);
        let (reply_tx, replies) = crossbeam_channel::bounded::<Reply>(8);
        let computed = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
        let counter = std::sync::Arc::clone(&computed);
        std::thread::Builder::new()
            .name("prediction".into())
            .spawn(move || {
                let mut store: Option<Store> = None;
                let mut cache: VecDeque<(CacheKey, Availability)> = VecDeque::new();
                while let Ok(mut request) = request_rx.recv() {
                    while let Ok(newer) = request_rx.try_recv() {
                        request = newer;
                    }
                    let availability =
                        answer(&data_dir, &mut store, &mut cache, &counter, &request);
                    let reply = Reply {
                        refresh: request.refresh,
                        availability,
                    };
                    // The panel is gone when its end of the channel is: stop.
                    if reply_tx.send(reply).is_err() {
                        break;
                    }
                }
            })?;
        Ok(PredictionWorker {
            requests,
            replies,
            computed,
        })
    }
}

/// The prediction for `request`, from the cache when the consultation, the model and the
/// captures are those of an earlier answer.
fn answer(
    data_dir: &DataDir,
    store: &mut Option<Store>,
    cache: &mut VecDeque<(CacheKey, Availability)>,
    computed: &std::sync::atomic::AtomicU64,
    request: &Request,
) -> Availability {
    if store.is_none() {
        *store = Some(Store::open(data_dir).map_err(|e| e.to_string())?);
    }
    let Some(store) = store.as_ref() else {
        return Err("no database connection".into());
    };
    let model = store
        .latest_model(DIFFICULTY_MODEL_KIND)
        .map_err(|e| e.to_string())?
        .map(|m| m.id);
    let key = CacheKey {
        consultation: request.consultation,
        model,
        captures_stored: request.refresh.captures_stored,
    };
    if let Some((_, cached)) = cache.iter().find(|(k, _)| *k == key) {
        return cached.clone();
    }
    let availability =
        service::predict_consultation(store, request.consultation).map_err(|e| e.to_string());
    computed.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    cache.push_back((key, availability.clone()));
    while cache.len() > CACHED_RESULTS {
        cache.pop_front();
    }
    availability
}

pub struct PredictionPanel {
    consultation: RowId,
    /// The refresh key last asked of the worker.
    requested: Option<RefreshKey>,
    /// The worker's answer to `requested`, once it came.
    availability: Option<Availability>,
    worker: Option<Result<PredictionWorker, String>>,
}

impl PredictionPanel {
    pub fn new(consultation: RowId) -> PredictionPanel {
        PredictionPanel {
            consultation,
            requested: None,
            availability: None,
            worker: None,
        }
    }

    /// Predictions the worker computed (not answered from its cache) so far.
    pub fn predictions_computed(&self) -> u64 {
        match &self.worker {
            Some(Ok(worker)) => worker.computed.load(std::sync::atomic::Ordering::Relaxed),
            _ => 0,
        }
    }

    /// Whether the prediction for the latest refresh key is still being computed.
    pub fn is_computing(&self) -> bool {
        self.requested.is_some() && self.availability.is_none()
    }

    /// Asks the worker again when `refresh` differs from the last call's and takes its
    /// answer when it has come; never waits.
    fn poll(&mut self, store: &Store, refresh: RefreshKey) {
        let worker = self.worker.get_or_insert_with(|| {
            PredictionWorker::spawn(store.data_dir().clone())
                .map_err(|e| format!("cannot start the prediction worker: {e}"))
        });
        let worker = match worker {
            Ok(worker) => worker,
            Err(e) => {
                self.availability = Some(Err(e.clone()));
                return;
            }
        };
        if self.requested != Some(refresh) {
            let request = Request {
                consultation: self.consultation,
                refresh,
            };
            if worker.requests.try_send(request).is_ok() {
                self.requested = Some(refresh);
                self.availability = None;
            }
        }
        while let Ok(reply) = worker.replies.try_recv() {
            // Answers to older refresh keys are stale.
            if Some(reply.refresh) == self.requested {
                self.availability = Some(reply.availability);
            }
        }
    }

    /// Draws the panel; asks for the prediction again when `refresh` differs from the last
    /// call's, and shows "computing" until the worker answers.
    pub fn ui(&mut self, ui: &mut egui::Ui, store: &Store, refresh: RefreshKey) {
        self.poll(store, refresh);
        ui.heading("Difficult intubation");
        if self.is_computing() {
            // Look again soon: the answer arrives on the worker's schedule, not on an input event.
            ui.ctx()
                .request_repaint_after(std::time::Duration::from_millis(50));
        }
        match &self.availability {
            // Words, not a spinner: a spinner repaints every frame for as long as it shows.
            // The panel keeps its width meanwhile: a side panel shrinks to narrow content, and
            // the prediction's wrapped lines would then stay that narrow.
            None => {
                ui.set_min_width(ui.available_width());
                ui.weak(COMPUTING_TEXT);
            }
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
    millimetres_ui(ui, prediction);
    ui.add_space(6.0);
    bedside_scores_ui(ui, &prediction.bedside);
}

/// The millimetre features measured on registered depth (issue 14), each with the
/// calibration it rests on or the warning that its intrinsics are nominal.
fn millimetres_ui(ui: &mut egui::Ui, prediction: &ConsultationPrediction) {
    let features = &prediction.features;
    let millimetres: Vec<(&String, &f64)> = features
        .values
        .iter()
        .filter(|(name, _)| name.ends_with("_mm"))
        .collect();
    if millimetres.is_empty() {
        return;
    }
    ui.add_space(6.0);
    ui.strong(MEASURED_HEADING);
    egui::Grid::new("millimetres_grid")
        .num_columns(3)
        .spacing([12.0, 4.0])
        .striped(true)
        .show(ui, |ui| {
            for (name, value) in millimetres {
                ui.label(name.as_str());
                ui.label(format!("{value:.1} mm"));
                match features.millimetre_origins.get(name) {
                    Some(origin @ crate::capture::calibration::IntrinsicsOrigin::Calibrated(_)) => {
                        ui.label(origin.label())
                    }
                    Some(origin) => ui.colored_label(ui.visuals().warn_fg_color, origin.label()),
                    None => ui.colored_label(ui.visuals().warn_fg_color, "origin not recorded"),
                };
                ui.end_row();
            }
        });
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::{BedsideAssessment, Consent, Consultation, Identity, Patient};
    use egui_kittest::kittest::Queryable;
    use egui_kittest::Harness;

    fn consultation(store: &mut Store) -> RowId {
        store
            .write("nurse", |w| {
                let patient = Patient {
                    study_id: w.new_study_id()?,
                    identity: Identity {
                        full_name: "Panel Patient".into(),
                        date_of_birth: None,
                        hospital_record_number: None,
                    },
                    sex: None,
                    consent: Consent::not_given(),
                };
                let patient = w.create_patient(&patient)?;
                let visit = Consultation {
                    visit_date: chrono::NaiveDate::from_ymd_opt(2026, 12, 17).unwrap(),
                    operator: "nurse".into(),
                    stated_age_years: Some(50),
                    dentures: None,
                    beard: None,
                    assessment: BedsideAssessment::default(),
                };
                w.add_consultation(patient, &visit)
            })
            .unwrap()
    }

    struct State {
        panel: PredictionPanel,
        store: Store,
        refresh: RefreshKey,
        /// Whether each frame drawn so far showed "computing" (the harness runs several
        /// frames before the test can look, and the worker may answer within them).
        computing_frames: Vec<bool>,
    }

    fn step_until(
        harness: &mut Harness<'_, State>,
        what: &str,
        done: impl Fn(&Harness<'_, State>) -> bool,
    ) {
        let start = std::time::Instant::now();
        while !done(harness) {
            assert!(
                start.elapsed().as_secs() < 20,
                "{what} did not happen within 20 s"
            );
            std::thread::sleep(std::time::Duration::from_millis(10));
            harness.step();
        }
    }

    /// The panel never computes on the UI thread: its first frame says "computing" (the
    /// prediction was computed in the frame itself before issue 12), the worker's answer
    /// follows, and a refresh that changes neither the model nor the captures is answered from
    /// the worker's cache, while a new capture makes it compute again.
    #[test]
    fn the_panel_computes_on_its_worker_and_caches_per_model_and_captures() {
        let dir = tempfile::tempdir().unwrap();
        let data_dir = DataDir::at(dir.path());
        let mut store = Store::open(&data_dir).unwrap();
        let consultation = consultation(&mut store);
        let state = State {
            panel: PredictionPanel::new(consultation),
            store,
            refresh: RefreshKey {
                captures_stored: 0,
                models_generation: 0,
            },
            computing_frames: Vec::new(),
        };
        let mut harness = Harness::new_ui_state(
            |ui, s: &mut State| {
                s.panel.ui(ui, &s.store, s.refresh);
                s.computing_frames.push(s.panel.is_computing());
            },
            state,
        );
        // The first frame asked the worker and did not wait for it (the old panel computed
        // inside the frame and never showed "computing").
        assert_eq!(harness.state().computing_frames.first(), Some(&true));
        step_until(&mut harness, "the worker's answer", |h| {
            h.query_by_label(NO_MODEL_TEXT).is_some()
        });
        assert!(harness.query_by_label(COMPUTING_TEXT).is_none());
        assert_eq!(harness.state().panel.predictions_computed(), 1);

        // Another kind of model trained: same difficulty model, same captures.
        harness.state_mut().refresh.models_generation = 1;
        harness.step();
        step_until(&mut harness, "the cached answer", |h| {
            h.query_by_label(NO_MODEL_TEXT).is_some()
        });
        assert_eq!(harness.state().panel.predictions_computed(), 1);

        // A capture stored: the inputs changed, the worker computes again.
        harness.state_mut().refresh.captures_stored = 3;
        harness.step();
        step_until(&mut harness, "the new answer", |h| {
            h.query_by_label(NO_MODEL_TEXT).is_some() && !h.state().panel.is_computing()
        });
        assert_eq!(harness.state().panel.predictions_computed(), 2);
    }
}
