//! Sub-pixel corner refinement by gradient orthogonality, the method of OpenCV's
//! `cornerSubPix`: at the true corner q, every image gradient g(p) in a window around it is
//! orthogonal to p − q (it is zero inside a flat square and perpendicular to the edge on an
//! edge through q), so q solves Σ w g gᵀ (p − q) = 0 — a 2×2 linear system, iterated with the
//! window resampled (bilinear, border replicated) around each new estimate. The window weights
//! are OpenCV's: exp(−(x/w)²) · exp(−(y/w)²) for offsets x, y ∈ [−w, w].

use nalgebra::Point2;

use super::GreyImage;

/// Window half-size and stopping rule (OpenCV's `winSize` and `TermCriteria`).
#[derive(Debug, Clone, Copy)]
pub struct SubpixOptions {
    /// Half-size w of the (2w+1)² window.
    pub half_window: usize,
    pub max_iterations: usize,
    /// Stop when the estimate moves less than this (pixels).
    pub epsilon: f64,
}

impl Default for SubpixOptions {
    fn default() -> Self {
        SubpixOptions {
            half_window: 5,
            max_iterations: 30,
            epsilon: 1e-3,
        }
    }
}

/// Refines each corner in place. A corner whose estimate leaves the window around its start
/// keeps its start (poor convergence), as in OpenCV.
pub fn corner_subpix(img: &GreyImage, corners: &mut [Point2<f64>], opts: &SubpixOptions) {
    let w = opts.half_window.max(1) as isize;
    let side = (2 * w + 1) as usize;
    let mask: Vec<f64> = (0..side * side)
        .map(|k| {
            let i = (k / side) as f64 - w as f64;
            let j = (k % side) as f64 - w as f64;
            let y = i / w as f64;
            let x = j / w as f64;
            (-y * y).exp() * (-x * x).exp()
        })
        .collect();
    let buf_side = side + 2;
    let mut buf = vec![0.0f64; buf_side * buf_side];
    let eps2 = opts.epsilon * opts.epsilon;
    for corner in corners.iter_mut() {
        let start = *corner;
        let mut c = start;
        for _ in 0..opts.max_iterations.max(1) {
            // The (2w+3)² patch centred on c: patch index (a, b) is image (c.x − w − 1 + b, …).
            for a in 0..buf_side {
                for b in 0..buf_side {
                    buf[a * buf_side + b] = img.bilinear(
                        c.x + b as f64 - (w + 1) as f64,
                        c.y + a as f64 - (w + 1) as f64,
                    );
                }
            }
            let (mut ga, mut gb, mut gc, mut bb1, mut bb2) = (0.0, 0.0, 0.0, 0.0, 0.0);
            for i in 0..side {
                let py = i as f64 - w as f64;
                for j in 0..side {
                    let m = mask[i * side + j];
                    let at = |di: isize, dj: isize| {
                        buf[((i as isize + 1 + di) as usize) * buf_side
                            + (j as isize + 1 + dj) as usize]
                    };
                    let tgx = at(0, 1) - at(0, -1);
                    let tgy = at(1, 0) - at(-1, 0);
                    let gxx = tgx * tgx * m;
                    let gxy = tgx * tgy * m;
                    let gyy = tgy * tgy * m;
                    let px = j as f64 - w as f64;
                    ga += gxx;
                    gb += gxy;
                    gc += gyy;
                    bb1 += gxx * px + gxy * py;
                    bb2 += gxy * px + gyy * py;
                }
            }
            let det = ga * gc - gb * gb;
            if det.abs() <= f64::EPSILON * f64::EPSILON {
                break;
            }
            let s = 1.0 / det;
            let next = Point2::new(
                c.x + gc * s * bb1 - gb * s * bb2,
                c.y - gb * s * bb1 + ga * s * bb2,
            );
            let moved = (next - c).norm_squared();
            c = next;
            if c.x < 0.0 || c.y < 0.0 || c.x >= img.width as f64 || c.y >= img.height as f64 {
                break;
            }
            if moved <= eps2 {
                break;
            }
        }
        if (c.x - start.x).abs() > w as f64 || (c.y - start.y).abs() > w as f64 {
            c = start;
        }
        *corner = c;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An anti-aliased X-junction at a known sub-pixel position (checked by supersampling).
    fn x_junction(cx: f64, cy: f64, angle: f64) -> GreyImage {
        let mut img = GreyImage::new(41, 41, 0.0);
        let (s, c) = angle.sin_cos();
        for y in 0..41 {
            for x in 0..41 {
                let mut acc = 0.0;
                for k in 0..64 {
                    let sx = x as f64 - 0.5 + ((k % 8) as f64 + 0.5) / 8.0 - cx;
                    let sy = y as f64 - 0.5 + ((k / 8) as f64 + 0.5) / 8.0 - cy;
                    let u = c * sx + s * sy;
                    let v = -s * sx + c * sy;
                    acc += if (u > 0.0) == (v > 0.0) { 220.0 } else { 30.0 };
                }
                img.data[y * 41 + x] = (acc / 64.0) as f32;
            }
        }
        img
    }

    #[test]
    fn refines_an_x_junction_to_its_true_position() {
        for &(cx, cy, a) in &[(20.3, 19.7, 0.0), (20.62, 20.15, 0.5), (19.1, 20.9, 1.1)] {
            let img = x_junction(cx, cy, a);
            let mut pts = [Point2::new(cx.round() + 1.0, cy.round() - 1.0)];
            corner_subpix(&img, &mut pts, &SubpixOptions::default());
            let err = (pts[0] - Point2::new(cx, cy)).norm();
            // Unblurred, box-filtered step edges bias the estimate by a few hundredths of a
            // pixel; 0.05 px is the corner goal.
            assert!(
                err < 0.05,
                "corner ({cx}, {cy}) found at {:?}, error {err}",
                pts[0]
            );
        }
    }
}
