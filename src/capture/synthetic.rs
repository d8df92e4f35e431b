//! A synthetic depth sensor (and a matching synthetic colour camera) that renders a triangle
//! mesh from known poses, so that 3D fusion (thesis 5.3) and the booth pipeline can be measured
//! against exact ground truth: the mesh and every camera pose are public.
//!
//! Depth maps follow the Kinect's behaviour described in thesis 5.3 ("very noisy and contain
//! holes where no structured-light depth reading was possible"):
//! - axial Gaussian noise whose standard deviation grows quadratically with depth and with the
//!   incidence angle, the model fitted by Nguyen, Izadi and Lovell, "Modeling Kinect Sensor
//!   Noise for Improved 3D Reconstruction and Tracking", 3DIMPVT 2012, eq. (1):
//!   σ_z(z, θ) = 1.2 mm + 1.9 mm/m²·(z − 0.4 m)² + 0.1 mm·m^½/√z · θ²/(π/2 − θ)²;
//!   Khoshelham and Elberink (Sensors 2012) derive the same quadratic growth from the
//!   disparity quantisation of structured light;
//! - values quantised to 1 mm (OpenNI's `DEPTH_1_MM` mode);
//! - holes where the surface is seen at a grazing angle, next to depth discontinuities (the
//!   projector's shadow and the mixed pixels on silhouettes) and outside the working range.
//!
//! Geometry uses the OpenCV camera convention (x right, y down, z forward) and metres. Poses are
//! camera-to-world transforms T_g,k as in thesis equation (5.3). The world frame is the head
//! frame at rest: origin at the head centre, y down, the face looking towards −z.

use std::sync::Arc;
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::error::CaptureError;
use super::frame::{Frame, FrameData, Intrinsics, PixelFormat, StreamInfo, StreamRole};
use super::replay::Pace;
use super::source::FrameSource;

/// An indexed triangle mesh in metres, triangles wound counter-clockwise seen from outside.
#[derive(Debug, Clone, PartialEq)]
pub struct TriangleMesh {
    pub vertices: Vec<Point3<f64>>,
    pub triangles: Vec<[u32; 3]>,
}

impl TriangleMesh {
    fn corners(&self, triangle: &[u32; 3]) -> [Point3<f64>; 3] {
        triangle.map(|i| self.vertices[i as usize])
    }

    /// Nearest intersection of the ray `origin + t·direction` (t > 0) with the mesh, by the
    /// Möller–Trumbore test against every triangle ("Fast, minimum storage ray/triangle
    /// intersection", J. Graphics Tools 1997). Brute force and independent of the renderer, it
    /// is the reference the renderer is tested against. Returns `(t, triangle index)`.
    pub fn first_hit(
        &self,
        origin: &Point3<f64>,
        direction: &Vector3<f64>,
    ) -> Option<(f64, usize)> {
        let mut best: Option<(f64, usize)> = None;
        for (index, triangle) in self.triangles.iter().enumerate() {
            let [a, b, c] = self.corners(triangle);
            let edge1 = b - a;
            let edge2 = c - a;
            let p = direction.cross(&edge2);
            let det = edge1.dot(&p);
            if det.abs() < 1e-15 {
                continue;
            }
            let to_origin = origin - a;
            let u = to_origin.dot(&p) / det;
            if !(0.0..=1.0).contains(&u) {
                continue;
            }
            let q = to_origin.cross(&edge1);
            let v = direction.dot(&q) / det;
            if v < 0.0 || u + v > 1.0 {
                continue;
            }
            let t = edge2.dot(&q) / det;
            if t > 1e-9 && best.is_none_or(|(best_t, _)| t < best_t) {
                best = Some((t, index));
            }
        }
        best
    }

    /// Unit normal of a triangle (outward for the meshes built here).
    pub fn triangle_normal(&self, index: usize) -> Vector3<f64> {
        let [a, b, c] = self.corners(&self.triangles[index]);
        (b - a).cross(&(c - a)).normalize()
    }
}

/// Parameters of the procedural head: an ellipsoid skull with a nose, a chin and two eye
/// sockets, enough relief for registration and fusion tests to have something face-shaped
/// (and asymmetric enough vertically that a pose cannot slide along the surface).
#[derive(Debug, Clone, PartialEq)]
pub struct HeadShape {
    /// Half width (x), half height (y) and half depth (z) of the ellipsoid, metres. Defaults
    /// are adult head dimensions: 150 mm wide, 210 mm high, 190 mm deep.
    pub semi_axes: Vector3<f64>,
    /// Nose tip protrusion above the ellipsoid, metres.
    pub nose_height: f64,
    /// Chin protrusion, metres.
    pub chin_height: f64,
    /// Depth of each eye socket below the ellipsoid, metres.
    pub eye_socket_depth: f64,
    /// Number of latitude bands and longitude segments of the mesh.
    pub rings: u32,
    pub segments: u32,
}

