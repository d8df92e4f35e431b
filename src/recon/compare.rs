//! Comparing two scans: rigid alignment and the signed distance from every vertex of one to
//! the surface of the other, summarised as a reviewer reads it (mean, RMS, 95th percentile,
//! Hausdorff).
//!
//! - Alignment from corresponding points: Umeyama, "Least-squares estimation of
//!   transformation parameters between two point patterns", IEEE PAMI 1991 (eqs. 40–42; the
//!   scale of eq. 42 optional).
//! - Refinement: point-to-plane ICP (Chen and Medioni 1992; the linearised least squares of
//!   Low, "Linear least-squares optimization for point-to-plane ICP", TR04-004, 2004), pairs
//!   from the BVH's closest points, rejecting pairs beyond 3 × their median distance (the
//!   scans of one face overlap only partly).
//! - Sign: the angle-weighted pseudo-normal of the closest feature (face, edge or vertex) of
//!   the other surface, Bærentzen and Aanæs, "Signed distance computation using the angle
//!   weighted pseudonormal", IEEE TVCG 2005: positive outside (in front of the surface's
//!   outward side), negative behind it; unlike a ray-parity test it needs no closed surface,
//!   which a face scan never is.

use std::collections::HashMap;

use glam::{DMat3, DVec3};
use nalgebra::{Matrix3, Matrix6, Vector6};
use thiserror::Error;

use super::bvh::Bvh;
use super::mesh::Mesh;

#[derive(Debug, Error, PartialEq)]
pub enum CompareError {
    #[error("the {which} mesh has no triangles")]
    NoTriangles { which: &'static str },
    #[error("alignment needs at least 3 corresponding points, got {0}")]
    TooFewPoints(usize),
    #[error("the corresponding point sets differ in size ({0} and {1})")]
    PointCountMismatch(usize, usize),
    #[error("the corresponding points are collinear or coincident: no unique rotation")]
    Degenerate,
}

/// x ↦ scale · rotation · x + translation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    pub rotation: DMat3,
    pub translation: DVec3,
    pub scale: f64,
}

impl Similarity {
    pub const IDENTITY: Similarity = Similarity {
        rotation: DMat3::IDENTITY,
        translation: DVec3::ZERO,
        scale: 1.0,
    };

    pub fn apply(&self, p: DVec3) -> DVec3 {
        self.rotation * p * self.scale + self.translation
    }

    /// `self` after `first`.
    pub fn then(&self, first: &Similarity) -> Similarity {
        Similarity {
            rotation: self.rotation * first.rotation,
            translation: self.apply(first.translation),
            scale: self.scale * first.scale,
        }
    }

    /// The mesh moved by the transform.
    pub fn transform(&self, mesh: &Mesh) -> Mesh {
        Mesh {
            positions: mesh
                .positions
                .iter()
                .map(|p| self.apply(DVec3::from_array(*p)).to_array())
                .collect(),
            ..mesh.clone()
        }
    }
}

fn to_na(m: DMat3) -> Matrix3<f64> {
    Matrix3::from_fn(|r, c| m.col(c)[r])
}

fn from_na(m: &Matrix3<f64>) -> DMat3 {
    DMat3::from_cols_array(&[
        m[(0, 0)],
        m[(1, 0)],
        m[(2, 0)],
        m[(0, 1)],
        m[(1, 1)],
        m[(2, 1)],
        m[(0, 2)],
        m[(1, 2)],
        m[(2, 2)],
    ])
}

