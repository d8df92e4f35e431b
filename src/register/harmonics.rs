//! The manifold harmonics basis (MHB) of a mesh and its transform (Vallet and Lévy 2008;
//! thesis 5.4.3 and 6.2.2): the eigenvectors hᵏ of −Q hᵏ = λₖ D hᵏ (eq. 6.7) with the
//! smallest λₖ, computed band by band with the shift-invert transform (Algorithm 2), and the
//! MHT / inverse MHT of eqs. (6.10) and (6.11).
//!
//! Each band asks faer's Krylov–Schur solver (`partial_self_adjoint_eigen`) for the pairs of
//! D^½ (−Q − σD)⁻¹ D^½ nearest the shift plus a margin. A Krylov solver can return the same
//! eigenpair twice and still report convergence, and a band can miss eigenvalues near its
//! edge, so every band is checked three ways:
//! 1. each pair's residual ‖(−Q − λD)h‖ is small relative to ‖−Qh‖ + |λ|‖Dh‖;
//! 2. duplicates are removed by Gram–Schmidt in the D-inner product ⟨x, y⟩ = xᵀDy against
//!    the pairs already kept with nearby eigenvalues (a vector that loses most of its D-norm
//!    is a copy; what remains of a partly new one is still in the eigenspace);
//! 3. the band is cut at an edge τ inside a spectral gap and the number of eigenvalues kept
//!    below τ must equal the number of negative pivots of the LDLᵀ of −Q − τD (Sylvester's
//!    inertia). A band that fails is recomputed with a doubled margin and a shift moved
//!    back towards the previous edge; one that keeps failing is an error, never a silent gap.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::matrix_free::eigen::{
    partial_self_adjoint_eigen, partial_self_adjoint_eigen_scratch, PartialEigenParams,
};
use faer::matrix_free::LinOp;
use faer::{Col, Mat, Par};

use super::error::RegisterError;
use super::laplacian::LaplaceOperators;
use super::shift_invert::ShiftedPencil;

/// The band-by-band settings of Algorithm 2.
#[derive(Debug, Clone, Copy)]
pub struct BandSettings {
    /// Eigenpairs kept per band (50 in Algorithm 2).
    pub band: usize,
    /// Extra pairs asked of the Krylov solver beyond the band.
    pub margin: usize,
    /// Next shift: σ ← τ + `advance` · (τ − λ_min of the band) (0.4 in Algorithm 2).
    pub advance: f64,
    /// Largest relative residual accepted for an eigenpair.
    pub residual: f64,
}

impl Default for BandSettings {
    fn default() -> Self {
        BandSettings {
            band: 50,
            margin: 20,
            advance: 0.4,
            residual: 1e-8,
        }
    }
}

/// The first m manifold harmonics of a mesh, D-orthonormal: (hᵏ)ᵀ D hˡ = δₖₗ.
#[derive(Debug, Clone, PartialEq)]
pub struct ManifoldHarmonics {
    /// λₖ of eq. (6.7), ascending, 1/mm².
    pub eigenvalues: Vec<f64>,
    /// hᵏ column by column: `basis[k * n + i]` = Hᵢᵏ.
    pub basis: Vec<f64>,
    /// The lumped mass D of eq. (6.9), the weights of the MHT's inner product.
    pub mass: Vec<f64>,
    /// Bands solved, and bands recomputed after a failed check.
    pub bands: usize,
    pub retries: usize,
}

impl ManifoldHarmonics {
    pub fn vertex_count(&self) -> usize {
        self.mass.len()
    }

    pub fn len(&self) -> usize {
        self.eigenvalues.len()
    }

    pub fn is_empty(&self) -> bool {
        self.eigenvalues.is_empty()
    }

    /// hᵏ.
    pub fn harmonic(&self, k: usize) -> &[f64] {
        let n = self.vertex_count();
        &self.basis[k * n..(k + 1) * n]
    }

    /// The MHT of eq. (6.10): x̃ₖ = Σᵢ xᵢ Dᵢᵢ Hᵢᵏ for the first `m` harmonics.
    pub fn transform(&self, x: &[f64], m: usize) -> Vec<f64> {
        (0..m.min(self.len()))
            .map(|k| {
                self.harmonic(k)
                    .iter()
                    .zip(x)
                    .zip(&self.mass)
                    .map(|((h, x), d)| h * x * d)
                    .sum()
            })
            .collect()
    }