impl Default for HeadShape {
    fn default() -> Self {
        HeadShape {
            semi_axes: Vector3::new(0.075, 0.105, 0.095),
            nose_height: 0.022,
            chin_height: 0.012,
            eye_socket_depth: 0.008,
            rings: 64,
            segments: 96,
        }
    }
}

/// Anisotropic Gaussian bump on the unit sphere of directions.
struct Bump {
    centre: Vector3<f64>,
    height: f64,
    sigma_x: f64,
    sigma_y: f64,
}

impl Bump {
    fn at(&self, direction: &Vector3<f64>) -> f64 {
        if direction.dot(&self.centre) <= 0.0 {
            return 0.0;
        }
        let d = direction - self.centre;
        let exponent = d.x * d.x / (2.0 * self.sigma_x * self.sigma_x)
            + (d.y * d.y + d.z * d.z) / (2.0 * self.sigma_y * self.sigma_y);
        self.height * (-exponent).exp()
    }
}

/// Builds the procedural head as a closed latitude/longitude mesh centred at the origin,
/// y down, face towards −z.
pub fn head_mesh(shape: &HeadShape) -> Result<TriangleMesh, CaptureError> {
    if shape.rings < 3 || shape.segments < 3 {
        return Err(CaptureError::InvalidParameter {
            name: "head rings/segments",
            reason: "need at least 3 rings and 3 segments".into(),
        });
    }
    let axes = shape.semi_axes;
    if !(axes.iter().all(|a| a.is_finite() && *a > 0.0)) {
        return Err(CaptureError::InvalidParameter {
            name: "head semi_axes",
            reason: "must be positive".into(),
        });
    }
    let bumps = [
        Bump {
            centre: Vector3::new(0.0, 0.08, -1.0).normalize(),
            height: shape.nose_height,
            sigma_x: 0.10,
            sigma_y: 0.18,
        },
        Bump {
            centre: Vector3::new(0.0, 0.85, -0.55).normalize(),
            height: shape.chin_height,
            sigma_x: 0.20,
            sigma_y: 0.12,
        },
    ]
    .into_iter()
    .chain([-1.0, 1.0].map(|side| Bump {
        centre: Vector3::new(0.34 * side, -0.22, -1.0).normalize(),
        height: -shape.eye_socket_depth,
        sigma_x: 0.09,
        sigma_y: 0.07,
    }))
    .collect::<Vec<_>>();
    let surface_point = |polar: f64, azimuth: f64| -> Point3<f64> {
        let direction = Vector3::new(
            polar.sin() * azimuth.sin(),
            -polar.cos(),
            -polar.sin() * azimuth.cos(),
        );
        let ellipsoid_radius = 1.0
            / ((direction.x / axes.x).powi(2)
                + (direction.y / axes.y).powi(2)
                + (direction.z / axes.z).powi(2))
            .sqrt();
        let relief: f64 = bumps.iter().map(|b| b.at(&direction)).sum();
        Point3::from(direction * (ellipsoid_radius + relief))
    };
    let rings = shape.rings;
    let segments = shape.segments;
    let mut vertices = vec![surface_point(0.0, 0.0)];
    for ring in 1..rings {
        let polar = std::f64::consts::PI * f64::from(ring) / f64::from(rings);
        for segment in 0..segments {
            let azimuth = std::f64::consts::TAU * f64::from(segment) / f64::from(segments);
            vertices.push(surface_point(polar, azimuth));
        }
    }
    let bottom = vertices.len() as u32;
    vertices.push(surface_point(std::f64::consts::PI, 0.0));
    let ring_vertex = |ring: u32, segment: u32| 1 + (ring - 1) * segments + segment % segments;
    let mut triangles = Vec::new();
    for segment in 0..segments {
        triangles.push([0, ring_vertex(1, segment), ring_vertex(1, segment + 1)]);
        triangles.push([
            bottom,
            ring_vertex(rings - 1, segment + 1),
            ring_vertex(rings - 1, segment),
        ]);
    }
    for ring in 1..rings - 1 {
        for segment in 0..segments {
            let a = ring_vertex(ring, segment);
            let b = ring_vertex(ring, segment + 1);
            let c = ring_vertex(ring + 1, segment);
            let d = ring_vertex(ring + 1, segment + 1);
            triangles.push([a, c, b]);
            triangles.push([b, c, d]);
        }
    }
    // Orient every triangle outwards (the surface is star-shaped around the origin).
    for triangle in &mut triangles {
        let [a, b, c] = triangle.map(|i| vertices[i as usize]);
        let normal = (b - a).cross(&(c - a));
        let centroid = (a.coords + b.coords + c.coords) / 3.0;
        if normal.dot(&centroid) < 0.0 {
            triangle.swap(1, 2);
        }
    }
    Ok(TriangleMesh {
        vertices,
        triangles,
    })
}

