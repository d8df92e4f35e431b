//! Zhang's closed-form initialisation (Z. Zhang, "A flexible new technique for camera
//! calibration", PAMI 2000, §3.1): each board homography H = λ K [r1 r2 t] gives two linear
//! constraints on B = K⁻ᵀK⁻¹ (h1ᵀBh2 = 0, h1ᵀBh1 = h2ᵀBh2, eqs. 3–4, stacked as V b = 0,
//! eq. 9); K follows from B (Appendix B) and each view's pose from K⁻¹H (§3.1, eq. 10), its
//! rotation projected on SO(3) (Appendix C). Pixel coordinates are first scaled to about
//! [−1, 1] so that V is well conditioned; the zero-skew constraint is added as a row of V.

use nalgebra::{DMatrix, Matrix3, Rotation3, Vector3};

use super::Pose;

/// Closed-form (fx, fy, cx, cy) from ≥ 2 homographies, or `None` when B is not positive
/// definite (too few or parallel views, or noise overwhelming the constraints).
pub fn intrinsics_from_homographies(
    hs: &[Matrix3<f64>],
    width: u32,
    height: u32,
) -> Option<[f64; 4]> {
    if hs.len() < 2 {
        return None;
    }
    let s = f64::from(width.max(height)) / 2.0;
    let (ox, oy) = (f64::from(width) / 2.0, f64::from(height) / 2.0);
    let t = Matrix3::new(1.0 / s, 0.0, -ox / s, 0.0, 1.0 / s, -oy / s, 0.0, 0.0, 1.0);
    let mut v = DMatrix::<f64>::zeros(2 * hs.len() + 1, 6);
    for (k, h) in hs.iter().enumerate() {
        let h = t * h;
        let vij = |i: usize, j: usize| {
            [
                h[(0, i)] * h[(0, j)],
                h[(0, i)] * h[(1, j)] + h[(1, i)] * h[(0, j)],
                h[(1, i)] * h[(1, j)],
                h[(2, i)] * h[(0, j)] + h[(0, i)] * h[(2, j)],
                h[(2, i)] * h[(1, j)] + h[(1, i)] * h[(2, j)],
                h[(2, i)] * h[(2, j)],
            ]
        };
        let v12 = vij(0, 1);
        let v11 = vij(0, 0);
        let v22 = vij(1, 1);
        for c in 0..6 {
            v[(2 * k, c)] = v12[c];
            v[(2 * k + 1, c)] = v11[c] - v22[c];
        }
    }
    // Zero skew: B12 = 0.
    v[(2 * hs.len(), 1)] = 1.0;
    let vtv = v.transpose() * &v;
    let eig = vtv.symmetric_eigen();
    let (imin, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let mut b: Vec<f64> = eig.eigenvectors.column(imin).iter().copied().collect();
    if b[0] < 0.0 {
        b.iter_mut().for_each(|x| *x = -*x);
    }
    let (b11, b12, b22, b13, b23, b33) = (b[0], b[1], b[2], b[3], b[4], b[5]);
    let den = b11 * b22 - b12 * b12;
    if den <= 0.0 || b11 <= 0.0 {
        return None;
    }
    let v0 = (b12 * b13 - b11 * b23) / den;
    let lambda = b33 - (b13 * b13 + v0 * (b12 * b13 - b11 * b23)) / b11;
    let alpha2 = lambda / b11;
    let beta2 = lambda * b11 / den;
    if !(alpha2 > 0.0 && beta2 > 0.0) {
        return None;
    }
    let alpha = alpha2.sqrt();
    let beta = beta2.sqrt();
    let gamma = -b12 * alpha2 * beta / lambda;
    let u0 = gamma * v0 / beta - b13 * alpha2 / lambda;
    // Back from the scaled coordinates: K = T⁻¹ K'.
    let k = [alpha * s, beta * s, u0 * s + ox, v0 * s + oy];
    k.iter().all(|x| x.is_finite()).then_some(k)
}

/// The board's pose from a homography in normalised coordinates (K⁻¹H): r1, r2, t up to the
/// scale fixed by ‖r1‖ + ‖r2‖, the board in front of the camera, R the nearest rotation.
pub fn pose_from_normalised_homography(g: &Matrix3<f64>) -> Option<Pose> {
    let h1 = g.column(0).into_owned();
    let h2 = g.column(1).into_owned();
    let h3 = g.column(2).into_owned();
    let scale = 2.0 / (h1.norm() + h2.norm());
    if !scale.is_finite() {
        return None;
    }
    let sign = if h3.z * scale < 0.0 { -1.0 } else { 1.0 };
    let l = scale * sign;
    let r1 = h1 * l;
    let r2 = h2 * l;
    let r3 = r1.cross(&r2);
    let q = Matrix3::from_columns(&[r1, r2, r3]);
    let svd = q.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut r = u * vt;
    if r.determinant() < 0.0 {
        let mut u2 = u;
        u2.column_mut(2).neg_mut();
        r = u2 * vt;
    }
    let t: Vector3<f64> = h3 * l;
    Some(Pose::from_rotation(
        &Rotation3::from_matrix_unchecked(r),
        &t,
    ))
}
