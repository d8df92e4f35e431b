//! The landmark editor of the annotation workspace (issue 13): the points of one image in one
//! scheme, with unlimited undo and redo, a selection that moves together, the current point
//! the guide describes, per-point visibility and confirmation, and the canvas that draws and
//! edits them (zoom about the cursor, pan, magnifier). The photo is decoded, searched for a
//! face, pre-annotated by the scheme's trained model when there is one, and re-toned
//! (brightness/contrast) on the editor's own worker thread ([`ImageWorker`]), never on the UI
//! thread.
//!
//! Keys (when no text field has focus): Tab / Shift+Tab next / previous point, N the next
//! point not yet confirmed, Enter confirms the current point and goes to the next unconfirmed
//! one, V cycles the visibility of the selection (visible → occluded → outside the image), G
//! selects the current point's group, arrows move the selection by one image pixel, Ctrl+arrows
//! pan, + / − zoom, 0 fits the image, Ctrl+Z undo, Ctrl+Shift+Z or Ctrl+Y redo.

use std::collections::BTreeSet;
use std::thread::JoinHandle;

use crossbeam_channel::{Receiver, Sender, TrySendError};
use egui::{Color32, Key, Pos2, Rect, Sense, Stroke, StrokeKind, Vec2};

use crate::store::landmarks::{LandmarkPoint, Visibility};
use crate::store::{MediaHash, MediaStore};
use crate::vision::detect::{FaceBox, FaceDetector};
use crate::vision::ert::dlib_gray;
use crate::vision::landmark_service::{load_model_from_media, ChosenModel};
use crate::vision::model_fit;
use crate::vision::scheme::{BuiltinScheme, Scheme, View};

/// One point being edited.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EditPoint {
    pub x: f64,
    pub y: f64,
    pub visibility: Visibility,
    /// The annotator has placed or accepted it.
    pub confirmed: bool,
}

/// The editable shape with its history and view.
pub struct Editor {
    scheme: &'static Scheme,
    points: Vec<EditPoint>,
    undo: Vec<Vec<EditPoint>>,
    redo: Vec<Vec<EditPoint>>,
    current: usize,
    selected: BTreeSet<usize>,
    /// Zoom relative to fitting the image in the canvas.
    zoom: f32,
    pan: Vec2,
    image_size: [u32; 2],
    /// The points when a drag began (pushed on the undo stack when it ends).
    drag_start: Option<Vec<EditPoint>>,
    panning: bool,
    /// Screen rect and transform of the last frame (for tests and the magnifier).
    view: Option<(Rect, f32, Pos2)>,
    pub brightness: f32,
    pub contrast: f32,
    pub mirror_guide: bool,
    pub magnifier: bool,
}

impl Editor {
    pub fn new(scheme: &'static Scheme, points: Vec<EditPoint>, image_size: [u32; 2]) -> Editor {
        Editor {
            scheme,
            points,
            undo: Vec::new(),
            redo: Vec::new(),
            current: 0,
            selected: BTreeSet::from([0]),
            zoom: 1.0,
            pan: Vec2::ZERO,
            image_size,
            drag_start: None,
            panning: false,
            view: None,
            brightness: 0.0,
            contrast: 1.0,
            mirror_guide: false,
            magnifier: true,
        }
    }

