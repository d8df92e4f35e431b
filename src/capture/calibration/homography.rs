//! The homography between the board plane and the image (or normalised image) by the
//! normalised direct linear transform (Hartley & Zisserman, Alg. 4.2): both point sets are
//! centred and scaled to mean distance √2, the 2n×9 system is solved by SVD.

use nalgebra::{DMatrix, Matrix3, Point2};

/// `H` with `x_img ~ H · (X, Y, 1)ᵀ`, or `None` for fewer than 4 points or a degenerate set.
pub fn homography(plane: &[Point2<f64>], image: &[Point2<f64>]) -> Option<Matrix3<f64>> {
    let n = plane.len();
    if n < 4 || image.len() != n {
        return None;
    }
    let tp = normaliser(plane)?;
    let ti = normaliser(image)?;
    let mut a = DMatrix::<f64>::zeros(2 * n, 9);
    for k in 0..n {
        let p = tp * plane[k].to_homogeneous();
        let q = ti * image[k].to_homogeneous();
        let (x, y) = (p.x / p.z, p.y / p.z);
        let (u, v) = (q.x / q.z, q.y / q.z);
        let r1 = [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u];
        let r2 = [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v];
        for c in 0..9 {
            a[(2 * k, c)] = r1[c];
            a[(2 * k + 1, c)] = r2[c];
        }
    }
    // The null vector of A is the eigenvector of AᵀA with the smallest eigenvalue.
    let ata = a.transpose() * &a;
    let eig = ata.symmetric_eigen();
    let (imin, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|x, y| x.1.total_cmp(y.1))?;
    let h = eig.eigenvectors.column(imin);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let hm = ti.try_inverse()? * hn * tp;
    let s = hm[(2, 2)];
    if !s.is_finite() || s.abs() < 1e-15 {
        return Some(hm / hm.norm());
    }
    Some(hm / s)
}

fn normaliser(pts: &[Point2<f64>]) -> Option<Matrix3<f64>> {
    let n = pts.len() as f64;
    let cx = pts.iter().map(|p| p.x).sum::<f64>() / n;
    let cy = pts.iter().map(|p| p.y).sum::<f64>() / n;
    let mean = pts
        .iter()
        .map(|p| ((p.x - cx).powi(2) + (p.y - cy).powi(2)).sqrt())
        .sum::<f64>()
        / n;
    if mean < 1e-12 {
        return None;
    }
    let s = std::f64::consts::SQRT_2 / mean;
    Some(Matrix3::new(
        s,
        0.0,
        -s * cx,
        0.0,
        s,
        -s * cy,
        0.0,
        0.0,
        1.0,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_known_homography() {
        let h = Matrix3::new(1.2, 0.1, 30.0, -0.05, 0.9, 40.0, 1e-4, -2e-4, 1.0);
        let plane: Vec<Point2<f64>> = (0..20)
            .map(|k| Point2::new((k % 5) as f64 * 10.0, (k / 5) as f64 * 10.0))
            .collect();
        let image: Vec<Point2<f64>> = plane
            .iter()
            .map(|p| Point2::from_homogeneous(h * p.to_homogeneous()).unwrap())
            .collect();
        let est = homography(&plane, &image).unwrap();
        assert!((est - h).norm() < 1e-8 * h.norm(), "{est}");
    }
}
