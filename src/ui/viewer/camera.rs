//! The viewer's camera: orthographic, so that one screen pixel is the same number of
//! millimetres everywhere in the view and the scale bar is exact; a trackball orbits about the
//! view centre, a drag pans, the wheel zooms about the point under the cursor.
//!
//! Frames: the world is the scan's frame (the depth sensor's, OpenCV convention: x right, y
//! down, z away from the sensor; a booth scan's face looks towards −z). The view frame is x
//! right, y up, z towards the viewer; `rotation` maps world directions to view directions.

use glam::{DMat3, DMat4, DQuat, DVec2, DVec3, DVec4};

/// The six standard views of a head scan, named from the reviewer's side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StandardView {
    /// From the sensor: the face.
    Front,
    Back,
    /// The patient's left profile (camera on the patient's left, nose pointing left).
    Left,
    Right,
    /// From above the head, the face towards the top of the screen.
    Top,
    /// From below the chin, the face towards the top of the screen.
    Bottom,
}

impl StandardView {
    pub const ALL: [StandardView; 6] = [
        StandardView::Front,
        StandardView::Left,
        StandardView::Right,
        StandardView::Top,
        StandardView::Bottom,
        StandardView::Back,
    ];

    pub fn label(self) -> &'static str {
        match self {
            StandardView::Front => "Front",
            StandardView::Back => "Back",
            StandardView::Left => "Left profile",
            StandardView::Right => "Right profile",
            StandardView::Top => "Top",
            StandardView::Bottom => "Bottom",
        }
    }

    /// World→view rotation: the view's x (right), y (up) and z (towards the viewer) axes in
    /// world coordinates, as rows.
    pub fn rotation(self) -> DQuat {
        let (x, y, z) = match self {
            StandardView::Front => (DVec3::X, DVec3::NEG_Y, DVec3::NEG_Z),
            StandardView::Back => (DVec3::NEG_X, DVec3::NEG_Y, DVec3::Z),
            StandardView::Left => (DVec3::Z, DVec3::NEG_Y, DVec3::X),
            StandardView::Right => (DVec3::NEG_Z, DVec3::NEG_Y, DVec3::NEG_X),
            StandardView::Top => (DVec3::NEG_X, DVec3::NEG_Z, DVec3::NEG_Y),
            StandardView::Bottom => (DVec3::X, DVec3::NEG_Z, DVec3::Y),
        };
        DQuat::from_mat3(&DMat3::from_cols(x, y, z).transpose())
    }
}

/// A bounding sphere the camera frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    pub centre: DVec3,
    pub radius: f64,
}

impl Bounds {
    /// The sphere around the axis-aligned box of `positions` (radius at least 1 mm).
    pub fn of(positions: &[[f64; 3]]) -> Bounds {
        let mut min = DVec3::splat(f64::INFINITY);
        let mut max = DVec3::splat(f64::NEG_INFINITY);
        for p in positions {
            let p = DVec3::from_array(*p);
            min = min.min(p);
            max = max.max(p);
        }
        if positions.is_empty() {
            return Bounds {
                centre: DVec3::ZERO,
                radius: 1.0,
            };
        }
        let centre = (min + max) / 2.0;
        let radius = positions
            .iter()
            .map(|p| DVec3::from_array(*p).distance(centre))
            .fold(0.0, f64::max)
            .max(1.0);
        Bounds { centre, radius }
    }
}

/// An orthographic camera looking at `target`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub rotation: DQuat,
    /// The world point at the centre of the view.
    pub target: DVec3,
    /// Millimetres from the view centre to its top edge.
    pub half_height: f64,
    /// Eye distance from the target along the view z axis; near and far planes are placed
    /// around the framed bounds.
    pub distance: f64,
    pub bounds: Bounds,
}

/// Radians of orbit per pixel of drag, per pixel of the view's shorter side: a drag across
/// the whole view turns the scan by π.
const ORBIT_PER_VIEW: f64 = std::f64::consts::PI;

impl Camera {
    /// The `view` of `bounds`, framed with a margin.
    pub fn framing(bounds: Bounds, view: StandardView) -> Camera {
        Camera {
            rotation: view.rotation(),
            target: bounds.centre,
            half_height: bounds.radius * 1.1,
            distance: bounds.radius * 3.0,
            bounds,
        }
    }

    /// Millimetres per pixel in a view `height_px` pixels high.
    pub fn mm_per_pixel(&self, height_px: f64) -> f64 {
        2.0 * self.half_height / height_px.max(1.0)
    }