    /// The inverse MHT of eq. (6.11): xᵢ = Σₖ x̃ₖ Hᵢᵏ.
    pub fn inverse(&self, coefficients: &[f64]) -> Vec<f64> {
        let mut x = vec![0.0; self.vertex_count()];
        for (k, c) in coefficients.iter().enumerate().take(self.len()) {
            for (x, h) in x.iter_mut().zip(self.harmonic(k)) {
                *x += c * h;
            }
        }
        x
    }
}

fn d_dot(mass: &[f64], x: &[f64], y: &[f64]) -> f64 {
    x.iter().zip(y).zip(mass).map(|((a, b), d)| a * b * d).sum()
}

/// The `count` manifold harmonics of smallest eigenvalue, by Algorithm 2 with the checks of
/// the module documentation.
pub fn manifold_harmonics(
    ops: &LaplaceOperators,
    count: usize,
    settings: BandSettings,
) -> Result<ManifoldHarmonics, RegisterError> {
    let n = ops.len();
    if count > n {
        return Err(RegisterError::TooManyHarmonics {
            requested: count,
            vertices: n,
        });
    }
    if n <= DENSE_LIMIT {
        return Ok(dense_harmonics(ops, count));
    }
    let pencil = ShiftedPencil::new(ops)?;
    let area: f64 = ops.mass.iter().sum();
    // λ₀ = 0 (constants): start just below it, on the scale of the first nonzero eigenvalue.
    let mut shift = -1.0 / area;
    let mut edge = f64::NEG_INFINITY;
    let mut eigenvalues: Vec<f64> = Vec::with_capacity(count);
    let mut basis: Vec<Vec<f64>> = Vec::with_capacity(count);
    let (mut bands, mut retries) = (0, 0);
    let mut margin = settings.margin;
    while eigenvalues.len() < count {
        bands += 1;
        let wanted = (settings.band + margin).min(n / 4 - 1);
        let factor = pencil.factor(shift)?;
        let mut pairs = krylov_pairs(&factor, pencil.sqrt_mass(), wanted, shift)?;
        // Residual in the D⁻¹-norm against (|λ| + |σ| + 1/area) ‖h‖_D: eigenvalue units that
        // do not vanish for the constant harmonic λ₀ = 0.
        pairs.retain(|(lambda, h)| {
            let kh = ops.apply_neg_stiffness(h);
            let (mut r, mut norm) = (0.0, 0.0);
            for i in 0..n {
                let dh = ops.mass[i] * h[i];
                r += (kh[i] - lambda * dh).powi(2) / ops.mass[i];
                norm += h[i] * dh;
            }
            r.sqrt() <= settings.residual * (lambda.abs() + shift.abs() + 1.0 / area) * norm.sqrt()
        });
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        // The farthest pairs from the shift are the least reliable (a cluster may be cut):
        // cut the band at a gap below the last few found above the shift.
        // The edge τ lies in a gap between the last pair kept (cut − 1) and the first left
        // for the next band (cut), never inside a cluster of equal eigenvalues.
        let found = pairs.len();
        let drop = (margin / 2).max(1);
        let mut cut = found.saturating_sub(drop);
        let relative_gap = |a: f64, b: f64| (b - a) > 1e-6 * b.abs().max(a.abs()).max(1.0 / area);
        while cut >= 1 && cut < found && !relative_gap(pairs[cut - 1].0, pairs[cut].0) {
            cut -= 1;
        }
        let accepted_before = eigenvalues.len();
        let (band_eigenvalues, band_basis) = (eigenvalues.clone(), basis.clone());
        let new_edge = if cut >= 1 && cut < found {
            0.5 * (pairs[cut - 1].0 + pairs[cut].0)
        } else {
            f64::NAN
        };
        let mut band_min = f64::INFINITY;
        if new_edge.is_finite() && new_edge > edge {
            for (lambda, mut h) in pairs.into_iter().take(cut) {
                if lambda <= edge || lambda >= new_edge {
                    continue;
                }
                for (l, kept) in eigenvalues.iter().zip(&basis) {
                    if (l - lambda).abs() <= 1e-4 * lambda.abs().max(1.0 / area) {
                        let c = d_dot(&ops.mass, &h, kept);
                        h.iter_mut().zip(kept).for_each(|(x, k)| *x -= c * k);
                    }
                }
                let norm = d_dot(&ops.mass, &h, &h).sqrt();
                if norm < 0.5 {
                    continue; // a duplicate of a pair already kept
                }
                h.iter_mut().for_each(|x| *x /= norm);
                band_min = band_min.min(lambda);
                eigenvalues.push(lambda);
                basis.push(h);
            }
        }
        let expected = if new_edge.is_finite() {
            pencil.factor(new_edge)?.negative_pivots
        } else {
            usize::MAX
        };
        if eigenvalues.len() != expected || eigenvalues.len() == accepted_before {
            // Missed or duplicated eigenvalues: redo the band closer to the previous edge.
            retries += 1;
            if retries > 6 {
                return Err(RegisterError::SpectrumIncomplete {
                    shift,
                    edge: new_edge,
                    found: eigenvalues.len(),
                    expected,
                });
            }
            eigenvalues = band_eigenvalues;
            basis = band_basis;
            margin *= 2;
            if edge.is_finite() {
                shift = 0.5 * (shift + edge);
            }
            continue;
        }
        margin = settings.margin;
        let low = if edge.is_finite() {
            band_min.min(edge)
        } else {
            band_min
        };
        edge = new_edge;
        shift = edge + settings.advance * (edge - low);
    }
    eigenvalues.truncate(count);
    basis.truncate(count);
    Ok(ManifoldHarmonics {
        eigenvalues,
        basis: basis.concat(),
        mass: ops.mass.clone(),
        bands,
        retries,
    })
}