/// The Kinect-like degradation applied to exact depth (module documentation).
#[derive(Debug, Clone, PartialEq)]
pub struct KinectNoise {
    /// Incidence angles above this (degrees between the pixel ray and the surface normal)
    /// give no reading.
    pub max_incidence_deg: f64,
    /// A depth jump larger than this to a 4-neighbour (or a neighbour without surface) makes a
    /// hole, metres.
    pub edge_jump_m: f64,
    /// Working range of the sensor, metres (OpenNI near mode starts at 0.4 m).
    pub min_range_m: f64,
    pub max_range_m: f64,
}

impl Default for KinectNoise {
    fn default() -> Self {
        KinectNoise {
            max_incidence_deg: 75.0,
            edge_jump_m: 0.01,
            min_range_m: 0.4,
            max_range_m: 4.0,
        }
    }
}

impl KinectNoise {
    /// Axial noise standard deviation in metres at depth `z_m` and incidence angle
    /// `incidence_rad` (Nguyen et al. 2012, eq. 1).
    pub fn sigma_m(z_m: f64, incidence_rad: f64) -> f64 {
        let angle = incidence_rad.clamp(0.0, std::f64::consts::FRAC_PI_2 - 1e-3);
        0.0012
            + 0.0019 * (z_m - 0.4).powi(2)
            + 0.0001 / z_m.sqrt() * angle * angle / (std::f64::consts::FRAC_PI_2 - angle).powi(2)
    }
}

/// Exact depth of a mesh seen from one pose, before any sensor degradation.
#[derive(Debug, Clone)]
pub struct DepthRender {
    pub width: u32,
    pub height: u32,
    /// z of the nearest surface along each pixel's ray, metres; NaN where the ray misses.
    pub depth_m: Vec<f64>,
    /// Cosine of the angle between the pixel ray and the surface normal (1 = head-on).
    pub cos_incidence: Vec<f64>,
}

/// Renders exact depth by rasterising every triangle with a z-buffer. Per pixel, depth is the
/// exact intersection of the pixel-centre ray with the triangle's plane, so the only error
/// left for the sensor model to add is the modelled one.
pub fn render_depth(
    mesh: &TriangleMesh,
    intrinsics: &Intrinsics,
    width: u32,
    height: u32,
    camera_to_world: &Isometry3<f64>,
) -> DepthRender {
    let pixels = width as usize * height as usize;
    let mut depth_m = vec![f64::NAN; pixels];
    let mut cos_incidence = vec![0.0; pixels];
    let world_to_camera = camera_to_world.inverse();
    let camera_vertices: Vec<Point3<f64>> =
        mesh.vertices.iter().map(|v| world_to_camera * v).collect();
    const NEAR_M: f64 = 1e-3;
    for triangle in &mesh.triangles {
        let [p0, p1, p2] = triangle.map(|i| camera_vertices[i as usize]);
        if p0.z <= NEAR_M || p1.z <= NEAR_M || p2.z <= NEAR_M {
            continue;
        }
        let q = [p0, p1, p2].map(|p| intrinsics.project(&p));
        let area = edge(q[0], q[1], q[2]);
        if area.abs() < 1e-12 {
            continue;
        }
        let u_min = q
            .iter()
            .map(|p| p.0)
            .fold(f64::INFINITY, f64::min)
            .ceil()
            .max(0.0);
        let u_max = q
            .iter()
            .map(|p| p.0)
            .fold(f64::NEG_INFINITY, f64::max)
            .floor();
        let v_min = q
            .iter()
            .map(|p| p.1)
            .fold(f64::INFINITY, f64::min)
            .ceil()
            .max(0.0);
        let v_max = q
            .iter()
            .map(|p| p.1)
            .fold(f64::NEG_INFINITY, f64::max)
            .floor();
        let u_max = u_max.min(f64::from(width) - 1.0);
        let v_max = v_max.min(f64::from(height) - 1.0);
        if u_min > u_max || v_min > v_max {
            continue;
        }
        let normal = (p1 - p0).cross(&(p2 - p0));
        let plane_offset = normal.dot(&p0.coords);
        let normal_length = normal.norm();
        let mut v = v_min;
        while v <= v_max {
            let mut u = u_min;
            while u <= u_max {
                let pixel = (u, v);
                let w0 = edge(q[1], q[2], pixel) / area;
                let w1 = edge(q[2], q[0], pixel) / area;
                let w2 = edge(q[0], q[1], pixel) / area;
                if w0 >= 0.0 && w1 >= 0.0 && w2 >= 0.0 {
                    let ray = intrinsics.ray(u, v);
                    let facing = normal.dot(&ray);
                    if facing.abs() > 1e-15 {
                        let z = plane_offset / facing;
                        let slot = v as usize * width as usize + u as usize;
                        if z > NEAR_M && (depth_m[slot].is_nan() || z < depth_m[slot]) {
                            depth_m[slot] = z;
                            cos_incidence[slot] = facing.abs() / (normal_length * ray.norm());
                        }
                    }
                }
                u += 1.0;
            }
            v += 1.0;
        }
    }
    DepthRender {
        width,
        height,
        depth_m,
        cos_incidence,
    }
}