    /// Trackball orbit about the target for a drag of `delta` pixels in a view of `size`
    /// pixels: the surface under the cursor follows the drag.
    pub fn orbit(&mut self, delta: DVec2, size: DVec2) {
        let length = delta.length();
        if length == 0.0 {
            return;
        }
        let angle = length / size.min_element().max(1.0) * ORBIT_PER_VIEW;
        // Screen y grows downwards; a drag to the right turns about view +y, down about +x.
        let axis = DVec3::new(delta.y, delta.x, 0.0) / length;
        self.rotation = (DQuat::from_axis_angle(axis, angle) * self.rotation).normalize();
    }

    /// Moves the view so the surface follows a drag of `delta` pixels.
    pub fn pan(&mut self, delta: DVec2, size: DVec2) {
        let mm = self.mm_per_pixel(size.y);
        let view_shift = DVec3::new(-delta.x * mm, delta.y * mm, 0.0);
        self.target += self.rotation.inverse() * view_shift;
    }

    /// Zooms by `factor` (< 1 magnifies) keeping the world point under `cursor` (pixels from
    /// the view's top-left corner) where it is on the screen.
    pub fn zoom_at(&mut self, factor: f64, cursor: DVec2, size: DVec2) {
        let factor = factor.clamp(0.01, 100.0);
        let new_half_height = (self.half_height * factor)
            .clamp(self.bounds.radius * 1e-3, self.bounds.radius * 100.0);
        let factor = new_half_height / self.half_height;
        let offset = self.view_offset(cursor, size);
        self.target += self.rotation.inverse() * (offset * (1.0 - factor));
        self.half_height = new_half_height;
    }

    /// The view-plane offset (millimetres, view axes) of a pixel from the view centre.
    fn view_offset(&self, pixel: DVec2, size: DVec2) -> DVec3 {
        let mm = self.mm_per_pixel(size.y);
        DVec3::new(
            (pixel.x - size.x / 2.0) * mm,
            -(pixel.y - size.y / 2.0) * mm,
            0.0,
        )
    }

    /// The eye ray through `pixel`: origin on the near side of the bounds, unit direction.
    pub fn ray(&self, pixel: DVec2, size: DVec2) -> (DVec3, DVec3) {
        let inverse = self.rotation.inverse();
        let origin =
            self.target + inverse * (self.view_offset(pixel, size) + DVec3::Z * self.distance);
        (origin, inverse * DVec3::NEG_Z)
    }

    /// Where `point` appears (pixels from the top-left corner) and its depth along the view
    /// direction from the eye plane.
    pub fn project(&self, point: DVec3, size: DVec2) -> (DVec2, f64) {
        let v = self.rotation * (point - self.target);
        let mm = self.mm_per_pixel(size.y);
        (
            DVec2::new(size.x / 2.0 + v.x / mm, size.y / 2.0 - v.y / mm),
            self.distance - v.z,
        )
    }

    /// Near and far plane distances from the eye enclosing the framed bounds wherever the
    /// target has been panned to.
    fn depth_range(&self) -> (f64, f64) {
        let centre_depth = self.distance - (self.rotation * (self.bounds.centre - self.target)).z;
        let margin = self.bounds.radius * 1.05;
        ((centre_depth - margin).max(0.0), centre_depth + margin)
    }

    /// World → clip matrix for wgpu (depth in [0, 1], 0 nearest), `aspect` = width / height.
    pub fn view_projection(&self, aspect: f64) -> DMat4 {
        let (near, far) = self.depth_range();
        let view = DMat4::from_translation(DVec3::new(0.0, 0.0, -self.distance))
            * DMat4::from_quat(self.rotation)
            * DMat4::from_translation(-self.target);
        let half_width = self.half_height * aspect.max(1e-6);
        // z_eye ∈ [−far, −near] ↦ [0, 1].
        let projection = DMat4::from_cols(
            DVec4::new(1.0 / half_width, 0.0, 0.0, 0.0),
            DVec4::new(0.0, 1.0 / self.half_height, 0.0, 0.0),
            DVec4::new(0.0, 0.0, -1.0 / (far - near), 0.0),
            DVec4::new(0.0, 0.0, -near / (far - near), 1.0),
        );
        projection * view
    }

