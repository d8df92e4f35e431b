//! The discrete Laplace–Beltrami operator of a triangle mesh as the two matrices of the
//! generalised eigenproblem (6.7): the cotangent stiffness matrix Q (eq. 6.8, the same as
//! eq. 5.21) and the barycentric lumped mass matrix D (eq. 6.9), so that L = D⁻¹Q (eq. 5.20).
//!
//! Sign: as in the thesis, Q has the positive edge weights ½(cot αᵢⱼ + cot βᵢⱼ) off the
//! diagonal and their negated row sums on it, so Q is negative semidefinite and the
//! eigenvalues λ of −Q h = λ D h are ≥ 0.
//!
//! Degenerate input, decided here once for every consumer:
//! - **Obtuse triangles** keep their exact (negative) cotangents. Cotangents are *not*
//!   clamped: the per-triangle stiffness with weights (cot a, cot b, cot c) is positive
//!   semidefinite because cot a·cot b + cot b·cot c + cot c·cot a = 1 for any triangle, and
//!   clamping one large cotangent breaks that identity and makes −Q indefinite. The mass is the
//!   barycentric cell (one third of each incident triangle's area), which unlike the Voronoi
//!   cell stays positive for obtuse triangles — the reason the thesis uses it (6.2.2).
//! - **Zero-area triangles** (repeated or collinear vertices; area ≤ 10⁻¹² ℓ²max) have no
//!   cotangent; they are skipped (a documented repair, counted in
//!   [`LaplaceOperators::skipped_triangles`]): they contribute neither stiffness nor mass.
//! - **Isolated vertices** (in no kept triangle) have zero mass, so D is singular: error
//!   [`RegisterError::IsolatedVertex`] naming the vertex.
//! - **Non-manifold edges** (more than two kept triangles): error
//!   [`RegisterError::NonManifoldEdge`] naming the edge.

use std::collections::BTreeMap;

use faer::sparse::{SparseColMat, Triplet};
use glam::DVec3;

use super::error::RegisterError;
use crate::recon::mesh::Mesh;

/// Q (upper triangle, with every diagonal entry present) and the diagonal of D.
#[derive(Debug, Clone)]
pub struct LaplaceOperators {
    /// Upper triangle (row ≤ column) of the stiffness matrix Q of eq. (6.8), thesis sign.
    pub stiffness_upper: SparseColMat<usize, f64>,
    /// Position of each diagonal entry Q_ii in `stiffness_upper`'s values.
    pub diagonal_slot: Vec<usize>,
    /// The diagonal D_ii of the lumped mass matrix of eq. (6.9), mm².
    pub mass: Vec<f64>,
    /// Zero-area triangles left out of Q and D.
    pub skipped_triangles: usize,
}

/// Triangles with area at most this times the square of their longest edge are degenerate.
const DEGENERATE_AREA: f64 = 1e-12;

/// ½ cot of the angle between `a` and `b`, as a·b / (2|a×b|): exact for obtuse angles too.
fn half_cot(a: DVec3, b: DVec3) -> f64 {
    0.5 * a.dot(b) / a.cross(b).length()
}