/// Twice the signed area of the 2D triangle (a, b, c).
fn edge(a: (f64, f64), b: (f64, f64), c: (f64, f64)) -> f64 {
    (b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0)
}

/// Converts exact depth to sensor output in millimetres: without noise, just 1 mm
/// quantisation (and 0 where nothing is hit); with noise, holes, Gaussian axial noise and
/// range limits as well.
pub fn sensor_depth_mm(
    render: &DepthRender,
    noise: Option<&KinectNoise>,
    rng: &mut impl Rng,
) -> Vec<u16> {
    let width = render.width as usize;
    let height = render.height as usize;
    let mut out = vec![0u16; render.depth_m.len()];
    for y in 0..height {
        for x in 0..width {
            let slot = y * width + x;
            let z = render.depth_m[slot];
            if z.is_nan() {
                continue;
            }
            let Some(model) = noise else {
                out[slot] = to_mm(z);
                continue;
            };
            let incidence = render.cos_incidence[slot].clamp(0.0, 1.0).acos();
            if incidence.to_degrees() > model.max_incidence_deg {
                continue;
            }
            let neighbours = [
                (x > 0).then(|| slot - 1),
                (x + 1 < width).then(|| slot + 1),
                (y > 0).then(|| slot - width),
                (y + 1 < height).then(|| slot + width),
            ];
            let at_edge = neighbours.iter().flatten().any(|&n| {
                let zn = render.depth_m[n];
                zn.is_nan() || (zn - z).abs() > model.edge_jump_m
            });
            if at_edge {
                continue;
            }
            let noisy = z + KinectNoise::sigma_m(z, incidence) * standard_normal(rng);
            if noisy < model.min_range_m || noisy > model.max_range_m {
                continue;
            }
            out[slot] = to_mm(noisy);
        }
    }
    out
}

fn to_mm(z_m: f64) -> u16 {
    (z_m * 1000.0).round().clamp(1.0, f64::from(u16::MAX)) as u16
}

/// A standard normal sample (Box–Muller), so that no distribution crate is needed.
fn standard_normal(rng: &mut impl Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The patient's head movement during a synthetic take: lateral rotation (yaw) back and forth,
/// one of the booth's head motions (thesis 4.2.1). Moving the head in front of fixed cameras is
/// the same as moving the cameras around a still head, which is how fusion sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadMotion {
    pub yaw_amplitude_rad: f64,
    pub period_s: f64,
}

impl HeadMotion {
    /// A head that does not move.
    pub const STILL: HeadMotion = HeadMotion {
        yaw_amplitude_rad: 0.0,
        period_s: 1.0,
    };

    /// Head yaw (rotation about the vertical axis) at time `t_s`.
    pub fn yaw_at(&self, t_s: f64) -> f64 {
        self.yaw_amplitude_rad * (std::f64::consts::TAU * t_s / self.period_s).sin()
    }
}

/// Where the booth's devices sit relative to the head at rest (thesis 4.2.1: webcams at about
/// 40 cm, in front and on the patient's left; the Kinect in front, at 0.7 m, inside its working
/// range). Returned as camera-to-world poses.
pub fn booth_rig_pose(role: StreamRole) -> Isometry3<f64> {
    match role {
        StreamRole::Frontal => orbit_pose(0.0, 0.40),
        // The patient looks towards −z, so their left is +x; the camera looks back along −x.
        StreamRole::Profile => orbit_pose(-std::f64::consts::FRAC_PI_2, 0.40),
        StreamRole::Depth => orbit_pose(0.0, 0.70),
    }
}

/// A camera on a horizontal circle of radius `distance_m` around the head centre, looking at
/// it, `yaw_rad` around the vertical axis from straight in front.
pub fn orbit_pose(yaw_rad: f64, distance_m: f64) -> Isometry3<f64> {
    let rotation = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), yaw_rad);
    let position = rotation * Vector3::new(0.0, 0.0, -distance_m);
    Isometry3::from_parts(Translation3::from(position), rotation)
}

/// One synthetic device: what it is, where it is and how it degrades what it sees.
#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticCamera {
    pub role: StreamRole,
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    pub intrinsics: Intrinsics,
    /// Camera-to-world pose with the head at rest.
    pub rig: Isometry3<f64>,
    /// Depth degradation (depth role only); `None` renders exact, quantised depth.
    pub noise: Option<KinectNoise>,
}