/// Meshes this small are solved densely: the Krylov solver needs a subspace smaller than
/// the mesh, and for a few hundred vertices the dense solve is exact and fast.
const DENSE_LIMIT: usize = 400;

/// All eigenpairs of D^-½ (−Q) D^-½ by a dense symmetric eigendecomposition (nalgebra),
/// mapped back to h = D^-½ y: the same problem (6.7), for small meshes.
fn dense_harmonics(ops: &LaplaceOperators, count: usize) -> ManifoldHarmonics {
    let n = ops.len();
    let inv_sqrt: Vec<f64> = ops.mass.iter().map(|m| 1.0 / m.sqrt()).collect();
    let mut a = nalgebra::DMatrix::<f64>::zeros(n, n);
    for j in 0..n {
        let mut e = vec![0.0; n];
        e[j] = 1.0;
        for (i, v) in ops.apply_neg_stiffness(&e).into_iter().enumerate() {
            a[(i, j)] = inv_sqrt[i] * v * inv_sqrt[j];
        }
    }
    let eigen = a.symmetric_eigen();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&x, &y| eigen.eigenvalues[x].total_cmp(&eigen.eigenvalues[y]));
    let order = &order[..count];
    ManifoldHarmonics {
        eigenvalues: order.iter().map(|&k| eigen.eigenvalues[k]).collect(),
        basis: order
            .iter()
            .flat_map(|&k| (0..n).map(move |i| (i, k)))
            .map(|(i, k)| eigen.eigenvectors[(i, k)] * inv_sqrt[i])
            .collect(),
        mass: ops.mass.clone(),
        bands: 0,
        retries: 0,
    }
}