/// The similarity (rigid when `with_scale` is false) minimising Σ‖target − T(source)‖²,
/// Umeyama 1991.
pub fn umeyama(
    source: &[DVec3],
    target: &[DVec3],
    with_scale: bool,
) -> Result<Similarity, CompareError> {
    if source.len() != target.len() {
        return Err(CompareError::PointCountMismatch(source.len(), target.len()));
    }
    let n = source.len();
    if n < 3 {
        return Err(CompareError::TooFewPoints(n));
    }
    let mean = |points: &[DVec3]| points.iter().copied().sum::<DVec3>() / n as f64;
    let (mu_x, mu_y) = (mean(source), mean(target));
    let mut covariance = DMat3::ZERO;
    let mut variance_x = 0.0;
    for (x, y) in source.iter().zip(target) {
        let (dx, dy) = (*x - mu_x, *y - mu_y);
        // Σ_xy = 1/n Σ (y − μ_y)(x − μ_x)ᵀ (eq. 38).
        covariance += DMat3::from_cols(dy * dx.x, dy * dx.y, dy * dx.z);
        variance_x += dx.length_squared();
    }
    covariance *= 1.0 / n as f64;
    variance_x /= n as f64;
    let svd = to_na(covariance).svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(CompareError::Degenerate);
    };
    let d = svd.singular_values;
    // Rank ≤ 1: the rotation about the points' line is undetermined.
    if d[1] <= 1e-12 * d[0].max(1e-300) {
        return Err(CompareError::Degenerate);
    }
    let mut s = Matrix3::identity();
    if (u.determinant() * v_t.determinant()) < 0.0 {
        s[(2, 2)] = -1.0;
    }
    let rotation = from_na(&(u * s * v_t));
    let scale = if with_scale {
        (d[0] * s[(0, 0)] + d[1] * s[(1, 1)] + d[2] * s[(2, 2)]) / variance_x
    } else {
        1.0
    };
    let translation = mu_y - rotation * mu_x * scale;
    Ok(Similarity {
        rotation,
        translation,
        scale,
    })
}

/// The surface of a mesh prepared for signed distance queries.
pub struct Surface<'m> {
    mesh: &'m Mesh,
    bvh: Bvh,
    face_normals: Vec<DVec3>,
    /// Angle-weighted vertex pseudo-normals.
    vertex_normals: Vec<DVec3>,
    /// Sum of the adjacent unit face normals of each edge (smaller vertex first).
    edge_normals: HashMap<(u32, u32), DVec3>,
}

/// A signed distance and where it was measured to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignedDistance {
    pub distance: f64,
    pub closest: DVec3,
    pub triangle: u32,
}

impl<'m> Surface<'m> {
    pub fn new(mesh: &'m Mesh) -> Result<Surface<'m>, CompareError> {
        if mesh.triangles.is_empty() {
            return Err(CompareError::NoTriangles { which: "reference" });
        }
        let bvh = Bvh::build(mesh);
        let mut face_normals = Vec::with_capacity(mesh.triangles.len());
        let mut vertex_normals = vec![DVec3::ZERO; mesh.positions.len()];
        let mut edge_normals: HashMap<(u32, u32), DVec3> =
            HashMap::with_capacity(mesh.triangles.len() * 3 / 2);
        for triangle in &mesh.triangles {
            let p = triangle.map(|v| DVec3::from_array(mesh.positions[v as usize]));
            let n = (p[1] - p[0]).cross(p[2] - p[0]).normalize_or_zero();
            face_normals.push(n);
            for corner in 0..3 {
                let (a, b, c) = (p[corner], p[(corner + 1) % 3], p[(corner + 2) % 3]);
                let angle = (b - a).angle_between(c - a);
                if angle.is_finite() {
                    vertex_normals[triangle[corner] as usize] += n * angle;
                }
                let (i, j) = (triangle[corner], triangle[(corner + 1) % 3]);
                *edge_normals
                    .entry((i.min(j), i.max(j)))
                    .or_insert(DVec3::ZERO) += n;
            }
        }
        Ok(Surface {
            mesh,
            bvh,
            face_normals,
            vertex_normals,
            edge_normals,
        })
    }

    /// The signed distance from `p` to the surface (positive on the outward side).
    pub fn signed_distance(&self, p: DVec3) -> SignedDistance {
        let Some(closest) = self.bvh.closest_point(self.mesh, p.to_array()) else {
            return SignedDistance {
                distance: f64::NAN,
                closest: p,
                triangle: 0,
            };
        };
        let triangle = self.mesh.triangles[closest.triangle as usize];
        let weights = closest.barycentric;
        let zero: Vec<usize> = (0..3).filter(|&i| weights[i] == 0.0).collect();
        let normal = match zero.as_slice() {
            // On a vertex: the corner whose weight is 1.
            [_, _] | [_, _, _] => {
                let corner = (0..3).find(|i| !zero.contains(i)).unwrap_or(0);
                self.vertex_normals[triangle[corner] as usize]
            }
            // On the edge opposite the zero-weight corner.
            [opposite] => {
                let (i, j) = (triangle[(opposite + 1) % 3], triangle[(opposite + 2) % 3]);
                self.edge_normals
                    .get(&(i.min(j), i.max(j)))
                    .copied()
                    .unwrap_or(self.face_normals[closest.triangle as usize])
            }
            _ => self.face_normals[closest.triangle as usize],
        };
        let closest_point = DVec3::from_array(closest.point);
        let sign = if (p - closest_point).dot(normal) < 0.0 {
            -1.0
        } else {
            1.0
        };
        SignedDistance {
            distance: sign * closest.distance,
            closest: closest_point,
            triangle: closest.triangle,
        }
    }

    /// The signed distance of every vertex of `mesh` to this surface, on all cores.
    pub fn signed_distances(&self, mesh: &Mesh) -> Vec<f64> {
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let chunk = mesh.positions.len().div_ceil(threads).max(1);
        let mut out = vec![0.0; mesh.positions.len()];
        std::thread::scope(|scope| {
            for (positions, out) in mesh.positions.chunks(chunk).zip(out.chunks_mut(chunk)) {
                scope.spawn(move || {
                    for (p, d) in positions.iter().zip(out.iter_mut()) {
                        *d = self.signed_distance(DVec3::from_array(*p)).distance;
                    }
                });
            }
        });
        out
    }

    fn triangle_normal(&self, triangle: u32) -> DVec3 {
        self.face_normals[triangle as usize]
    }
}

/// Summary statistics of a distance map, millimetres.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct DistanceStats {
    pub count: usize,
    /// Mean signed distance (a systematic offset between the scans).
    pub mean: f64,
    pub mean_absolute: f64,
    pub rms: f64,
    /// 95th percentile of the absolute distances.
    pub p95: f64,
    /// Largest absolute distance (the one-sided Hausdorff distance).
    pub max: f64,
}