impl LaplaceOperators {
    /// Q (6.8) and D (6.9) of `mesh`, after the checks listed in the module documentation.
    pub fn new(mesh: &Mesh) -> Result<LaplaceOperators, RegisterError> {
        mesh.validate()?;
        if mesh.triangles.is_empty() {
            return Err(RegisterError::NoTriangles);
        }
        let n = mesh.positions.len();
        let p = |i: u32| DVec3::from_array(mesh.positions[i as usize]);
        let mut mass = vec![0.0; n];
        // Ordered maps: the sums, and so the matrices, are the same bit for bit on every run.
        let mut weights: BTreeMap<(u32, u32), f64> = BTreeMap::new();
        let mut edge_use: BTreeMap<(u32, u32), usize> = BTreeMap::new();
        let mut skipped = 0;
        for t in &mesh.triangles {
            let [a, b, c] = [p(t[0]), p(t[1]), p(t[2])];
            let area = 0.5 * (b - a).cross(c - a).length();
            let longest = (b - a)
                .length_squared()
                .max((c - b).length_squared())
                .max((a - c).length_squared());
            if !(area > DEGENERATE_AREA * longest) || t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
                skipped += 1;
                continue;
            }
            for k in 0..3 {
                // Corner k is opposite the edge (i, j): it carries α or β of that edge.
                let (i, j, o) = (t[(k + 1) % 3], t[(k + 2) % 3], t[k]);
                let w = half_cot(p(i) - p(o), p(j) - p(o));
                let key = (i.min(j), i.max(j));
                *weights.entry(key).or_insert(0.0) += w;
                *edge_use.entry(key).or_insert(0) += 1;
                mass[t[k] as usize] += area / 3.0;
            }
        }
        if let Some((&(a, b), &triangles)) = edge_use.iter().find(|(_, &count)| count > 2) {
            return Err(RegisterError::NonManifoldEdge { a, b, triangles });
        }
        if let Some(index) = mass.iter().position(|&m| m <= 0.0) {
            return Err(RegisterError::IsolatedVertex { index });
        }
        let mut diagonal = vec![0.0; n];
        let mut triplets = Vec::with_capacity(weights.len() + n);
        for (&(i, j), &w) in &weights {
            triplets.push(Triplet::new(i as usize, j as usize, w));
            diagonal[i as usize] -= w;
            diagonal[j as usize] -= w;
        }
        for (i, &d) in diagonal.iter().enumerate() {
            triplets.push(Triplet::new(i, i, d));
        }
        let stiffness_upper =
            SparseColMat::try_new_from_triplets(n, n, &triplets).map_err(|e| {
                RegisterError::Input {
                    what: "stiffness matrix".into(),
                    reason: format!("{e:?}"),
                }
            })?;
        let diagonal_slot = (0..n)
            .map(|j| {
                let start = stiffness_upper.col_ptr()[j];
                let rows = stiffness_upper.symbolic().row_idx_of_col_raw(j);
                // Rows are sorted and the diagonal is the last entry of an upper column.
                start + rows.iter().position(|&r| r == j).unwrap_or(rows.len() - 1)
            })
            .collect();
        Ok(LaplaceOperators {
            stiffness_upper,
            diagonal_slot,
            mass,
            skipped_triangles: skipped,
        })
    }

    pub fn len(&self) -> usize {
        self.mass.len()
    }

    pub fn is_empty(&self) -> bool {
        self.mass.is_empty()
    }

    /// y = −Q x, from the stored upper triangle.
    pub fn apply_neg_stiffness(&self, x: &[f64]) -> Vec<f64> {
        let q = self.stiffness_upper.as_ref();
        let mut y = vec![0.0; x.len()];
        for j in 0..self.len() {
            for (&i, &v) in q.row_idx_of_col_raw(j).iter().zip(q.val_of_col(j)) {
                y[i] -= v * x[j];
                if i != j {
                    y[j] -= v * x[i];
                }
            }
        }
        y
    }

    /// The Dirichlet energy −xᵀQx = ½ Σ_edges (cot α + cot β)(xᵢ − xⱼ)², the quadratic form
    /// the eigenvalues of (6.7) are Rayleigh quotients of.
    pub fn dirichlet_energy(&self, x: &[f64]) -> f64 {
        self.apply_neg_stiffness(x)
            .iter()
            .zip(x)
            .map(|(a, b)| a * b)
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mesh(positions: Vec<[f64; 3]>, triangles: Vec<[u32; 3]>) -> Mesh {
        Mesh {
            positions,
            colors: None,
            triangles,
        }
    }

    /// A right isoceles triangle by hand: cot 90° = 0, cot 45° = 1, area ½.
    #[test]
    fn right_triangle_weights_and_masses_by_hand() {
        let m = mesh(
            vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            vec![[0, 1, 2]],
        );
        let ops = LaplaceOperators::new(&m).unwrap();
        for &d in &ops.mass {
            assert!((d - 1.0 / 6.0).abs() < 1e-15);
        }
        // Edge (1,2) is opposite the right angle: weight 0; edges (0,1), (0,2): ½ cot 45° = ½.
        let y = ops.apply_neg_stiffness(&[1.0, 0.0, 0.0]);
        assert!(
            (y[0] - 1.0).abs() < 1e-14 && (y[1] + 0.5).abs() < 1e-14 && (y[2] + 0.5).abs() < 1e-14
        );
        let y = ops.apply_neg_stiffness(&[0.0, 1.0, 0.0]);
        assert!((y[1] - 0.5).abs() < 1e-14 && y[2].abs() < 1e-14);
    }

    /// A needle (angles near 0°, 0°, 180°) keeps −Q positive semidefinite: the Dirichlet energy
    /// of random functions is never negative, and constants are in the kernel.
    #[test]
    fn obtuse_needle_keeps_the_stiffness_semidefinite() {
        let m = mesh(
            vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.5, 1e-4, 0.0],
                [0.5, -1.0, 0.0],
            ],
            vec![[0, 1, 2], [0, 3, 1]],
        );
        let ops = LaplaceOperators::new(&m).unwrap();
        let mut seed = 7u64;
        for _ in 0..200 {
            let x: Vec<f64> = (0..4)
                .map(|_| {
                    seed = seed
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
                })
                .collect();
            assert!(ops.dirichlet_energy(&x) >= -1e-9);
        }
        let y = ops.apply_neg_stiffness(&[1.0; 4]);
        assert!(y.iter().all(|v| v.abs() < 1e-9));
    }

    #[test]
    fn degenerate_meshes_get_errors_or_a_documented_repair() {
        // Zero-area triangle (repeated vertex) next to a good one: skipped and counted.
        let m = mesh(
            vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            vec![[0, 1, 2], [0, 1, 1]],
        );
        assert_eq!(LaplaceOperators::new(&m).unwrap().skipped_triangles, 1);
        // An isolated vertex.
        let m = mesh(
            vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [5.0, 5.0, 5.0],
            ],
            vec![[0, 1, 2]],
        );
        assert_eq!(
            LaplaceOperators::new(&m).unwrap_err(),
            RegisterError::IsolatedVertex { index: 3 }
        );
        // A vertex only in a collinear (zero-area) triangle is isolated after the repair.
        let m = mesh(
            vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [2.0, 0.0, 0.0],
            ],
            vec![[0, 1, 2], [0, 1, 3]],
        );
        assert_eq!(
            LaplaceOperators::new(&m).unwrap_err(),
            RegisterError::IsolatedVertex { index: 3 }
        );
        // Three triangles on edge (0, 1).
        let m = mesh(
            vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.5, 1.0, 0.0],
                [0.5, -1.0, 0.0],
                [0.5, 0.0, 1.0],
            ],
            vec![[0, 1, 2], [1, 0, 3], [0, 1, 4]],
        );
        assert_eq!(
            LaplaceOperators::new(&m).unwrap_err(),
            RegisterError::NonManifoldEdge {
                a: 0,
                b: 1,
                triangles: 3
            }
        );
        assert_eq!(
            LaplaceOperators::new(&mesh(vec![], vec![])).unwrap_err(),
            RegisterError::NoTriangles
        );
        let mut bad = mesh(vec![[0.0, 0.0, 0.0]], vec![[0, 0, 1]]);
        assert!(matches!(
            LaplaceOperators::new(&bad),
            Err(RegisterError::Mesh(_))
        ));
        bad.positions[0][0] = f64::NAN;
        assert!(matches!(
            LaplaceOperators::new(&bad),
            Err(RegisterError::Mesh(_))
        ));
    }
}
