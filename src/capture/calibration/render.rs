//! Rendered views of the chessboard through a known camera with distortion: the ground truth
//! the detector and the solver are tested against (issue 14), and the images OpenCV is run on
//! for the peer comparison (`tests/data/calibration/`).
//!
//! Each pixel is the mean of the board's reflectance over the pixel's area (anti-aliasing by
//! `supersample`² samples where the pixel straddles an edge), seen through the camera's
//! distortion: the undistorted ray of each pixel corner is intersected with the board plane,
//! sub-samples interpolate those rays bilinearly. Optional optical blur (Gaussian), sensor
//! noise (Gaussian, seeded) and an occluding disk follow, then 8-bit quantisation.

use nalgebra::Vector3;
use rand::SeedableRng;

use super::{Board, CameraModel, GreyImage, Pose};

#[derive(Debug, Clone, Copy)]
pub struct RenderOptions {
    pub supersample: usize,
    /// Grey levels of the dark squares, the paper (light squares and margin) and the scene.
    pub dark: f32,
    pub light: f32,
    pub background: f32,
    /// Paper margin around the outer squares, in squares.
    pub margin_squares: f64,
    pub blur_sigma: f64,
    pub noise_sigma: f64,
    pub seed: u64,
    /// An occluding disk (centre x, centre y, radius in pixels) of the background grey.
    pub occluder: Option<(f64, f64, f64)>,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            supersample: 8,
            dark: 35.0,
            light: 215.0,
            background: 110.0,
            margin_squares: 0.8,
            blur_sigma: 0.6,
            noise_sigma: 0.0,
            seed: 1,
            occluder: None,
        }
    }
}

/// The true image positions of the board's inner corners in this view (board order).
pub fn true_corners(
    camera: &CameraModel,
    board: &Board,
    pose: &Pose,
) -> Vec<nalgebra::Point2<f64>> {
    board
        .object_points()
        .iter()
        .map(|o| camera.project(&pose.transform(o)))
        .collect()
}

/// Renders the board at `pose` (board → camera, mm) into a `camera.width × camera.height` image.
pub fn render_board(
    camera: &CameraModel,
    board: &Board,
    pose: &Pose,
    opts: &RenderOptions,
) -> GreyImage {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let r = pose.rotation().into_inner();
    let t = pose.translation();
    let (c1, c2, c3) = (
        r.column(0).into_owned(),
        r.column(1).into_owned(),
        r.column(2).into_owned(),
    );
    let s = board.square_mm;
    let m = opts.margin_squares * s;
    // Reflectance and a region key (square indices; margin; scene) at normalised ray (x, y).
    let shade = |x: f64, y: f64| -> (f32, (i64, i64)) {
        let d = Vector3::new(x, y, 1.0);
        let den = c3.dot(&d);
        if den.abs() < 1e-12 {
            return (opts.background, (i64::MIN, 0));
        }
        let lambda = c3.dot(&t) / den;
        if lambda <= 0.0 {
            return (opts.background, (i64::MIN, 0));
        }
        let q = lambda * d - t;
        let (bx, by) = (c1.dot(&q), c2.dot(&q));
        let inside = |v: f64, n: usize, pad: f64| v >= -s - pad && v <= n as f64 * s + pad;
        if inside(bx, board.cols, 0.0) && inside(by, board.rows, 0.0) {
            let (ix, iy) = ((bx / s).floor() as i64, (by / s).floor() as i64);
            // The square at the outer diagonal of corner 0, (−1, −1), is dark.
            let v = if (ix + iy).rem_euclid(2) == 0 {
                opts.dark
            } else {
                opts.light
            };
            (v, (ix, iy))
        } else if inside(bx, board.cols, m) && inside(by, board.rows, m) {
            (opts.light, (i64::MIN, 1))
        } else {
            (opts.background, (i64::MIN, 0))
        }
    };
    let gw = w + 1;
    let rays: Vec<(f64, f64)> = (0..(h + 1) * gw)
        .map(|k| camera.normalise((k % gw) as f64 - 0.5, (k / gw) as f64 - 0.5))
        .collect();
    let ss = opts.supersample.max(1);
    let mut img = GreyImage::new(w, h, 0.0);
    for y in 0..h {
        for x in 0..w {
            let q = [
                rays[y * gw + x],
                rays[y * gw + x + 1],
                rays[(y + 1) * gw + x],
                rays[(y + 1) * gw + x + 1],
            ];
            let shades: Vec<(f32, (i64, i64))> = q.iter().map(|&(a, b)| shade(a, b)).collect();
            let uniform = shades.iter().all(|sh| sh.1 == shades[0].1);
            img.data[y * w + x] = if uniform {
                shades[0].0
            } else {
                let mut acc = 0.0f64;
                for sy in 0..ss {
                    let fy = (sy as f64 + 0.5) / ss as f64;
                    for sx in 0..ss {
                        let fx = (sx as f64 + 0.5) / ss as f64;
                        let lerp = |i: usize| {
                            let top = (1.0 - fx) * [q[0].0, q[0].1][i] + fx * [q[1].0, q[1].1][i];
                            let bot = (1.0 - fx) * [q[2].0, q[2].1][i] + fx * [q[3].0, q[3].1][i];
                            (1.0 - fy) * top + fy * bot
                        };
                        acc += f64::from(shade(lerp(0), lerp(1)).0);
                    }
                }
                (acc / (ss * ss) as f64) as f32
            };
        }
    }
    let mut img = img.gaussian_blur(opts.blur_sigma);
    if let Some((ox, oy, rad)) = opts.occluder {
        for y in 0..h {
            for x in 0..w {
                if (x as f64 - ox).powi(2) + (y as f64 - oy).powi(2) <= rad * rad {
                    img.data[y * w + x] = opts.background;
                }
            }
        }
    }
    if opts.noise_sigma > 0.0 {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(opts.seed);
        for v in img.data.iter_mut() {
            // Box–Muller.
            let u1: f64 = rand::Rng::random_range(&mut rng, f64::EPSILON..1.0);
            let u2: f64 = rand::Rng::random_range(&mut rng, 0.0..1.0);
            let n = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
            *v += (n * opts.noise_sigma) as f32;
        }
    }
    for v in img.data.iter_mut() {
        *v = v.round().clamp(0.0, 255.0);
    }
    img
}
