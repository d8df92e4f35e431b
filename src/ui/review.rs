//! The review of a finished protocol: for every step, its outcome with the operator's reason,
//! the gate metrics when the frame was accepted, and a thumbnail of every stored frame (best
//! frames and clips) with the landmark overlay; a click enlarges a frame with zoom. Accept,
//! retake and flag for annotation record the reviewer's verdict (migration 0003).
//!
//! The rows are read from the store when the review opens and after each verdict or capture;
//! the pixels come from [`ImageCache`]'s worker thread, so the UI thread never decodes.

use crate::booth::fuser::{FuseRequest, FusionStatus, ScanFuser, FUSION_METHOD};
use crate::booth::BoothView;
use crate::domain::{CaptureSource, SourceSummary};
use crate::protocol::StepOutcome;
use crate::store::steps::StepVerdict;
use crate::store::{MediaHash, RowId, Store, StoreError};

use super::images::{ImageCache, Picture};

/// Thumbnail box side of a step's best frames and of its clip frames, in points.
const BEST_SIDE: f32 = 150.0;
const CLIP_SIDE: f32 = 84.0;
/// Longest side the enlarged view asks for (the stored frames are at most 1280 wide).
const FULL_SIDE: u32 = 4096;

/// One stored frame as the review shows it.
#[derive(Debug, Clone)]
struct FrameRow {
    capture_id: RowId,
    media: MediaHash,
    role: String,
    best: bool,
    frame_time_us: u64,
    landmarks: Vec<[f32; 2]>,
    source: CaptureSource,
}

/// One step with what was stored for it.
#[derive(Debug, Clone)]
struct StepRow {
    id: String,
    title: String,
    outcome: Option<StepOutcome>,
    verdict: Option<StepVerdict>,
    operator_confirmed: bool,
    gate_score: Option<f64>,
    gate_metrics: Option<serde_json::Map<String, serde_json::Value>>,
    frames: Vec<FrameRow>,
}

struct ReviewData {
    steps: Vec<StepRow>,
    source: SourceSummary,
    /// The fused scans of this consultation: (step, scan, vertices, frames used).
    scans: Vec<StepScan>,
}

/// A scan fused from one step's depth clip.
#[derive(Debug, Clone)]
struct StepScan {
    step_id: String,
    scan: RowId,
    vertices: u64,
    frames_used: u64,
}

/// The frame shown enlarged.
struct Enlarged {
    step_title: String,
    frame: FrameRow,
    zoom: f32,
}

pub struct ReviewPanel {
    consultation: RowId,
    data: Option<ReviewData>,
    loaded_for: Option<u64>,
    show_landmarks: bool,
    enlarged: Option<Enlarged>,
    images: ImageCache,
    message: Option<String>,
    /// Fusions ended when the scans were last read (they are read again when one ends).
    fusions_seen: usize,
}

impl ReviewPanel {
    pub fn new(consultation: RowId, store: &Store) -> ReviewPanel {
        ReviewPanel {
            consultation,
            data: None,
            loaded_for: None,
            show_landmarks: true,
            enlarged: None,
            images: ImageCache::new(store.media().clone()),
            message: None,
            fusions_seen: 0,
        }
    }