    pub fn scheme(&self) -> &'static Scheme {
        self.scheme
    }

    pub fn points(&self) -> &[EditPoint] {
        &self.points
    }

    pub fn current(&self) -> usize {
        self.current
    }

    pub fn selected(&self) -> &BTreeSet<usize> {
        &self.selected
    }

    pub fn can_undo(&self) -> bool {
        !self.undo.is_empty()
    }

    pub fn can_redo(&self) -> bool {
        !self.redo.is_empty()
    }

    /// The points as the store keeps them.
    pub fn landmark_points(&self) -> Vec<LandmarkPoint> {
        self.points
            .iter()
            .map(|p| LandmarkPoint {
                x: p.x,
                y: p.y,
                visibility: p.visibility,
            })
            .collect()
    }

    /// How many points are not confirmed yet.
    pub fn unconfirmed(&self) -> usize {
        self.points.iter().filter(|p| !p.confirmed).count()
    }

    /// Where point `index` was drawn on screen in the last frame.
    pub fn screen_pos(&self, index: usize) -> Option<Pos2> {
        let (_, scale, origin) = self.view?;
        let p = self.points.get(index)?;
        Some(origin + Vec2::new(p.x as f32, p.y as f32) * scale)
    }

    /// The image position under a screen position, in the last frame's view.
    pub fn image_pos(&self, screen: Pos2) -> Option<[f64; 2]> {
        let (_, scale, origin) = self.view?;
        let v = (screen - origin) / scale;
        Some([f64::from(v.x), f64::from(v.y)])
    }

    fn checkpoint(&mut self) {
        self.undo.push(self.points.clone());
        self.redo.clear();
    }

    pub fn undo(&mut self) {
        if let Some(previous) = self.undo.pop() {
            self.redo
                .push(std::mem::replace(&mut self.points, previous));
        }
    }

    pub fn redo(&mut self) {
        if let Some(next) = self.redo.pop() {
            self.undo.push(std::mem::replace(&mut self.points, next));
        }
    }

    /// Moves the selection by `delta` image pixels (one undo step).
    pub fn move_selection(&mut self, delta: [f64; 2]) {
        self.checkpoint();
        self.shift_selection(delta);
    }

    fn shift_selection(&mut self, delta: [f64; 2]) {
        for &i in &self.selected {
            if let Some(p) = self.points.get_mut(i) {
                p.x += delta[0];
                p.y += delta[1];
                p.confirmed = true;
            }
        }
    }

    /// Makes `index` the current point and the only selected one.
    pub fn select(&mut self, index: usize) {
        if index < self.points.len() {
            self.current = index;
            self.selected = BTreeSet::from([index]);
        }
    }

    pub fn next_point(&mut self, forward: bool) {
        let n = self.points.len();
        if n > 0 {
            self.select(if forward {
                (self.current + 1) % n
            } else {
                (self.current + n - 1) % n
            });
        }
    }

    /// Goes to the first unconfirmed point after the current one (wrapping); `false` when
    /// every point is confirmed.
    pub fn next_unconfirmed(&mut self) -> bool {
        let n = self.points.len();
        let found = (1..=n)
            .map(|k| (self.current + k) % n)
            .find(|&i| !self.points[i].confirmed);
        if let Some(i) = found {
            self.select(i);
        }
        found.is_some()
    }

    /// Confirms the current point as it is and goes on to the next unconfirmed one.
    pub fn confirm_current(&mut self) {
        if self.points.get(self.current).is_some_and(|p| !p.confirmed) {
            self.checkpoint();
            self.points[self.current].confirmed = true;
        }
        self.next_unconfirmed();
    }

    /// Cycles the selection's visibility: visible → occluded → outside the image → visible.
    pub fn cycle_visibility(&mut self) {
        self.checkpoint();
        for &i in &self.selected {
            let p = &mut self.points[i];
            p.visibility = match p.visibility {
                Visibility::Visible => Visibility::Occluded,
                Visibility::Occluded => Visibility::Absent,
                Visibility::Absent => Visibility::Visible,
            };
            p.confirmed = true;
        }
    }

    /// Selects every point of the current point's group (e.g. the whole jaw).
    pub fn select_group(&mut self) {
        let group = &self.scheme.points()[self.current].group;
        self.selected = self
            .scheme
            .points()
            .iter()
            .enumerate()
            .filter(|(_, p)| &p.group == group)
            .map(|(i, _)| i)
            .collect();
    }

    fn keys(&mut self, ui: &egui::Ui) {
        if ui.ctx().egui_wants_keyboard_input() {
            return;
        }
        use egui::Modifiers as M;
        let pressed = |m: M, k: Key| ui.input_mut(|i| i.consume_key(m, k));
        if pressed(M::COMMAND | M::SHIFT, Key::Z) || pressed(M::COMMAND, Key::Y) {
            self.redo();
        }
        if pressed(M::COMMAND, Key::Z) {
            self.undo();
        }
        if pressed(M::SHIFT, Key::Tab) {
            self.next_point(false);
        }
        if pressed(M::NONE, Key::Tab) {
            self.next_point(true);
        }
        if pressed(M::NONE, Key::N) {
            self.next_unconfirmed();
        }
        if pressed(M::NONE, Key::Enter) {
            self.confirm_current();
        }
        if pressed(M::NONE, Key::V) {
            self.cycle_visibility();
        }
        if pressed(M::NONE, Key::G) {
            self.select_group();
        }
        if pressed(M::NONE, Key::Plus) || pressed(M::NONE, Key::Equals) {
            self.zoom = (self.zoom * 1.25).min(40.0);
        }
        if pressed(M::NONE, Key::Minus) {
            self.zoom = (self.zoom / 1.25).max(0.2);
        }
        if pressed(M::NONE, Key::Num0) {
            self.zoom = 1.0;
            self.pan = Vec2::ZERO;
        }
        for (key, d) in [
            (Key::ArrowLeft, [-1.0, 0.0]),
            (Key::ArrowRight, [1.0, 0.0]),
            (Key::ArrowUp, [0.0, -1.0]),
            (Key::ArrowDown, [0.0, 1.0]),
        ] {
            if pressed(M::COMMAND, key) {
                self.pan -= Vec2::new(d[0] as f32, d[1] as f32) * 40.0;
            }
            if pressed(M::NONE, key) {
                self.move_selection(d);
            }
        }
    }

    /// The point nearest `screen` within `radius` screen pixels.
    fn hit(&self, screen: Pos2, radius: f32) -> Option<usize> {
        (0..self.points.len())
            .filter_map(|i| Some((i, self.screen_pos(i)?.distance(screen))))
            .filter(|(_, d)| *d <= radius)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(i, _)| i)
    }

    /// Draws and edits: `editable` false shows the points only (the adjudication's view of
    /// an annotator's set).
    pub fn canvas(
        &mut self,
        ui: &mut egui::Ui,
        texture: Option<&egui::TextureHandle>,
        label: &str,
        editable: bool,
    ) {
        let size = ui.available_size().max(Vec2::splat(50.0));
        let (rect, response) = ui.allocate_exact_size(size, Sense::click_and_drag());
        response.widget_info(|| egui::WidgetInfo::labeled(egui::Role::Image, true, label));
        let image =
            Vec2::new(self.image_size[0] as f32, self.image_size[1] as f32).max(Vec2::splat(1.0));
        let fit = (rect.width() / image.x).min(rect.height() / image.y);
        // Zoom about the cursor: the image point under it stays under it.
        if response.hovered() {
            let scroll = ui.input(|i| i.smooth_scroll_delta.y);
            if scroll != 0.0 {
                if let (Some(cursor), Some(before)) = (response.hover_pos(), self.view) {
                    let old = before.1;
                    self.zoom = (self.zoom * (scroll * 0.003).exp()).clamp(0.2, 40.0);
                    let new = fit * self.zoom;
                    let origin = before.2;
                    let new_origin = cursor - (cursor - origin) * (new / old);
                    self.pan += new_origin - origin;
                }
            }
        }
        let scale = fit * self.zoom;
        let origin = rect.center() - image * scale / 2.0 + self.pan;
        self.view = Some((rect, scale, origin));
        if editable {
            self.keys(ui);
            self.pointer(ui, &response);
        } else if response.dragged() {
            self.pan += response.drag_delta();
        }
        let (_, scale, origin) = self.view.unwrap_or((rect, scale, origin));
        let painter = ui.painter_at(rect);
        painter.rect_filled(rect, 0.0, Color32::from_gray(20));
        let image_rect = Rect::from_min_size(origin, image * scale);
        if let Some(texture) = texture {
            painter.image(
                texture.id(),
                image_rect,
                Rect::from_min_max(Pos2::ZERO, Pos2::new(1.0, 1.0)),
                Color32::WHITE,
            );
        }
        let to_screen = |p: &EditPoint| origin + Vec2::new(p.x as f32, p.y as f32) * scale;
        self.draw_points(&painter, &to_screen, 1.0);
        if editable && self.magnifier {
            if let (Some(cursor), Some(texture)) = (response.hover_pos(), texture) {
                self.draw_magnifier(&painter, rect, cursor, texture, scale, origin);
            }
        }
    }

    fn pointer(&mut self, ui: &egui::Ui, response: &egui::Response) {
        let shift = ui.input(|i| i.modifiers.shift);
        if response.drag_started_by(egui::PointerButton::Primary) {
            // Where the button went down, not where the pointer is once the drag is decided.
            let at = ui.input(|i| i.pointer.press_origin());
            match at.and_then(|p| self.hit(p, 9.0)) {
                Some(i) => {
                    if shift {
                        self.selected.insert(i);
                    } else if !self.selected.contains(&i) {
                        self.selected = BTreeSet::from([i]);
                    }
                    self.current = i;
                    self.drag_start = Some(self.points.clone());
                }
                None => self.panning = true,
            }
        } else if response.drag_started() {
            self.panning = true;
        }
        if response.dragged() {
            let delta = response.drag_delta();
            if self.drag_start.is_some() {
                if let Some((_, scale, _)) = self.view {
                    let d = delta / scale;
                    self.shift_selection([f64::from(d.x), f64::from(d.y)]);
                }
            } else if self.panning {
                self.pan += delta;
                if let Some((rect, scale, origin)) = self.view {
                    self.view = Some((rect, scale, origin + delta));
                }
            }
        }
        if response.drag_stopped() {
            if let Some(before) = self.drag_start.take() {
                if before != self.points {
                    self.undo.push(before);
                    self.redo.clear();
                }
            }
            self.panning = false;
        }
        if response.clicked() {
            if let Some(i) = response
                .interact_pointer_pos()
                .and_then(|p| self.hit(p, 9.0))
            {
                if shift {
                    if !self.selected.remove(&i) {
                        self.selected.insert(i);
                    }
                    self.current = i;
                } else {
                    self.select(i);
                }
            }
        }
    }

    fn draw_points(
        &self,
        painter: &egui::Painter,
        to_screen: &dyn Fn(&EditPoint) -> Pos2,
        zoom: f32,
    ) {
        let line = Stroke::new(1.0, Color32::from_rgba_unmultiplied(120, 200, 255, 140));
        for &(a, b) in self.scheme.connections() {
            let (pa, pb) = (&self.points[a], &self.points[b]);
            if pa.visibility != Visibility::Absent && pb.visibility != Visibility::Absent {
                painter.line_segment([to_screen(pa), to_screen(pb)], line);
            }
        }
        for (i, p) in self.points.iter().enumerate() {
            let at = to_screen(p);
            let colour = if self.selected.contains(&i) {
                Color32::YELLOW
            } else if p.confirmed {
                Color32::from_rgb(80, 220, 110)
            } else {
                Color32::from_rgb(255, 150, 40)
            };
            let r = 3.5 * zoom;
            match p.visibility {
                Visibility::Visible => {
                    painter.circle_filled(at, r, colour);
                }
                // Hollow: placed where it is estimated to be, behind something.
                Visibility::Occluded => {
                    painter.circle_stroke(at, r + 0.5, Stroke::new(1.5, colour));
                }
                // A red cross: outside the image, no position.
                Visibility::Absent => {
                    let s = Stroke::new(1.5, Color32::RED);
                    let d = Vec2::splat(r);
                    painter.line_segment([at - d, at + d], s);
                    painter.line_segment([at + Vec2::new(-r, r), at + Vec2::new(r, -r)], s);
                }
            }
            if i == self.current {
                painter.circle_stroke(at, r + 4.0, Stroke::new(1.5, Color32::WHITE));
            }
        }
    }

    /// A 4× view of the image around the cursor, in the canvas corner away from it.
    fn draw_magnifier(
        &self,
        painter: &egui::Painter,
        rect: Rect,
        cursor: Pos2,
        texture: &egui::TextureHandle,
        scale: f32,
        origin: Pos2,
    ) {
        const SIDE: f32 = 160.0;
        const FACTOR: f32 = 4.0;
        let mut corner = cursor + Vec2::new(24.0, 24.0);
        if corner.x + SIDE > rect.right() {
            corner.x = cursor.x - 24.0 - SIDE;
        }
        if corner.y + SIDE > rect.bottom() {
            corner.y = cursor.y - 24.0 - SIDE;
        }
        let inset = Rect::from_min_size(corner, Vec2::splat(SIDE));
        let image =
            Vec2::new(self.image_size[0] as f32, self.image_size[1] as f32).max(Vec2::splat(1.0));
        let centre = (cursor - origin) / scale;
        let half = SIDE / (2.0 * scale * FACTOR);
        let uv = Rect::from_min_max(
            Pos2::new((centre.x - half) / image.x, (centre.y - half) / image.y),
            Pos2::new((centre.x + half) / image.x, (centre.y + half) / image.y),
        );
        painter.rect_filled(inset, 0.0, Color32::BLACK);
        painter.image(texture.id(), inset, uv, Color32::WHITE);
        let mag = scale * FACTOR;
        let to_inset =
            |p: &EditPoint| inset.center() + (Vec2::new(p.x as f32, p.y as f32) - centre) * mag;
        self.draw_points(&painter.with_clip_rect(inset), &to_inset, 1.5);
        let cross = Stroke::new(1.0, Color32::from_white_alpha(160));
        painter.line_segment([inset.center_top(), inset.center_bottom()], cross);
        painter.line_segment([inset.left_center(), inset.right_center()], cross);
        painter.rect_stroke(
            inset,
            0.0,
            Stroke::new(1.0, Color32::WHITE),
            StrokeKind::Outside,
        );
    }

    /// The scheme's template with the current point marked (the guide's drawing); mirrored
    /// for the other profile side when asked.
    pub fn template_drawing(&self, ui: &mut egui::Ui) {
        let (rect, _) =
            ui.allocate_exact_size(Vec2::new(ui.available_width(), 220.0), Sense::hover());
        let painter = ui.painter_at(rect);
        painter.rect_filled(rect, 4.0, Color32::from_gray(30));
        let template = self.scheme.template_shape();
        let (mut min, mut max) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in &template {
            min = [min[0].min(p.x), min[1].min(p.y)];
            max = [max[0].max(p.x), max[1].max(p.y)];
        }
        let span = (max[0] - min[0]).max(max[1] - min[1]).max(1e-6) as f32;
        let s = (rect.width().min(rect.height()) - 20.0) / span;
        let mirror = self.mirror_guide && self.scheme.view == View::Profile;
        let at = |i: usize| {
            let p = template[i];
            let x = if mirror { max[0] - p.x } else { p.x - min[0] };
            rect.center()
                + Vec2::new(
                    (x as f32) - (max[0] - min[0]) as f32 / 2.0,
                    (p.y - min[1]) as f32 - (max[1] - min[1]) as f32 / 2.0,
                ) * s
        };
        for &(a, b) in self.scheme.connections() {
            painter.line_segment([at(a), at(b)], Stroke::new(1.0, Color32::from_gray(110)));
        }
        for i in 0..template.len() {
            let colour = if i == self.current {
                Color32::YELLOW
            } else {
                Color32::from_gray(170)
            };
            painter.circle_filled(at(i), if i == self.current { 4.5 } else { 1.8 }, colour);
        }
    }
}