    /// The direction towards the viewer in world coordinates (the headlight).
    pub fn towards_viewer(&self) -> DVec3 {
        self.rotation.inverse() * DVec3::Z
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SIZE: DVec2 = DVec2::new(800.0, 600.0);

    fn camera() -> Camera {
        Camera::framing(
            Bounds {
                centre: DVec3::new(10.0, 20.0, 500.0),
                radius: 100.0,
            },
            StandardView::Front,
        )
    }

    #[test]
    fn standard_views_are_rotations_looking_where_their_names_say() {
        let towards_viewer = |view: StandardView| view.rotation().inverse() * DVec3::Z;
        let up = |view: StandardView| view.rotation().inverse() * DVec3::Y;
        let close = |a: DVec3, b: DVec3| (a - b).length() < 1e-12;
        // The sensor looks along +z at a face looking along −z, y down.
        assert!(close(towards_viewer(StandardView::Front), DVec3::NEG_Z));
        assert!(close(up(StandardView::Front), DVec3::NEG_Y));
        assert!(close(towards_viewer(StandardView::Back), DVec3::Z));
        // The patient's left is +x (the image right of the sensor, facing the patient).
        assert!(close(towards_viewer(StandardView::Left), DVec3::X));
        assert!(close(towards_viewer(StandardView::Right), DVec3::NEG_X));
        assert!(close(towards_viewer(StandardView::Top), DVec3::NEG_Y));
        assert!(close(up(StandardView::Top), DVec3::NEG_Z));
        assert!(close(towards_viewer(StandardView::Bottom), DVec3::Y));
        for view in StandardView::ALL {
            let m = DMat3::from_quat(view.rotation());
            assert!(
                (m.determinant() - 1.0).abs() < 1e-12,
                "{view:?} is a proper rotation"
            );
        }
        // In the left profile the nose (−z) points to the screen's left.
        let camera = Camera::framing(camera().bounds, StandardView::Left);
        let (nose, _) = camera.project(camera.target + DVec3::NEG_Z * 50.0, SIZE);
        assert!(nose.x < SIZE.x / 2.0 - 10.0, "{nose}");
    }

    #[test]
    fn projection_and_ray_are_inverse_and_agree_with_the_clip_matrix() {
        let mut camera = camera();
        camera.orbit(DVec2::new(37.0, -12.0), SIZE);
        camera.pan(DVec2::new(5.0, 9.0), SIZE);
        let point = DVec3::new(40.0, -10.0, 470.0);
        let (pixel, depth) = camera.project(point, SIZE);
        let (origin, direction) = camera.ray(pixel, SIZE);
        // The point lies on the ray through its pixel, at its depth.
        assert!((origin + direction * depth - point).length() < 1e-9);
        let clip = camera.view_projection(SIZE.x / SIZE.y) * point.extend(1.0);
        let ndc_pixel = DVec2::new((clip.x + 1.0) / 2.0 * SIZE.x, (1.0 - clip.y) / 2.0 * SIZE.y);
        assert!(
            (ndc_pixel - pixel).length() < 1e-9,
            "{ndc_pixel} vs {pixel}"
        );
        assert!(
            (0.0..=1.0).contains(&clip.z),
            "inside the depth range: {}",
            clip.z
        );
    }

    #[test]
    fn zooming_keeps_the_point_under_the_cursor() {
        let mut camera = camera();
        let cursor = DVec2::new(620.0, 150.0);
        let (origin, direction) = camera.ray(cursor, SIZE);
        let point = origin + direction * camera.distance;
        camera.zoom_at(0.5, cursor, SIZE);
        let (pixel, _) = camera.project(point, SIZE);
        assert!((pixel - cursor).length() < 1e-9, "{pixel}");
        assert!((camera.half_height - 55.0).abs() < 1e-12);
    }

    #[test]
    fn a_horizontal_drag_turns_the_front_towards_the_drag() {
        let mut camera = camera();
        let front = camera.target + DVec3::NEG_Z * 100.0;
        let (before, _) = camera.project(front, SIZE);
        camera.orbit(DVec2::new(60.0, 0.0), SIZE);
        let (after, _) = camera.project(front, SIZE);
        assert!(after.x > before.x + 10.0, "{before} → {after}");
        // A drag across the shorter side turns by π: the back faces the viewer.
        let mut camera = self::camera();
        camera.orbit(DVec2::new(600.0, 0.0), SIZE);
        assert!((camera.towards_viewer() - DVec3::Z).length() < 1e-9);
    }

    #[test]
    fn panning_moves_the_surface_with_the_cursor() {
        let mut camera = camera();
        let point = DVec3::new(30.0, 40.0, 480.0);
        let (before, _) = camera.project(point, SIZE);
        camera.pan(DVec2::new(25.0, -14.0), SIZE);
        let (after, _) = camera.project(point, SIZE);
        assert!((after - before - DVec2::new(25.0, -14.0)).length() < 1e-9);
    }
}