    /// Draws the review; returns the step the reviewer asked to retake.
    pub fn ui(
        &mut self,
        ui: &mut egui::Ui,
        view: &BoothView,
        store: &mut Store,
        operator: &str,
        fuser: Option<&ScanFuser>,
    ) -> Option<String> {
        self.images.poll(ui.ctx());
        let fusion = fuser.map(ScanFuser::status).unwrap_or_default();
        if fusion.current.is_some() || !fusion.queued.is_empty() {
            ui.ctx()
                .request_repaint_after(std::time::Duration::from_millis(200));
        }
        if fusion.finished.len() != self.fusions_seen {
            self.fusions_seen = fusion.finished.len();
            self.data = None;
        }
        if self.loaded_for != Some(view.captures_stored) || self.data.is_none() {
            match load(store, self.consultation, view) {
                Ok(data) => self.data = Some(data),
                Err(e) => self.message = Some(format!("Cannot read the captures: {e}")),
            }
            self.loaded_for = Some(view.captures_stored);
        }
        let mut retake = None;
        let mut verdict = None;
        ui.heading("Review");
        ui.label("Every step of the protocol has an outcome. Look at the frames, then accept the captures, retake a step, or flag it for the annotators. Click a frame to enlarge it.");
        ui.horizontal(|ui| {
            ui.checkbox(&mut self.show_landmarks, "Show landmarks");
            if self.images.busy() {
                ui.spinner();
                ui.label("loading frames…");
            }
        });
        if let Some(message) = &self.message {
            ui.label(message);
        }
        let Some(data) = &self.data else {
            return None;
        };
        if let Some(warning) = data.source.warning() {
            ui.colored_label(
                ui.visuals().warn_fg_color,
                egui::RichText::new(warning).strong(),
            );
        }
        let show_landmarks = self.show_landmarks;
        let images = &mut self.images;
        let mut enlarge = None;
        let mut fusion_action = None;
        let consultation = self.consultation;
        egui::ScrollArea::vertical()
            .id_salt("review_steps")
            .show(ui, |ui| {
                for step in &data.steps {
                    egui::Frame::group(ui.style()).show(ui, |ui| {
                        ui.set_width(ui.available_width());
                        step_header_ui(ui, step, &mut retake, &mut verdict);
                        ui.label(metrics_text(step));
                        // A depth clip (frames besides the best one) is what fuses into a
                        // scan; still steps keep a single depth frame.
                        if step.frames.iter().any(|f| f.role == "depth" && !f.best) {
                            if let Some(action) =
                                scan_ui(ui, consultation, step, &data.scans, &fusion, fuser)
                            {
                                fusion_action = Some(action);
                            }
                        }
                        egui::ScrollArea::horizontal()
                            .id_salt(("review_frames", &step.id))
                            .show(ui, |ui| {
                                ui.horizontal(|ui| {
                                    if step.frames.is_empty() {
                                        ui.label("no frame stored");
                                    }
                                    for (index, frame) in step.frames.iter().enumerate() {
                                        let side = if frame.best { BEST_SIDE } else { CLIP_SIDE };
                                        let label = frame_label(step, frame, index);
                                        if thumbnail_ui(
                                            ui,
                                            images,
                                            frame,
                                            side,
                                            show_landmarks,
                                            &label,
                                        )
                                        .clicked()
                                        {
                                            enlarge = Some(Enlarged {
                                                step_title: step.title.clone(),
                                                frame: frame.clone(),
                                                zoom: 1.0,
                                            });
                                        }
                                    }
                                });
                            });
                    });
                    ui.add_space(4.0);
                }
            });
        if let Some(enlarged) = enlarge {
            self.enlarged = Some(enlarged);
        }
        match (fusion_action, fuser) {
            (Some(FusionAction::Cancel), Some(fuser)) => fuser.cancel_current(),
            (Some(FusionAction::Fuse(request)), Some(fuser)) => {
                if fuser.submit(request).is_err() {
                    self.message =
                        Some("The fusion queue is full; try again when a fusion ends.".into());
                }
            }
            _ => {}
        }
        self.enlarged_ui(ui.ctx());
        if let Some((step, verdict)) = verdict {
            self.message = Some(
                match store.review_step(operator, self.consultation, &step, verdict, None) {
                    Ok(_) => format!("{step}: saved."),
                    Err(e) => format!("{step}: not saved: {e}"),
                },
            );
            self.data = None;
        }
        retake
    }