/// What the image worker sends back.
pub enum ImageMessage {
    /// The decoded photo (pixel size of the stored frame), the face found on it if asked, and
    /// the trained model's fit if one was asked for.
    Loaded {
        image: egui::ColorImage,
        size: [u32; 2],
        face: Option<FaceBox>,
        model: Option<Box<ModelFit>>,
    },
    /// The photo re-toned for new brightness/contrast settings.
    Toned(egui::ColorImage),
    Failed(String),
}

/// A trained model to pre-annotate the photo with (issue 13: "the best model for that
/// scheme"), fitted on the worker as the model was trained ([`crate::vision::model_fit`]).
#[derive(Debug, Clone)]
pub struct ModelRequest {
    pub chosen: ChosenModel,
    pub scheme: BuiltinScheme,
    /// The 68 points of a fit already on the photo (the booth's), which box a frontal
    /// scheme's model as its training boxes were; without them the face is detected.
    pub ibug68: Option<Vec<[f64; 2]>>,
}

/// The model's points on the photo, or why it could not fit.
#[derive(Debug, Clone)]
pub struct ModelFit {
    pub chosen: ChosenModel,
    pub points: Result<Vec<[f64; 2]>, String>,
}

/// The editor's worker: decodes the stored photo, detects the face when the scheme has no
/// fitted points to start from, fits the scheme's trained model when asked, then re-tones the
/// photo on request (latest request wins).
pub struct ImageWorker {
    tone: Option<Sender<(f32, f32)>>,
    results: Receiver<ImageMessage>,
    thread: Option<JoinHandle<()>>,
}

