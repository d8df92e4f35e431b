//! Perturbed copies of one landmarked face image, for landmark-training benchmarks where no
//! public face corpus can be downloaded: each copy is the face under a random similarity
//! (rotation, scale, translation, mirror with the scheme's left/right part map), a smooth random
//! nonrigid deformation (Gaussian radial displacements: faces differ in shape, not only in
//! pose), a grey-level gain and offset and sensor noise. The landmarks follow the same forward
//! map, so they stay exact; the box follows the source box with detector-like jitter.
//!
//! Every copy shows one person: models trained on such a set measure the trainer, not how well
//! it generalises across people.

use image::GrayImage;
use rand::Rng;

use super::detect::DlibRect;

/// Ranges of the random perturbations.
#[derive(Debug, Clone, PartialEq)]
pub struct AugmentParams {
    pub width: u32,
    pub height: u32,
    pub max_rotation_deg: f64,
    pub scale: (f64, f64),
    /// Largest shift of the face centre from the image centre, pixels.
    pub max_shift_px: f64,
    /// Number of radial displacements and their largest amplitude and width, source pixels.
    pub bumps: usize,
    pub bump_amplitude_px: f64,
    pub bump_sigma_px: f64,
    pub gain: (f64, f64),
    pub max_offset: f64,
    pub noise_sigma: f64,
    /// Box jitter (shift and size), fraction of the box size.
    pub box_jitter: f64,
}

impl Default for AugmentParams {
    fn default() -> Self {
        Self {
            width: 192,
            height: 192,
            max_rotation_deg: 20.0,
            scale: (0.8, 1.1),
            max_shift_px: 12.0,
            bumps: 4,
            bump_amplitude_px: 5.0,
            bump_sigma_px: 25.0,
            gain: (0.6, 1.3),
            max_offset: 25.0,
            noise_sigma: 4.0,
            box_jitter: 0.04,
        }
    }
}

/// One perturbed copy.
#[derive(Debug, Clone)]
pub struct AugmentedFace {
    pub image: GrayImage,
    pub parts: Vec<[f64; 2]>,
    pub rect: DlibRect,
    pub mirrored: bool,
}