/// The `wanted` eigenpairs of the shift-inverted operator, mapped back to (λ, h) with
/// λ = σ + 1/μ (eq. 5.23) and h = D^-½ y.
fn krylov_pairs(
    op: &dyn LinOp<f64>,
    sqrt_mass: &[f64],
    wanted: usize,
    shift: f64,
) -> Result<Vec<(f64, Vec<f64>)>, RegisterError> {
    let n = sqrt_mass.len();
    // faer needs max_dim < n (it panics otherwise): the caller keeps `wanted` below n / 4.
    let params = PartialEigenParams {
        min_dim: (2 * wanted).min(n - 2),
        max_dim: (4 * wanted).max(wanted + 20).min(n - 1),
        ..Default::default()
    };
    let par = Par::Seq;
    let mut mem = MemBuffer::new(partial_self_adjoint_eigen_scratch(op, wanted, par, params));
    // A deterministic start vector with every component nonzero.
    let mut v0 = Col::<f64>::from_fn(n, |i| 1.0 + 0.5 * ((i as f64) * 0.618_033_988_75).fract());
    let norm = v0.norm_l2();
    v0 /= norm;
    // Tolerance relative to the operator's scale, estimated from one application.
    let mut probe = Mat::<f64>::zeros(n, 1);
    op.apply(
        probe.as_mut(),
        v0.as_mat(),
        par,
        MemStack::new(&mut MemBuffer::new(op.apply_scratch(1, par))),
    );
    let tolerance = 1e-13 * probe.col(0).norm_l2();
    let mut vectors = Mat::<f64>::zeros(n, wanted);
    let mut values = vec![0.0; wanted];
    let info = partial_self_adjoint_eigen(
        vectors.as_mut(),
        &mut values,
        op,
        v0.as_ref(),
        tolerance,
        par,
        MemStack::new(&mut mem),
        params,
    );
    let converged = info.n_converged_eigen.min(wanted);
    Ok((0..converged)
        .filter(|&k| values[k] != 0.0 && values[k].is_finite())
        .map(|k| {
            let h = (0..n).map(|i| vectors[(i, k)] / sqrt_mass[i]).collect();
            (shift + 1.0 / values[k], h)
        })
        .collect())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::recon::mesh::Mesh;

    /// A regular triangulation of the rectangle [0, a] × [0, b], nx × ny cells.
    pub(crate) fn grid(a: f64, b: f64, nx: u32, ny: u32) -> Mesh {
        let mut positions = Vec::new();
        for j in 0..=ny {
            for i in 0..=nx {
                positions.push([
                    a * f64::from(i) / f64::from(nx),
                    b * f64::from(j) / f64::from(ny),
                    0.0,
                ]);
            }
        }
        let v = |i: u32, j: u32| j * (nx + 1) + i;
        let mut triangles = Vec::new();
        for j in 0..ny {
            for i in 0..nx {
                triangles.push([v(i, j), v(i + 1, j), v(i + 1, j + 1)]);
                triangles.push([v(i, j), v(i + 1, j + 1), v(i, j + 1)]);
            }
        }
        Mesh {
            positions,
            colors: None,
            triangles,
        }
    }

    /// The icosahedron subdivided `levels` times and projected on the sphere of `radius`.
    pub(crate) fn icosphere(radius: f64, levels: u32) -> Mesh {
        let t = (1.0 + 5f64.sqrt()) / 2.0;
        let mut positions: Vec<[f64; 3]> = vec![
            [-1.0, t, 0.0],
            [1.0, t, 0.0],
            [-1.0, -t, 0.0],
            [1.0, -t, 0.0],
            [0.0, -1.0, t],
            [0.0, 1.0, t],
            [0.0, -1.0, -t],
            [0.0, 1.0, -t],
            [t, 0.0, -1.0],
            [t, 0.0, 1.0],
            [-t, 0.0, -1.0],
            [-t, 0.0, 1.0],
        ];
        let mut triangles: Vec<[u32; 3]> = vec![
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ];
        for _ in 0..levels {
            let mut midpoints = std::collections::HashMap::new();
            let mut next = Vec::with_capacity(triangles.len() * 4);
            let mut mid = |a: u32, b: u32, positions: &mut Vec<[f64; 3]>| {
                *midpoints.entry((a.min(b), a.max(b))).or_insert_with(|| {
                    let (p, q) = (positions[a as usize], positions[b as usize]);
                    positions.push([
                        (p[0] + q[0]) / 2.0,
                        (p[1] + q[1]) / 2.0,
                        (p[2] + q[2]) / 2.0,
                    ]);
                    positions.len() as u32 - 1
                })
            };
            for &[a, b, c] in &triangles {
                let (ab, bc, ca) = (
                    mid(a, b, &mut positions),
                    mid(b, c, &mut positions),
                    mid(c, a, &mut positions),
                );
                next.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
            }
            triangles = next;
        }
        for p in &mut positions {
            let l = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            *p = [radius * p[0] / l, radius * p[1] / l, radius * p[2] / l];
        }
        Mesh {
            positions,
            colors: None,
            triangles,
        }
    }

    fn solve(mesh: &Mesh, count: usize, settings: BandSettings) -> ManifoldHarmonics {
        let ops = LaplaceOperators::new(mesh).unwrap();
        manifold_harmonics(&ops, count, settings).unwrap()
    }

    /// Neumann eigenvalues of the a × b rectangle: π²(p²/a² + q²/b²). Linear elements with a
    /// lumped mass converge as O(h²λ): with h = 0.05 and λ ≤ 40 the relative error bound used
    /// below (1.5 %) is a few times c·h²·λ with c ≈ 1/12 · 3.
    #[test]
    fn flat_grid_matches_the_rectangle_neumann_spectrum() {
        let (a, b) = (3.0, 2.0);
        let mesh = grid(a, b, 60, 40);
        let settings = BandSettings {
            band: 12,
            margin: 6,
            ..Default::default()
        };
        let mh = solve(&mesh, 30, settings);
        let mut analytic: Vec<f64> = (0..12)
            .flat_map(|p| (0..12).map(move |q| (p, q)))
            .map(|(p, q)| {
                std::f64::consts::PI.powi(2) * ((p * p) as f64 / (a * a) + (q * q) as f64 / (b * b))
            })
            .collect();
        analytic.sort_by(f64::total_cmp);
        assert!(mh.bands >= 3, "several bands were solved: {}", mh.bands);
        assert!(mh.eigenvalues[0].abs() < 1e-9);
        for k in 1..30 {
            let rel = (mh.eigenvalues[k] - analytic[k]).abs() / analytic[k];
            assert!(
                rel < 0.015,
                "λ{k} = {} vs {} ({rel})",
                mh.eigenvalues[k],
                analytic[k]
            );
        }
        // D-orthonormal.
        for k in 0..30 {
            for l in 0..30 {
                let d = d_dot(&mh.mass, mh.harmonic(k), mh.harmonic(l));
                assert!(
                    (d - if k == l { 1.0 } else { 0.0 }).abs() < 1e-8,
                    "({k},{l}) {d}"
                );
            }
        }
    }

    /// The sphere's spherical harmonics: multiplicities 2l + 1 = 1, 3, 5, 7 with eigenvalue
    /// l(l+1)/r², the degenerate clusters that make Krylov solvers return duplicates.
    #[test]
    fn sphere_has_multiplicities_1_3_5_7_and_eigenvalues_l_l_plus_1() {
        let r = 80.0;
        let mesh = icosphere(r, 4);
        // The band asks for 24 pairs: its cut falls inside the l = 4 cluster and must move
        // down to the gap below it.
        let settings = BandSettings {
            band: 16,
            margin: 8,
            ..Default::default()
        };
        let mh = solve(&mesh, 16, settings);
        let mut k = 0;
        for l in 0..4usize {
            let exact = (l * (l + 1)) as f64 / (r * r);
            for _ in 0..2 * l + 1 {
                let got = mh.eigenvalues[k];
                assert!(
                    (got - exact).abs() <= 0.01 * exact + 1e-12,
                    "l={l} k={k}: {got} vs {exact}"
                );
                k += 1;
            }
        }
        for k in 0..16 {
            for l in 0..k {
                assert!(d_dot(&mh.mass, mh.harmonic(k), mh.harmonic(l)).abs() < 1e-8);
            }
        }
    }

    /// MHT then inverse MHT (6.10, 6.11) of the coordinates: the error decreases with m and
    /// vanishes at m = n (the basis is then complete).
    #[test]
    fn mht_of_the_coordinates_reconstructs_the_mesh_as_m_reaches_n() {
        let mut mesh = grid(1.0, 1.0, 8, 8);
        for p in &mut mesh.positions {
            p[2] = 0.2 * (3.0 * p[0]).sin() * (2.0 * p[1]).cos() + 0.05 * p[0] * p[1];
        }
        let n = mesh.positions.len();
        let mh = solve(
            &mesh,
            n,
            BandSettings {
                band: 20,
                margin: 10,
                ..Default::default()
            },
        );
        let mut previous = f64::INFINITY;
        for m in [1, 5, 20, 50, n] {
            let mut error = 0.0f64;
            for c in 0..3 {
                let x: Vec<f64> = mesh.positions.iter().map(|p| p[c]).collect();
                let back = mh.inverse(&mh.transform(&x, m));
                error = error.max(
                    x.iter()
                        .zip(&back)
                        .map(|(a, b)| (a - b).abs())
                        .fold(0.0, f64::max),
                );
            }
            assert!(error <= previous + 1e-12, "m = {m}: {error} > {previous}");
            previous = error;
        }
        assert!(previous < 1e-8, "full basis error {previous}");
    }
}