impl ImageWorker {
    pub fn start(
        media: MediaStore,
        hash: MediaHash,
        detect: Option<View>,
        model: Option<ModelRequest>,
    ) -> ImageWorker {
        let (tone, tone_rx) = crossbeam_channel::bounded::<(f32, f32)>(1);
        let (result_tx, results) = crossbeam_channel::bounded::<ImageMessage>(2);
        let thread = std::thread::Builder::new()
            .name("annotation-image".into())
            .spawn(move || {
                let rgb = match load(&media, &hash) {
                    Ok(rgb) => rgb,
                    Err(problem) => {
                        let _ = result_tx.send(ImageMessage::Failed(problem));
                        return;
                    }
                };
                // A frontal model without a 68-point fit to box from starts from the face.
                let frontal_model_needs_face = model.as_ref().is_some_and(|m| {
                    m.ibug68.is_none() && m.scheme != BuiltinScheme::BoothProfile52
                });
                let detect = detect.or(frontal_model_needs_face.then_some(View::Frontal));
                let face = detect.and_then(|view| detect_face(&rgb, view));
                let model = model.map(|request| Box::new(fit_model(&media, &rgb, request, face)));
                let size = [rgb.width(), rgb.height()];
                if result_tx
                    .send(ImageMessage::Loaded {
                        image: toned(&rgb, 0.0, 1.0),
                        size,
                        face,
                        model,
                    })
                    .is_err()
                {
                    return;
                }
                for (brightness, contrast) in tone_rx {
                    if result_tx
                        .send(ImageMessage::Toned(toned(&rgb, brightness, contrast)))
                        .is_err()
                    {
                        break;
                    }
                }
            })
            .ok();
        ImageWorker {
            tone: thread.is_some().then_some(tone),
            results,
            thread,
        }
    }