impl SyntheticCamera {
    /// The booth device for `role` with typical sensor parameters: a Kinect v1 depth camera
    /// (640×480, fx = fy = 525 px, the OpenNI default calibration), or an HD webcam (1280×720,
    /// 70° horizontal field of view).
    pub fn booth(role: StreamRole, noise: Option<KinectNoise>) -> SyntheticCamera {
        let (width, height, intrinsics) = match role {
            StreamRole::Depth => (
                640,
                480,
                Intrinsics {
                    fx: 525.0,
                    fy: 525.0,
                    cx: 319.5,
                    cy: 239.5,
                },
            ),
            StreamRole::Frontal | StreamRole::Profile => (
                1280,
                720,
                Intrinsics::from_horizontal_fov(1280, 720, 70f64.to_radians()),
            ),
        };
        SyntheticCamera {
            role,
            width,
            height,
            fps: 30.0,
            intrinsics,
            rig: booth_rig_pose(role),
            noise: if role == StreamRole::Depth {
                noise
            } else {
                None
            },
        }
    }
}

/// Ground truth of a synthetic take: the mesh, the head motion and the camera.
#[derive(Debug, Clone)]
pub struct SyntheticScene {
    pub mesh: Arc<TriangleMesh>,
    pub motion: HeadMotion,
    pub camera: SyntheticCamera,
}

impl SyntheticScene {
    /// Exact camera-to-head pose (T_g,k, thesis eq. 5.3) `t_s` seconds into the take.
    pub fn camera_pose_at(&self, t_s: f64) -> Isometry3<f64> {
        let head = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), self.motion.yaw_at(t_s));
        Isometry3::from_parts(Translation3::identity(), head.inverse()) * self.camera.rig
    }
}

/// Streams renders of a [`SyntheticScene`]: depth frames for the depth role, shaded grey
/// renders encoded as JPEG (as an MJPEG webcam would deliver them) for colour roles. The
/// colour frames show no face: they exist to exercise the recording pipeline end to end.
pub struct SyntheticSource {
    scene: SyntheticScene,
    info: StreamInfo,
    rng: ChaCha8Rng,
    start_ns: i64,
    frame_count: Option<u64>,
    next_index: u64,
    pace: Pace,
    started: Option<Instant>,
}

impl SyntheticSource {
    /// A source of `frame_count` frames (unbounded if `None`) whose first frame is stamped
    /// `start_ns`; `seed` makes the noise reproducible.
    pub fn new(
        scene: SyntheticScene,
        start_ns: i64,
        frame_count: Option<u64>,
        pace: Pace,
        seed: u64,
    ) -> Result<SyntheticSource, CaptureError> {
        let camera = &scene.camera;
        camera.intrinsics.check("synthetic intrinsics")?;
        if camera.width == 0 || camera.height == 0 || !camera.fps.is_finite() || camera.fps <= 0.0 {
            return Err(CaptureError::InvalidParameter {
                name: "synthetic camera",
                reason: "size and fps must be positive".into(),
            });
        }
        let depth = camera.role == StreamRole::Depth;
        let info = StreamInfo {
            role: camera.role,
            width: camera.width,
            height: camera.height,
            pixel_format: if depth {
                PixelFormat::Depth16
            } else {
                PixelFormat::Mjpeg
            },
            nominal_fps: camera.fps,
            intrinsics: camera.intrinsics,
            depth_scale_mm: depth.then_some(1.0),
            device: format!(
                "synthetic {} (procedural head, {})",
                if depth {
                    "depth sensor"
                } else {
                    "colour camera"
                },
                if camera.noise.is_some() {
                    "Kinect noise model"
                } else {
                    "exact"
                }
            ),
        };
        Ok(SyntheticSource {
            scene,
            info,
            rng: ChaCha8Rng::seed_from_u64(seed),
            start_ns,
            frame_count,
            next_index: 0,
            pace,
            started: None,
        })
    }

    /// The ground truth: mesh, motion and camera.
    pub fn scene(&self) -> &SyntheticScene {
        &self.scene
    }

    /// Seconds since the start of the take of frame `index`.
    pub fn frame_time_s(&self, index: u64) -> f64 {
        index as f64 / self.scene.camera.fps
    }

    fn render_colour_jpeg(&self, render: &DepthRender) -> Result<Vec<u8>, CaptureError> {
        // Lambertian shading with the light at the camera, on a mid-grey background.
        let rgb: Vec<u8> = render
            .depth_m
            .iter()
            .zip(&render.cos_incidence)
            .flat_map(|(z, c)| {
                let level = if z.is_nan() {
                    60
                } else {
                    (40.0 + 200.0 * c) as u8
                };
                [level, level, level]
            })
            .collect();
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 85)
            .encode(
                &rgb,
                render.width,
                render.height,
                image::ExtendedColorType::Rgb8,
            )
            .map_err(|e| CaptureError::Device {
                device: self.info.device.clone(),
                reason: format!("JPEG encoding failed: {e}"),
            })?;
        Ok(jpeg)
    }
}