    fn enlarged_ui(&mut self, ctx: &egui::Context) {
        let Some(enlarged) = &mut self.enlarged else {
            return;
        };
        let mut open = true;
        let show_landmarks = &mut self.show_landmarks;
        let images = &mut self.images;
        egui::Window::new(format!(
            "{} — {} frame",
            enlarged.step_title, enlarged.frame.role
        ))
        .id(egui::Id::unique("review_enlarged"))
        .open(&mut open)
        .default_size([900.0, 700.0])
        .resizable(true)
        .show(ctx, |ui| {
            ui.horizontal(|ui| {
                let label = ui.label("Zoom");
                ui.add(
                    egui::Slider::new(&mut enlarged.zoom, 0.25..=8.0)
                        .logarithmic(true)
                        .suffix("×"),
                )
                .labelled_by(label.id);
                if ui.button("1:1").clicked() {
                    enlarged.zoom = 1.0;
                }
                ui.checkbox(show_landmarks, "Show landmarks");
            });
            ui.label(format!(
                "{} frame at {:.3} s{}; source: {}",
                enlarged.frame.role,
                enlarged.frame.frame_time_us as f64 * 1e-6,
                if enlarged.frame.best {
                    ", the step's best frame"
                } else {
                    ", clip frame"
                },
                enlarged.frame.source.describe()
            ));
            egui::ScrollArea::both()
                .id_salt("review_enlarged_image")
                .show(ui, |ui| {
                    match images.get(&enlarged.frame.media, FULL_SIDE) {
                        Some(Picture::Ready { texture, original }) => {
                            let size =
                                egui::vec2(original[0] as f32, original[1] as f32) * enlarged.zoom;
                            let response = ui.add(
                                egui::Image::new((texture.id(), size)).sense(egui::Sense::hover()),
                            );
                            if response.hovered() {
                                let zoom = ui.input(|i| i.zoom_delta());
                                if zoom != 1.0 {
                                    enlarged.zoom = (enlarged.zoom * zoom).clamp(0.25, 8.0);
                                }
                            }
                            if *show_landmarks {
                                paint_landmarks(
                                    ui.painter_at(response.rect),
                                    response.rect,
                                    &enlarged.frame.landmarks,
                                    size.x / original[0].max(1) as f32,
                                    3.0,
                                );
                            }
                        }
                        Some(Picture::Failed(problem)) => {
                            ui.colored_label(ui.visuals().error_fg_color, problem.as_str());
                        }
                        None => {
                            ui.spinner();
                        }
                    }
                });
        });
        if !open {
            self.enlarged = None;
        }
    }
}

/// What the reviewer asked of the fusion worker.
enum FusionAction {
    Fuse(FuseRequest),
    Cancel,
}

/// The 3D scan of a depth-scan step: stored (vertices, frames), being fused (progress and
/// Cancel), waiting, failed (why, and Fuse again), or not fused yet (Fuse).
fn scan_ui(
    ui: &mut egui::Ui,
    consultation: RowId,
    step: &StepRow,
    scans: &[StepScan],
    fusion: &FusionStatus,
    fuser: Option<&ScanFuser>,
) -> Option<FusionAction> {
    let request = || FuseRequest {
        consultation,
        step_id: step.id.clone(),
        step_title: step.title.clone(),
    };
    let mut action = None;
    ui.horizontal(|ui| {
        let mine = |r: &FuseRequest| r.consultation == consultation && r.step_id == step.id;
        if let Some(current) = fusion.current.as_ref().filter(|c| mine(&c.request)) {
            ui.spinner();
            let fraction = current.done as f32 / current.total.max(1) as f32;
            ui.add(
                egui::ProgressBar::new(fraction)
                    .desired_width(220.0)
                    .text(format!(
                        "fusing the 3D scan: {}/{} frames",
                        current.done, current.total
                    )),
            );
            if ui.button("Cancel fusion").clicked() {
                action = Some(FusionAction::Cancel);
            }
            return;
        }
        if fusion.queued.iter().any(mine) {
            ui.label("3D scan: waiting for the fusion of an earlier clip…");
            return;
        }
        let stored: Vec<&StepScan> = scans.iter().filter(|s| s.step_id == step.id).collect();
        if let Some(latest) = stored.last() {
            ui.label(format!(
                "3D scan stored ({} vertices from {} frames, scan {}): open it on the Scans tab.",
                latest.vertices, latest.frames_used, latest.scan
            ));
            return;
        }
        if let Some(Err(why)) = fusion
            .finished
            .iter()
            .rev()
            .find(|f| mine(&f.request))
            .map(|f| &f.outcome)
        {
            ui.colored_label(
                ui.visuals().warn_fg_color,
                format!("3D scan not fused: {why}"),
            );
        } else {
            ui.label("3D scan: not fused yet.");
        }
        if ui
            .add_enabled(fuser.is_some(), egui::Button::new("Fuse 3D scan"))
            .clicked()
        {
            action = Some(FusionAction::Fuse(request()));
        }
    });
    action
}