    /// Asks for the photo with new tone settings; a request the worker has not taken yet is
    /// replaced on a later frame (returns `false` then).
    pub fn retone(&self, brightness: f32, contrast: f32) -> bool {
        match self
            .tone
            .as_ref()
            .map(|tx| tx.try_send((brightness, contrast)))
        {
            Some(Ok(())) => true,
            Some(Err(TrySendError::Full(_))) | Some(Err(TrySendError::Disconnected(_))) | None => {
                false
            }
        }
    }

    pub fn poll(&self) -> Option<ImageMessage> {
        self.results.try_recv().ok()
    }
}

/// Loads the chosen model and fits it on the photo as it was trained: a frontal scheme from
/// the box of the photo's 68-point fit, else from the detected face; the profile from the
/// profile detector on either side.
fn fit_model(
    media: &MediaStore,
    rgb: &image::RgbImage,
    request: ModelRequest,
    face: Option<FaceBox>,
) -> ModelFit {
    let points = (|| {
        let predictor =
            load_model_from_media(media, &request.chosen.record).map_err(|e| e.to_string())?;
        let expected = crate::morphometry::builtin_scheme(request.scheme)
            .map_err(|e| e.to_string())?
            .len();
        if predictor.num_parts() != expected {
            return Err(format!(
                "it has {} parts, the scheme {expected}",
                predictor.num_parts()
            ));
        }
        let gray = dlib_gray(rgb);
        match (request.scheme, &request.ibug68, face) {
            (BuiltinScheme::BoothProfile52, _, _) => {
                let detector = crate::vision::haar::HaarDetector::profile(
                    Default::default(),
                    crate::vision::haar::Mirroring::AsTrained,
                )
                .map_err(|e| format!("profile detector: {e}"))?;
                model_fit::fit_profile(&predictor, &detector, &gray)
                    .ok_or_else(|| "no profile found on the photo".to_owned())
            }
            (_, Some(ibug68), _) => model_fit::fit_from_ibug68(&predictor, &gray, ibug68)
                .ok_or_else(|| "the 68-point fit spans no box".to_owned()),
            (_, None, Some(face)) => Ok(model_fit::fit_from_face(&predictor, &gray, face)),
            (_, None, None) => Err("no face found on the photo".to_owned()),
        }
    })();
    ModelFit {
        chosen: request.chosen,
        points,
    }
}