/// A perturbed copy of `source` with landmarks `parts` in box `rect`; `mirror_of[i]` is the
/// part that `i` becomes in the mirror image (`None`: never mirror).
pub fn augment(
    source: &GrayImage,
    parts: &[[f64; 2]],
    rect: DlibRect,
    mirror_of: Option<&[usize]>,
    params: &AugmentParams,
    rng: &mut impl Rng,
) -> AugmentedFace {
    let c = [
        (rect.left + rect.right) as f64 / 2.0,
        (rect.top + rect.bottom) as f64 / 2.0,
    ];
    let size = (rect.right - rect.left) as f64;
    let theta = rng
        .random_range(-params.max_rotation_deg..=params.max_rotation_deg)
        .to_radians();
    let s = rng.random_range(params.scale.0..=params.scale.1);
    let mirrored = mirror_of.is_some_and(|m| m.len() == parts.len()) && rng.random::<bool>();
    let q0 = [
        f64::from(params.width) / 2.0
            + rng.random_range(-params.max_shift_px..=params.max_shift_px),
        f64::from(params.height) / 2.0
            + rng.random_range(-params.max_shift_px..=params.max_shift_px),
    ];
    let (sin, cos) = theta.sin_cos();
    let sign = if mirrored { -1.0 } else { 1.0 };
    // A(u) = s·R(θ)·M·(u − c) + q0 and its inverse.
    let forward = |u: [f64; 2]| {
        let (x, y) = (sign * (u[0] - c[0]), u[1] - c[1]);
        [
            s * (cos * x - sin * y) + q0[0],
            s * (sin * x + cos * y) + q0[1],
        ]
    };
    let inverse = |q: [f64; 2]| {
        let (x, y) = ((q[0] - q0[0]) / s, (q[1] - q0[1]) / s);
        let (rx, ry) = (cos * x + sin * y, -sin * x + cos * y);
        [sign * rx + c[0], ry + c[1]]
    };
    let bumps: Vec<([f64; 2], [f64; 2])> = (0..params.bumps)
        .map(|_| {
            let centre = parts[rng.random_range(0..parts.len())];
            let a = params.bump_amplitude_px;
            (centre, [rng.random_range(-a..=a), rng.random_range(-a..=a)])
        })
        .collect();
    let two_sigma2 = 2.0 * params.bump_sigma_px * params.bump_sigma_px;
    let displacement = |v: [f64; 2]| {
        let mut d = [0.0, 0.0];
        for (centre, a) in &bumps {
            let w = (-((v[0] - centre[0]).powi(2) + (v[1] - centre[1]).powi(2)) / two_sigma2).exp();
            d[0] += a[0] * w;
            d[1] += a[1] * w;
        }
        d
    };
    // Source point v appears at A(v + d(v)).
    let warp = |v: [f64; 2]| {
        let d = displacement(v);
        forward([v[0] + d[0], v[1] + d[1]])
    };
    let gain = rng.random_range(params.gain.0..=params.gain.1);
    let offset = rng.random_range(-params.max_offset..=params.max_offset);
    let mut image = GrayImage::new(params.width, params.height);
    for (x, y, pixel) in image.enumerate_pixels_mut() {
        let u = inverse([f64::from(x), f64::from(y)]);
        // v + d(v) = u, solved by fixed-point iteration (|∇d| ≤ a/σ·e^{-1/2} < 1).
        let mut v = u;
        for _ in 0..4 {
            let d = displacement(v);
            v = [u[0] - d[0], u[1] - d[1]];
        }
        let noise = params.noise_sigma * gaussian(rng);
        let value = gain * bilinear(source, v) + offset + noise;
        pixel.0[0] = value.round().clamp(0.0, 255.0) as u8;
    }
    let out_parts: Vec<[f64; 2]> = (0..parts.len())
        .map(|i| {
            let from = match (mirrored, mirror_of) {
                (true, Some(m)) => m[i],
                _ => i,
            };
            warp(parts[from])
        })
        .collect();
    let centre = warp(c);
    let j = params.box_jitter;
    let side = s * size * (1.0 + rng.random_range(-j..=j));
    let cx = centre[0] + rng.random_range(-j..=j) * side;
    let cy = centre[1] + rng.random_range(-j..=j) * side;
    let left = (cx - side / 2.0).round() as i64;
    let top = (cy - side / 2.0).round() as i64;
    let side = side.round().max(1.0) as i64;
    AugmentedFace {
        image,
        parts: out_parts,
        rect: DlibRect {
            left,
            top,
            right: left + side,
            bottom: top + side,
        },
        mirrored,
    }
}

/// Standard normal deviate (Box–Muller).
fn gaussian(rng: &mut impl Rng) -> f64 {
    let u1 = rng.random::<f64>().max(f64::MIN_POSITIVE);
    let u2 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Bilinear grey level at `p`, edge pixels extended outside the image.
fn bilinear(image: &GrayImage, p: [f64; 2]) -> f64 {
    let (w, h) = (image.width() as i64, image.height() as i64);
    let x = p[0].clamp(0.0, (w - 1) as f64);
    let y = p[1].clamp(0.0, (h - 1) as f64);
    let (x0, y0) = (x.floor() as i64, y.floor() as i64);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f64, y - y0 as f64);
    let at = |xx: i64, yy: i64| f64::from(image.get_pixel(xx as u32, yy as u32).0[0]);
    let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
    let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
    top * (1.0 - fy) + bottom * fy
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// A bright dot at each landmark of the source must land under the warped landmark.
    #[test]
    fn landmarks_follow_the_warp() {
        let mut source = GrayImage::from_pixel(200, 200, image::Luma([0]));
        let parts = [[80.0, 90.0], [120.0, 90.0], [100.0, 130.0]];
        for p in parts {
            for dy in -1..=1i64 {
                for dx in -1..=1i64 {
                    source.put_pixel(
                        (p[0] as i64 + dx) as u32,
                        (p[1] as i64 + dy) as u32,
                        image::Luma([255]),
                    );
                }
            }
        }
        let rect = DlibRect {
            left: 60,
            top: 60,
            right: 140,
            bottom: 140,
        };
        let params = AugmentParams {
            noise_sigma: 0.0,
            gain: (1.0, 1.0),
            max_offset: 0.0,
            ..AugmentParams::default()
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..5 {
            let out = augment(
                &source,
                &parts,
                rect,
                Some(&[1usize, 0, 2][..]),
                &params,
                &mut rng,
            );
            for p in &out.parts {
                let v = bilinear(&out.image, *p);
                assert!(v > 100.0, "dot not under landmark {p:?}: {v}");
            }
        }
    }
}