fn step_header_ui(
    ui: &mut egui::Ui,
    step: &StepRow,
    retake: &mut Option<String>,
    verdict: &mut Option<(String, StepVerdict)>,
) {
    ui.horizontal_wrapped(|ui| {
        ui.strong(&step.title);
        ui.label(outcome_text(step.outcome.as_ref(), step.operator_confirmed));
        match step.verdict {
            Some(StepVerdict::Accepted) => {
                ui.label("— accepted");
            }
            Some(StepVerdict::FlaggedForAnnotation) => {
                ui.label("— flagged for annotation");
            }
            None => {}
        }
        let captured = !step.frames.is_empty();
        if ui
            .add_enabled(captured, egui::Button::new("Accept"))
            .clicked()
        {
            *verdict = Some((step.id.clone(), StepVerdict::Accepted));
        }
        if ui.button("Retake").clicked() {
            *retake = Some(step.id.clone());
        }
        if ui
            .add_enabled(captured, egui::Button::new("Flag for annotation"))
            .clicked()
        {
            *verdict = Some((step.id.clone(), StepVerdict::FlaggedForAnnotation));
        }
    });
}

/// The thumbnail of one frame in a `side`-point box; asks for its pixels only when on screen.
fn thumbnail_ui(
    ui: &mut egui::Ui,
    images: &mut ImageCache,
    frame: &FrameRow,
    side: f32,
    show_landmarks: bool,
    label: &str,
) -> egui::Response {
    let (rect, response) = ui.allocate_exact_size(egui::vec2(side, side), egui::Sense::click());
    response.widget_info(|| egui::WidgetInfo::labeled(egui::Role::Button, true, label));
    if !ui.is_rect_visible(rect) {
        return response;
    }
    let painter = ui.painter_at(rect);
    painter.rect_filled(rect, 2.0, ui.visuals().extreme_bg_color);
    match images.get(&frame.media, side.ceil() as u32 * 2) {
        Some(Picture::Ready { texture, original }) => {
            let aspect = original[0] as f32 / original[1].max(1) as f32;
            let size = if aspect >= 1.0 {
                egui::vec2(side, side / aspect)
            } else {
                egui::vec2(side * aspect, side)
            };
            let image_rect = egui::Rect::from_center_size(rect.center(), size);
            painter.image(
                texture.id(),
                image_rect,
                egui::Rect::from_min_max(egui::pos2(0.0, 0.0), egui::pos2(1.0, 1.0)),
                egui::Color32::WHITE,
            );
            if show_landmarks {
                let scale = size.x / original[0].max(1) as f32;
                paint_landmarks(painter.clone(), image_rect, &frame.landmarks, scale, 1.5);
            }
        }
        Some(Picture::Failed(problem)) => {
            painter.text(
                rect.center(),
                egui::Align2::CENTER_CENTER,
                "unreadable",
                egui::FontId::proportional(12.0),
                ui.visuals().error_fg_color,
            );
            return response.on_hover_text(problem.as_str());
        }
        None => {
            painter.text(
                rect.center(),
                egui::Align2::CENTER_CENTER,
                "…",
                egui::FontId::proportional(14.0),
                ui.visuals().weak_text_color(),
            );
        }
    }
    if frame.best {
        painter.rect_stroke(
            rect,
            2.0,
            egui::Stroke::new(2.0, egui::Color32::from_rgb(80, 200, 110)),
            egui::StrokeKind::Inside,
        );
    }
    response.on_hover_text(label)
}

fn paint_landmarks(
    painter: egui::Painter,
    image_rect: egui::Rect,
    points: &[[f32; 2]],
    scale: f32,
    radius: f32,
) {
    for [x, y] in points {
        if x.is_finite() && y.is_finite() {
            painter.circle_filled(
                image_rect.min + egui::vec2(x * scale, y * scale),
                radius,
                egui::Color32::from_rgb(80, 230, 120),
            );
        }
    }
}

fn frame_label(step: &StepRow, frame: &FrameRow, index: usize) -> String {
    format!(
        "{} {} frame {}{}",
        step.title,
        frame.role,
        index + 1,
        if frame.best { " (best)" } else { "" }
    )
}

fn outcome_text(outcome: Option<&StepOutcome>, confirmed: bool) -> String {
    match outcome {
        None => "to do".into(),
        Some(StepOutcome::Captured) if confirmed => {
            "captured when the operator confirmed the pose".into()
        }
        Some(StepOutcome::Captured) => "captured automatically".into(),
        Some(StepOutcome::CapturedManually { reason }) => {
            format!("captured by hand — reason: {reason}")
        }
        Some(StepOutcome::Skipped { reason }) => format!("skipped — reason: {reason}"),
    }
}