impl Drop for ImageWorker {
    fn drop(&mut self) {
        self.tone = None;
        let (_, empty) = crossbeam_channel::bounded(0);
        drop(std::mem::replace(&mut self.results, empty));
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn load(media: &MediaStore, hash: &MediaHash) -> Result<image::RgbImage, String> {
    let bytes = media.read(hash).map_err(|e| e.to_string())?;
    let image = image::ImageReader::new(std::io::Cursor::new(&bytes))
        .with_guessed_format()
        .map_err(|e| format!("media {hash}: {e}"))?
        .decode()
        .map_err(|e| format!("media {hash} cannot be decoded: {e}"))?;
    Ok(image.to_rgb8())
}

/// The largest face: SeetaFace on frontal photos, the Haar profile cascade (both sides) on
/// profiles; `None` when the detector is unavailable or finds nothing.
fn detect_face(rgb: &image::RgbImage, view: View) -> Option<FaceBox> {
    let grey = image::DynamicImage::ImageRgb8(rgb.clone()).to_luma8();
    let faces = match view {
        View::Frontal => crate::vision::seeta::SeetaDetector::new(Default::default())
            .ok()?
            .detect(&grey)
            .ok()?,
        View::Profile => crate::vision::haar::HaarDetector::profile(
            Default::default(),
            crate::vision::haar::Mirroring::BothSides,
        )
        .ok()?
        .detect(&grey)
        .ok()?,
    };
    faces
        .into_iter()
        .max_by(|a, b| a.area().total_cmp(&b.area()))
}

/// `contrast · (v − 128) + 128 + brightness`, clamped, per channel.
fn toned(rgb: &image::RgbImage, brightness: f32, contrast: f32) -> egui::ColorImage {
    let lut: Vec<u8> = (0..256)
        .map(|v| ((v as f32 - 128.0) * contrast + 128.0 + brightness).clamp(0.0, 255.0) as u8)
        .collect();
    let pixels: Vec<u8> = rgb.as_raw().iter().map(|&v| lut[usize::from(v)]).collect();
    egui::ColorImage::from_rgb([rgb.width() as usize, rgb.height() as usize], &pixels)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn editor() -> Editor {
        let scheme = crate::morphometry::builtin_scheme(BuiltinScheme::Ibug68).unwrap();
        let points = (0..68)
            .map(|i| EditPoint {
                x: f64::from(i),
                y: 0.0,
                visibility: Visibility::Visible,
                confirmed: i % 2 == 0,
            })
            .collect();
        Editor::new(scheme, points, [100, 100])
    }

    #[test]
    fn undo_and_redo_walk_the_whole_history() {
        let mut e = editor();
        for _ in 0..50 {
            e.move_selection([1.0, 0.0]);
        }
        assert_eq!(e.points()[0].x, 50.0);
        for _ in 0..50 {
            e.undo();
        }
        assert_eq!(e.points()[0].x, 0.0);
        assert!(!e.can_undo());
        e.redo();
        e.redo();
        assert_eq!(e.points()[0].x, 2.0);
        // A new edit drops the redo branch.
        e.cycle_visibility();
        assert!(!e.can_redo());
        assert_eq!(e.points()[0].visibility, Visibility::Occluded);
        e.cycle_visibility();
        assert_eq!(e.points()[0].visibility, Visibility::Absent);
        e.undo();
        assert_eq!(e.points()[0].visibility, Visibility::Occluded);
    }

    #[test]
    fn navigation_finds_unconfirmed_points_and_groups() {
        let mut e = editor();
        assert!(e.next_unconfirmed());
        assert_eq!(e.current(), 1);
        e.confirm_current();
        assert_eq!(e.current(), 3, "1 confirmed, 2 was already");
        e.next_point(false);
        assert_eq!(e.current(), 2);
        e.select(0);
        e.select_group();
        assert_eq!(e.selected().len(), 17, "the jaw contour");
        e.move_selection([0.0, 5.0]);
        assert!(e.points()[..17].iter().all(|p| p.y == 5.0 && p.confirmed));
        assert_eq!(e.points()[17].y, 0.0);
    }

    #[test]
    fn tone_stretches_around_mid_grey() {
        let rgb = image::RgbImage::from_raw(2, 1, vec![100, 128, 200, 0, 10, 255]).unwrap();
        let image = toned(&rgb, 10.0, 2.0);
        let bytes: Vec<u8> = image
            .pixels
            .iter()
            .flat_map(|c| [c.r(), c.g(), c.b()])
            .collect();
        // 2·(100−128)+138 = 82; 138; 2·72+138 = 282 → 255; 0·… → 0; 2·(10−128)+138 < 0 → 0.
        assert_eq!(bytes, [82, 138, 255, 0, 0, 255]);
    }
}