impl DistanceStats {
    pub fn of(distances: &[f64]) -> DistanceStats {
        let finite: Vec<f64> = distances
            .iter()
            .copied()
            .filter(|d| d.is_finite())
            .collect();
        let n = finite.len().max(1) as f64;
        let mut absolute: Vec<f64> = finite.iter().map(|d| d.abs()).collect();
        absolute.sort_by(f64::total_cmp);
        DistanceStats {
            count: finite.len(),
            mean: finite.iter().sum::<f64>() / n,
            mean_absolute: absolute.iter().sum::<f64>() / n,
            rms: (finite.iter().map(|d| d * d).sum::<f64>() / n).sqrt(),
            p95: percentile(&absolute, 0.95),
            max: absolute.last().copied().unwrap_or(0.0),
        }
    }
}

/// Linear interpolation between closest ranks of sorted `values` (NumPy's default).
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let position = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let low = position.floor() as usize;
    let high = position.ceil() as usize;
    sorted[low] + (sorted[high] - sorted[low]) * (position - low as f64)
}

/// The outcome of ICP.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpResult {
    pub transform: Similarity,
    pub iterations: usize,
    /// RMS point-to-plane residual of the kept pairs at the end, millimetres.
    pub residual: f64,
}

/// Point-to-plane ICP moving `source` onto `target`, starting from `initial`.
pub fn icp_point_to_plane(
    source: &Mesh,
    target: &Surface<'_>,
    initial: Similarity,
    max_iterations: usize,
) -> IcpResult {
    // At most ~5000 source vertices per iteration, evenly strided.
    let mut referenced = vec![false; source.positions.len()];
    for &v in source.triangles.iter().flatten() {
        referenced[v as usize] = true;
    }
    let used: Vec<DVec3> = source
        .positions
        .iter()
        .zip(&referenced)
        .filter(|(_, &r)| r)
        .map(|(p, _)| DVec3::from_array(*p))
        .collect();
    let stride = (used.len() / 5000).max(1);
    let samples: Vec<DVec3> = used.into_iter().step_by(stride).collect();
    let mut transform = initial;
    let mut residual = f64::NAN;
    let mut iterations = 0;
    for _ in 0..max_iterations {
        iterations += 1;
        let pairs: Vec<(DVec3, DVec3, DVec3, f64)> = samples
            .iter()
            .map(|&s| {
                let p = transform.apply(s);
                let hit = target.signed_distance(p);
                (
                    p,
                    hit.closest,
                    target.triangle_normal(hit.triangle),
                    hit.distance.abs(),
                )
            })
            .collect();
        let mut distances: Vec<f64> = pairs.iter().map(|pair| pair.3).collect();
        distances.sort_by(f64::total_cmp);
        let cutoff = 3.0 * percentile(&distances, 0.5).max(1e-9);
        // Low 2004: minimise Σ ((R p + t − q) · n)² with R ≈ I + [ω]×: rows [p × n, n].
        let mut ata = Matrix6::<f64>::zeros();
        let mut atb = Vector6::<f64>::zeros();
        let mut kept = 0usize;
        let mut sum_squares = 0.0;
        for &(p, q, n, d) in &pairs {
            if d > cutoff || n == DVec3::ZERO {
                continue;
            }
            let c = p.cross(n);
            let row = Vector6::new(c.x, c.y, c.z, n.x, n.y, n.z);
            let b = (q - p).dot(n);
            ata += row * row.transpose();
            atb += row * b;
            sum_squares += b * b;
            kept += 1;
        }
        residual = (sum_squares / kept.max(1) as f64).sqrt();
        let Some(x) = ata.cholesky().map(|c| c.solve(&atb)) else {
            break;
        };
        let omega = DVec3::new(x[0], x[1], x[2]);
        let step = Similarity {
            rotation: if omega.length() > 0.0 {
                DMat3::from_axis_angle(omega.normalize(), omega.length())
            } else {
                DMat3::IDENTITY
            },
            translation: DVec3::new(x[3], x[4], x[5]),
            scale: 1.0,
        };
        transform = step.then(&transform);
        if omega.length() < 1e-7 && step.translation.length() < 1e-6 {
            break;
        }
    }
    IcpResult {
        transform,
        iterations,
        residual,
    }
}