/// The gate metrics the booth measured on the best frontal frame when it accepted the step.
fn metrics_text(step: &StepRow) -> String {
    let Some(metrics) = &step.gate_metrics else {
        return match step.outcome {
            Some(StepOutcome::Skipped { .. }) => "Nothing was stored for this step.".into(),
            _ => "No gate metrics were measured on this step's frames (no face was tracked on the frontal frame kept).".into(),
        };
    };
    let number = |key: &str| metrics.get(key).and_then(serde_json::Value::as_f64);
    let mut parts = Vec::new();
    if let Some(score) = step.gate_score {
        parts.push(format!("gate score {score:.2}"));
    }
    if let Some(v) = number("frontalness_deg") {
        parts.push(format!("head {v:.1}° from frontal"));
    }
    if let Some(v) = number("mouth_opening") {
        parts.push(format!("mouth opening {v:.2} of the eye distance"));
    }
    if let Some(v) = number("stillness_motion") {
        parts.push(format!("motion {v:.3} eye distances per frame"));
    }
    if let Some(v) = number("inter_ocular_px") {
        parts.push(format!("eye distance {v:.0} px"));
    }
    format!("At capture: {}.", parts.join(", "))
}

fn load(store: &Store, consultation: RowId, view: &BoothView) -> Result<ReviewData, StoreError> {
    let captures = store.current_captures(consultation)?;
    let verdicts = store.step_verdicts(consultation)?;
    let mut steps = Vec::new();
    for step in &view.steps {
        let mut frames = Vec::new();
        let mut row = StepRow {
            id: step.id.clone(),
            title: step.title.clone(),
            outcome: step.outcome.clone(),
            verdict: verdicts
                .iter()
                .find(|(id, _)| *id == step.id)
                .map(|(_, v)| *v),
            operator_confirmed: false,
            gate_score: None,
            gate_metrics: None,
            frames: Vec::new(),
        };
        for capture in captures
            .iter()
            .filter(|c| c.capture.protocol_step == step.id)
        {
            let quality = &capture.capture.quality;
            let best = quality.get("best_frame") == Some(&serde_json::Value::Bool(true));
            if quality.get("operator_confirmed") == Some(&serde_json::Value::Bool(true)) {
                row.operator_confirmed = true;
            }
            let landmarks = if best {
                let sets = store.current_landmark_sets(capture.id)?;
                // A person's correction over the model's fit.
                sets.iter()
                    .rev()
                    .find(|s| {
                        matches!(
                            s.set.source,
                            crate::store::landmarks::LandmarkSource::Manual { .. }
                        )
                    })
                    .or_else(|| sets.last())
                    .map(|s| {
                        s.set
                            .points
                            .iter()
                            .map(|p| [p.x as f32, p.y as f32])
                            .collect()
                    })
                    .unwrap_or_default()
            } else {
                Vec::new()
            };
            if best && capture.capture.stream_role == "frontal" {
                row.gate_score = quality.get("gate_score").and_then(|v| v.as_f64());
                row.gate_metrics = quality
                    .get("gate_metrics")
                    .and_then(|v| v.as_object())
                    .cloned();
            }
            frames.push(FrameRow {
                capture_id: capture.id,
                media: capture.capture.media,
                role: capture.capture.stream_role.clone(),
                best,
                frame_time_us: capture.capture.frame_time_us,
                landmarks,
                source: capture.capture.source.clone(),
            });
        }
        // Best frames first (frontal, profile, depth), then the clip in time order.
        frames.sort_by_key(|f| (!f.best, f.frame_time_us, f.capture_id));
        row.frames = frames;
        steps.push(row);
    }
    let scans = store
        .list_scans()?
        .into_iter()
        .filter(|s| {
            s.record.scan.consultation_id == consultation && s.record.scan.method == FUSION_METHOD
        })
        .filter_map(|s| {
            let p = &s.record.scan.parameters;
            Some(StepScan {
                step_id: p.get("step")?.as_str()?.to_string(),
                scan: s.record.id,
                vertices: p.get("vertices").and_then(|v| v.as_u64()).unwrap_or(0),
                frames_used: p
                    .get("fusion")
                    .and_then(|f| f.get("frames_used"))
                    .and_then(|v| v.as_u64())
                    .unwrap_or(0),
            })
        })
        .collect();
    Ok(ReviewData {
        steps,
        source: store.consultation_source(consultation)?,
        scans,
    })
}