impl FrameSource for SyntheticSource {
    fn info(&self) -> &StreamInfo {
        &self.info
    }

    fn next_frame(&mut self) -> Result<Option<Frame>, CaptureError> {
        if self.frame_count.is_some_and(|n| self.next_index >= n) {
            return Ok(None);
        }
        let mut index = self.next_index;
        if self.pace == Pace::Original {
            let started = *self.started.get_or_insert_with(Instant::now);
            let elapsed = started.elapsed();
            // Like a real sensor, frames keep to the clock: when rendering falls behind, the
            // frames whose time has passed are skipped (and show as missing indices), rather
            // than stamped with times that never happened.
            let due_now = (elapsed.as_secs_f64() * self.scene.camera.fps).floor() as u64;
            if due_now > index {
                index = due_now;
                if self.frame_count.is_some_and(|n| index >= n) {
                    return Ok(None);
                }
            }
            let due = Duration::from_secs_f64(self.frame_time_s(index));
            if due > elapsed {
                std::thread::sleep(due - elapsed);
            }
        }
        self.next_index = index + 1;
        let t_s = self.frame_time_s(index);
        let camera = &self.scene.camera;
        let render = render_depth(
            &self.scene.mesh,
            &camera.intrinsics,
            camera.width,
            camera.height,
            &self.scene.camera_pose_at(t_s),
        );
        let data = if camera.role == StreamRole::Depth {
            FrameData::Depth16(
                sensor_depth_mm(&render, camera.noise.as_ref(), &mut self.rng).into(),
            )
        } else {
            FrameData::Jpeg(self.render_colour_jpeg(&render)?.into())
        };
        Ok(Some(Frame {
            index,
            timestamp_ns: self.start_ns + (t_s * 1e9).round() as i64,
            width: camera.width,
            height: camera.height,
            data,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn depth_camera(noise: Option<KinectNoise>) -> SyntheticCamera {
        SyntheticCamera::booth(StreamRole::Depth, noise)
    }

    /// Pixels on a regular grid, with the exact ray-cast depth (metres) where the ray hits.
    fn raycast_grid(
        mesh: &TriangleMesh,
        camera: &SyntheticCamera,
        pose: &Isometry3<f64>,
        step: u32,
    ) -> Vec<(u32, u32, Option<f64>)> {
        let mut samples = Vec::new();
        for v in (0..camera.height).step_by(step as usize) {
            for u in (0..camera.width).step_by(step as usize) {
                let ray = camera.intrinsics.ray(f64::from(u), f64::from(v));
                let origin = Point3::from(pose.translation.vector);
                let direction = pose.rotation * ray;
                // The camera-frame ray has z = 1, so the ray parameter is the depth z.
                let hit = mesh.first_hit(&origin, &direction).map(|(t, _)| t);
                samples.push((u, v, hit));
            }
        }
        samples
    }

    #[test]
    fn head_mesh_is_closed_and_oriented_outwards() {
        let mesh = head_mesh(&HeadShape::default()).unwrap();
        let mut edges: HashMap<(u32, u32), i32> = HashMap::new();
        for t in &mesh.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                // A consistently oriented closed surface uses every edge once in each direction.
                *edges.entry((a.min(b), a.max(b))).or_default() += if a < b { 1 } else { -1 };
            }
        }
        assert!(edges.values().all(|&balance| balance == 0));
        for (i, t) in mesh.triangles.iter().enumerate() {
            let centroid = t
                .iter()
                .map(|&v| mesh.vertices[v as usize].coords)
                .sum::<Vector3<f64>>()
                / 3.0;
            assert!(
                mesh.triangle_normal(i).dot(&centroid) > 0.0,
                "triangle {i} faces inwards"
            );
        }
        // The nose tip is the most forward point (−z), 95 mm + 22 mm from the centre.
        let front = mesh
            .vertices
            .iter()
            .map(|v| v.z)
            .fold(f64::INFINITY, f64::min);
        assert!((front + 0.117).abs() < 0.003, "front at {front}");
    }

    #[test]
    fn exact_depth_matches_independent_raycast_to_quantisation() {
        let mesh = head_mesh(&HeadShape::default()).unwrap();
        let camera = depth_camera(None);
        let pose = orbit_pose(25f64.to_radians(), 0.7);
        let render = render_depth(
            &mesh,
            &camera.intrinsics,
            camera.width,
            camera.height,
            &pose,
        );
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let depth = sensor_depth_mm(&render, None, &mut rng);
        let samples = raycast_grid(&mesh, &camera, &pose, 6);
        let mut compared = 0;
        let mut coverage_disagreements = 0;
        for (u, v, hit) in &samples {
            let measured = depth[(*v * camera.width + *u) as usize];
            match (hit, measured) {
                (Some(z), mm) if mm > 0 => {
                    // Quantisation to 1 mm: at most half a millimetre off.
                    assert!(
                        (f64::from(mm) - z * 1000.0).abs() <= 0.5 + 1e-6,
                        "pixel ({u}, {v}): sensor {mm} mm, ray-cast {:.4} mm",
                        z * 1000.0
                    );
                    compared += 1;
                }
                (None, 0) => {}
                _ => coverage_disagreements += 1,
            }
        }
        // A 0.7 m head covers thousands of pixels; the grid samples a few hundred of them.
        assert!(compared > 300, "only {compared} pixels on the head");
        // Renderer and ray-cast may disagree only for rays grazing the silhouette.
        assert!(
            coverage_disagreements * 100 <= compared,
            "{coverage_disagreements} coverage disagreements for {compared} hits"
        );
    }

    #[test]
    fn noisy_depth_follows_the_kinect_noise_model() {
        let mesh = head_mesh(&HeadShape::default()).unwrap();
        let noise = KinectNoise::default();
        let camera = depth_camera(Some(noise.clone()));
        let pose = orbit_pose(-10f64.to_radians(), 0.7);
        let render = render_depth(
            &mesh,
            &camera.intrinsics,
            camera.width,
            camera.height,
            &pose,
        );
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        let depth = sensor_depth_mm(&render, Some(&noise), &mut rng);

        // Against the independent ray-cast: every reading within 5 σ(z, θ) plus quantisation.
        let samples = raycast_grid(&mesh, &camera, &pose, 6);
        let mut checked = 0;
        for (u, v, hit) in samples {
            let slot = (v * camera.width + u) as usize;
            let (Some(z), mm) = (hit, depth[slot]) else {
                continue;
            };
            if mm == 0 {
                continue;
            }
            let incidence = render.cos_incidence[slot].acos();
            let bound_mm = 5.0 * KinectNoise::sigma_m(z, incidence) * 1000.0 + 0.5;
            assert!(
                (f64::from(mm) - z * 1000.0).abs() <= bound_mm,
                "pixel ({u}, {v}): {mm} mm vs {:.2} mm, bound {bound_mm:.2}",
                z * 1000.0
            );
            checked += 1;
        }
        assert!(checked > 300);

        // Over every valid pixel, residuals normalised by σ have unit spread: quantisation
        // adds (1 mm)²/12 to σ² ≈ (1.5 mm)², i.e. about 4 % of variance.
        let normalised: Vec<f64> = (0..depth.len())
            .filter(|&i| depth[i] > 0)
            .map(|i| {
                let z = render.depth_m[i];
                (f64::from(depth[i]) / 1000.0 - z)
                    / KinectNoise::sigma_m(z, render.cos_incidence[i].acos())
            })
            .collect();
        let n = normalised.len() as f64;
        let mean = normalised.iter().sum::<f64>() / n;
        let sd = (normalised.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
        assert!(n > 10_000.0, "{n} valid pixels");
        assert!(mean.abs() < 0.05, "mean normalised residual {mean}");
        assert!((0.95..1.1).contains(&sd), "normalised residual spread {sd}");
    }

    #[test]
    fn holes_appear_on_silhouettes_and_grazing_surfaces() {
        let mesh = head_mesh(&HeadShape::default()).unwrap();
        let noise = KinectNoise::default();
        let camera = depth_camera(Some(noise.clone()));
        let pose = booth_rig_pose(StreamRole::Depth);
        let render = render_depth(
            &mesh,
            &camera.intrinsics,
            camera.width,
            camera.height,
            &pose,
        );
        let depth = sensor_depth_mm(&render, Some(&noise), &mut ChaCha8Rng::seed_from_u64(3));
        let width = camera.width as usize;
        let mut silhouette = 0;
        let mut grazing = 0;
        for y in 1..camera.height as usize - 1 {
            for x in 1..width - 1 {
                let slot = y * width + x;
                if render.depth_m[slot].is_nan() {
                    assert_eq!(depth[slot], 0, "reading without surface at ({x}, {y})");
                    continue;
                }
                let on_edge = [slot - 1, slot + 1, slot - width, slot + width]
                    .iter()
                    .any(|&n| render.depth_m[n].is_nan());
                if on_edge {
                    assert_eq!(depth[slot], 0, "silhouette pixel ({x}, {y}) has a reading");
                    silhouette += 1;
                }
                if render.cos_incidence[slot] < noise.max_incidence_deg.to_radians().cos() {
                    assert_eq!(depth[slot], 0, "grazing pixel ({x}, {y}) has a reading");
                    grazing += 1;
                }
            }
        }
        assert!(
            silhouette > 100 && grazing > 100,
            "{silhouette} silhouette, {grazing} grazing"
        );
    }

    #[test]
    fn ground_truth_pose_follows_the_head_motion() {
        let scene = SyntheticScene {
            mesh: Arc::new(head_mesh(&HeadShape::default()).unwrap()),
            motion: HeadMotion {
                yaw_amplitude_rad: 0.3,
                period_s: 4.0,
            },
            camera: depth_camera(None),
        };
        // At t = 0 the head is at rest: the camera is where the rig puts it.
        let at_rest = scene.camera_pose_at(0.0);
        assert!((at_rest.translation.vector - scene.camera.rig.translation.vector).norm() < 1e-12);
        // A quarter period later the head has turned by +0.3 rad, so relative to the head the
        // camera has turned by −0.3 rad around the vertical axis, still 0.7 m from the centre.
        let turned = scene.camera_pose_at(1.0);
        let expected = orbit_pose(-0.3, 0.7);
        assert!((turned.translation.vector - expected.translation.vector).norm() < 1e-12);
        assert!(turned.rotation.angle_to(&expected.rotation) < 1e-12);
        // The turned head shows its nose off-centre: the nearest pixel moves sideways.
        let render = render_depth(
            &scene.mesh,
            &scene.camera.intrinsics,
            scene.camera.width,
            scene.camera.height,
            &turned,
        );
        let nearest = (0..render.depth_m.len())
            .filter(|&i| !render.depth_m[i].is_nan())
            .min_by(|&a, &b| render.depth_m[a].total_cmp(&render.depth_m[b]))
            .unwrap();
        let column = (nearest % scene.camera.width as usize) as f64;
        // Nose tip ~0.117 m from the head centre, rotated by 0.3 rad, seen from 0.7 m:
        // about 525 · 0.117 · sin 0.3 / (0.7 − 0.117 · cos 0.3) ≈ 30 px off the centre.
        assert!((column - 319.5).abs() > 15.0, "nose tip at column {column}");
    }

    #[test]
    fn realtime_synthetic_source_skips_frames_it_is_too_late_for() {
        let scene = SyntheticScene {
            mesh: Arc::new(
                head_mesh(&HeadShape {
                    rings: 8,
                    segments: 12,
                    ..HeadShape::default()
                })
                .unwrap(),
            ),
            motion: HeadMotion::STILL,
            camera: SyntheticCamera {
                width: 8,
                height: 6,
                fps: 50.0,
                intrinsics: Intrinsics {
                    fx: 7.0,
                    fy: 7.0,
                    cx: 3.5,
                    cy: 2.5,
                },
                ..depth_camera(None)
            },
        };
        let mut source = SyntheticSource::new(scene, 0, Some(100), Pace::Original, 1).unwrap();
        let first = source.next_frame().unwrap().unwrap();
        assert_eq!(first.index, 0);
        // The consumer (or a slow render) holds the source up for 200 ms = 10 frame periods.
        std::thread::sleep(Duration::from_millis(200));
        let next = source.next_frame().unwrap().unwrap();
        assert!(
            next.index >= 10,
            "after 200 ms the source delivered frame {}",
            next.index
        );
        // Its timestamp is that frame's slot on the sensor clock, 20 ms per frame.
        assert_eq!(next.timestamp_ns, next.index as i64 * 20_000_000);
    }

    #[test]
    fn synthetic_source_is_reproducible_and_stamped_at_its_rate() {
        let scene = SyntheticScene {
            mesh: Arc::new(
                head_mesh(&HeadShape {
                    rings: 16,
                    segments: 24,
                    ..HeadShape::default()
                })
                .unwrap(),
            ),
            motion: HeadMotion::STILL,
            camera: SyntheticCamera {
                width: 80,
                height: 60,
                intrinsics: Intrinsics {
                    fx: 66.0,
                    fy: 66.0,
                    cx: 39.5,
                    cy: 29.5,
                },
                ..depth_camera(Some(KinectNoise::default()))
            },
        };
        let frames = |seed| {
            let mut source =
                SyntheticSource::new(scene.clone(), 1_000, Some(3), Pace::AsFastAsPossible, seed)
                    .unwrap();
            std::iter::from_fn(|| source.next_frame().unwrap()).collect::<Vec<_>>()
        };
        let a = frames(5);
        assert_eq!(a.len(), 3);
        assert_eq!(a, frames(5));
        assert_ne!(a[0].data, frames(6)[0].data);
        let times: Vec<i64> = a.iter().map(|f| f.timestamp_ns).collect();
        assert_eq!(times, vec![1_000, 1_000 + 33_333_333, 1_000 + 66_666_667]);
    }
}