/// A diverging blue–white–red colour map over [−range, range] (blue behind the reference
/// surface, red in front), as the reviewer's heat map and colour bar draw it.
pub fn diverging_color(distance: f64, range: f64) -> [u8; 3] {
    let t = if range > 0.0 && distance.is_finite() {
        (distance / range).clamp(-1.0, 1.0)
    } else {
        0.0
    };
    let white = [247.0, 247.0, 247.0];
    let end = if t < 0.0 {
        [33.0, 102.0, 172.0]
    } else {
        [178.0, 24.0, 43.0]
    };
    let s = t.abs();
    [0, 1, 2].map(|i| (white[i] + (end[i] - white[i]) * s).round() as u8)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recon::shapes::uv_sphere;

    fn rotation() -> DMat3 {
        DMat3::from_axis_angle(DVec3::new(1.0, 2.0, -0.5).normalize(), 0.4)
    }

    #[test]
    fn umeyama_recovers_a_known_similarity() {
        let source: Vec<DVec3> = [
            [0.0, 0.0, 0.0],
            [30.0, 0.0, 5.0],
            [0.0, 40.0, -3.0],
            [10.0, 10.0, 20.0],
            [-15.0, 5.0, 8.0],
        ]
        .iter()
        .map(|p| DVec3::from_array(*p))
        .collect();
        let truth = Similarity {
            rotation: rotation(),
            translation: DVec3::new(5.0, -7.0, 120.0),
            scale: 1.3,
        };
        let target: Vec<DVec3> = source.iter().map(|&p| truth.apply(p)).collect();
        let found = umeyama(&source, &target, true).unwrap();
        assert!((found.scale - 1.3).abs() < 1e-12);
        assert!((found.rotation - truth.rotation)
            .abs()
            .to_cols_array()
            .iter()
            .all(|d| *d < 1e-12));
        assert!((found.translation - truth.translation).length() < 1e-9);
        let rigid = umeyama(
            &source,
            &source.iter().map(|&p| rotation() * p).collect::<Vec<_>>(),
            false,
        )
        .unwrap();
        assert_eq!(rigid.scale, 1.0);
        assert!((rigid.rotation - rotation())
            .abs()
            .to_cols_array()
            .iter()
            .all(|d| *d < 1e-12));
        let line: Vec<DVec3> = (0..4).map(|i| DVec3::X * i as f64).collect();
        assert_eq!(umeyama(&line, &line, false), Err(CompareError::Degenerate));
        assert_eq!(
            umeyama(&source[..2], &target[..2], false),
            Err(CompareError::TooFewPoints(2))
        );
    }

    #[test]
    fn signed_distance_to_a_sphere_is_radial_with_outside_positive() {
        let sphere = uv_sphere(50.0, 60, 90);
        let surface = Surface::new(&sphere).unwrap();
        // The polyhedron is inscribed: the true distance to it lies within the sagitta
        // 50 (1 − cos(π/60)) < 0.07 mm of the distance to the sphere.
        for (p, expected) in [
            (DVec3::new(0.0, 0.0, 80.0), 30.0),
            (
                DVec3::new(10.0, -20.0, 5.0),
                50.0 - DVec3::new(10.0, -20.0, 5.0).length(),
            ),
            (
                DVec3::new(-70.0, 10.0, 30.0),
                DVec3::new(-70.0, 10.0, 30.0).length() - 50.0,
            ),
            (DVec3::ZERO, -50.0),
        ] {
            let d = surface.signed_distance(p).distance;
            let expected = if p == DVec3::new(10.0, -20.0, 5.0) {
                -expected
            } else {
                expected
            };
            assert!((d - expected).abs() < 0.07, "{p}: {d} vs {expected}");
        }
        // Exactly at a vertex and on an edge (pseudo-normals) the sign stays right.
        let pole = DVec3::new(0.0, 0.0, 50.0);
        assert!(surface.signed_distance(pole * 1.2).distance > 0.0);
        assert!(surface.signed_distance(pole * 0.8).distance < 0.0);
    }

    #[test]
    fn icp_undoes_a_small_rigid_motion_of_a_partial_scan() {
        let sphere = uv_sphere(50.0, 60, 90);
        // An ellipsoid-like bumpy reference so that rotations are observable.
        let mut reference = sphere.clone();
        for p in &mut reference.positions {
            let v = DVec3::from_array(*p);
            let bump = 1.0 + 0.15 * (v.x / 50.0).powi(2) - 0.1 * (v.y / 50.0);
            *p = (v * DVec3::new(1.2 * bump, 0.9, 1.0)).to_array();
        }
        let truth = Similarity {
            rotation: DMat3::from_axis_angle(DVec3::new(0.3, 1.0, 0.2).normalize(), 0.06),
            translation: DVec3::new(2.0, -1.5, 1.0),
            scale: 1.0,
        };
        // The moved copy keeps only its front half, as a single-view scan.
        let mut moved = truth.transform(&reference);
        moved
            .triangles
            .retain(|t| t.iter().all(|&v| reference.positions[v as usize][2] < 0.0));
        let surface = Surface::new(&reference).unwrap();
        let result = icp_point_to_plane(&moved, &surface, Similarity::IDENTITY, 50);
        // Undoing the motion maps every moved vertex back to its original place.
        let worst = moved
            .triangles
            .iter()
            .flatten()
            .map(|&v| {
                let back = result
                    .transform
                    .apply(DVec3::from_array(moved.positions[v as usize]));
                (back - DVec3::from_array(reference.positions[v as usize])).length()
            })
            .fold(0.0, f64::max);
        assert!(
            worst < 0.05,
            "worst vertex error {worst} mm after {} iterations",
            result.iterations
        );
        assert!(result.residual < 0.05, "{}", result.residual);
    }

    #[test]
    fn statistics_by_hand() {
        let stats = DistanceStats::of(&[1.0, -2.0, 3.0, -4.0, f64::NAN]);
        assert_eq!(stats.count, 4);
        assert_eq!(stats.mean, -0.5);
        assert_eq!(stats.mean_absolute, 2.5);
        assert_eq!(stats.rms, (30.0f64 / 4.0).sqrt());
        // |d| sorted 1 2 3 4: position 0.95 × 3 = 2.85 → 3 + 0.85.
        assert!((stats.p95 - 3.85).abs() < 1e-12);
        assert_eq!(stats.max, 4.0);
        assert_eq!(diverging_color(0.0, 2.0), [247, 247, 247]);
        assert_eq!(diverging_color(5.0, 2.0), [178, 24, 43]);
        assert_eq!(diverging_color(-2.0, 2.0), [33, 102, 172]);
    }
}
