//! The shift-invert spectral transform of the generalised problem (6.7) (thesis 5.4.3, eq.
//! 5.23): a sparse LDLᵀ factorisation of −Q − σD (faer, AMD ordering, symbolic analysis once
//! per mesh) and the symmetric operator D^½ (−Q − σD)⁻¹ D^½ whose largest eigenvalues
//! μ = 1 / (λ − σ) belong to the λ nearest the shift σ.
//!
//! The same factorisation counts eigenvalues: by Sylvester's law of inertia the number of
//! negative pivots of the LDLᵀ factorisation of −Q − τD is the number of eigenvalues of (6.7)
//! below τ, which is how [`super::harmonics`] confirms that a band is complete.

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::ldlt::factor::LdltRegularization;
use faer::matrix_free::LinOp;
use faer::sparse::linalg::cholesky::{
    factorize_symbolic_cholesky, supernodal, LdltRef, SymbolicCholesky, SymbolicCholeskyRaw,
    SymmetricOrdering,
};
use faer::sparse::SparseColMatRef;
use faer::{Conj, MatMut, MatRef, Par, Side};

use super::error::RegisterError;
use super::laplacian::LaplaceOperators;

/// The symbolic analysis of −Q − σD, shared by every shift (the pattern does not change).
pub struct ShiftedPencil<'a> {
    ops: &'a LaplaceOperators,
    symbolic: SymbolicCholesky<usize>,
    sqrt_mass: Vec<f64>,
}

/// The numeric LDLᵀ of −Q − σD for one shift.
pub struct ShiftedFactor<'a> {
    pencil: &'a ShiftedPencil<'a>,
    pub shift: f64,
    values: Vec<f64>,
    /// Negative pivots of D in LDLᵀ: the number of eigenvalues of (6.7) below `shift`.
    pub negative_pivots: usize,
}

impl<'a> ShiftedPencil<'a> {
    pub fn new(ops: &'a LaplaceOperators) -> Result<ShiftedPencil<'a>, RegisterError> {
        let symbolic = factorize_symbolic_cholesky(
            ops.stiffness_upper.symbolic(),
            Side::Upper,
            SymmetricOrdering::Amd,
            Default::default(),
        )
        .map_err(|e| RegisterError::Factorisation {
            shift: f64::NAN,
            reason: format!("symbolic analysis: {e:?}"),
        })?;
        Ok(ShiftedPencil {
            ops,
            symbolic,
            sqrt_mass: ops.mass.iter().map(|m| m.sqrt()).collect(),
        })
    }

    pub fn len(&self) -> usize {
        self.ops.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ops.is_empty()
    }

    pub fn sqrt_mass(&self) -> &[f64] {
        &self.sqrt_mass
    }

    /// LDLᵀ of −Q − σD, and its inertia.
    pub fn factor(&'a self, shift: f64) -> Result<ShiftedFactor<'a>, RegisterError> {
        let q = self.ops.stiffness_upper.as_ref();
        let mut shifted: Vec<f64> = q.val().iter().map(|v| -v).collect();
        for (i, &slot) in self.ops.diagonal_slot.iter().enumerate() {
            shifted[slot] -= shift * self.ops.mass[i];
        }
        let a = SparseColMatRef::new(q.symbolic(), &shifted);
        let mut values = vec![0.0; self.symbolic.len_val()];
        let par = Par::Seq;
        let mut mem = MemBuffer::new(
            self.symbolic
                .factorize_numeric_ldlt_scratch::<f64>(par, Default::default()),
        );
        self.symbolic
            .factorize_numeric_ldlt(
                &mut values,
                a,
                Side::Upper,
                LdltRegularization::default(),
                par,
                MemStack::new(&mut mem),
                Default::default(),
            )
            .map_err(|e| RegisterError::Factorisation {
                shift,
                reason: format!("{e:?}"),
            })?;
        let pivots = self.pivots(&values);
        if let Some(bad) = pivots.iter().find(|d| !d.is_finite() || **d == 0.0) {
            return Err(RegisterError::Factorisation {
                shift,
                reason: format!("pivot {bad}: the shift is an eigenvalue"),
            });
        }
        let negative_pivots = pivots.iter().filter(|&&d| d < 0.0).count();
        Ok(ShiftedFactor {
            pencil: self,
            shift,
            values,
            negative_pivots,
        })
    }

    /// The diagonal factor D of LDLᵀ, read from either storage faer chose.
    fn pivots(&self, values: &[f64]) -> Vec<f64> {
        match self.symbolic.raw() {
            SymbolicCholeskyRaw::Simplicial(s) => {
                let factor = s.factor();
                (0..self.len())
                    .map(|j| {
                        let rows = factor.row_idx_of_col_raw(j);
                        let start = factor.col_ptr()[j];
                        rows.iter()
                            .position(|&r| r == j)
                            .map_or(f64::NAN, |k| values[start + k])
                    })
                    .collect()
            }
            SymbolicCholeskyRaw::Supernodal(s) => {
                let ldlt = supernodal::SupernodalLdltRef::new(s, values);
                let mut d = Vec::with_capacity(self.len());
                for sn in 0..s.n_supernodes() {
                    let block = ldlt.supernode(sn).val();
                    for k in 0..block.ncols() {
                        d.push(block[(k, k)]);
                    }
                }
                d
            }
        }
    }
}

impl ShiftedFactor<'_> {
    /// x ← (−Q − σD)⁻¹ x for every column of `x`.
    fn solve_in_place(&self, x: MatMut<'_, f64>, stack: &mut MemStack) {
        LdltRef::new(&self.pencil.symbolic, &self.values).solve_in_place_with_conj(
            Conj::No,
            x,
            Par::Seq,
            stack,
        );
    }
}

impl std::fmt::Debug for ShiftedFactor<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ShiftedFactor")
            .field("shift", &self.shift)
            .field("negative_pivots", &self.negative_pivots)
            .finish()
    }
}

/// y = D^½ (−Q − σD)⁻¹ D^½ x: symmetric, so faer's self-adjoint Krylov–Schur applies.
impl LinOp<f64> for ShiftedFactor<'_> {
    fn apply_scratch(&self, rhs_ncols: usize, par: Par) -> StackReq {
        self.pencil
            .symbolic
            .solve_in_place_scratch::<f64>(rhs_ncols, par)
    }

    fn nrows(&self) -> usize {
        self.pencil.len()
    }

    fn ncols(&self) -> usize {
        self.pencil.len()
    }

    fn apply(
        &self,
        mut out: MatMut<'_, f64>,
        rhs: MatRef<'_, f64>,
        _par: Par,
        stack: &mut MemStack,
    ) {
        let s = &self.pencil.sqrt_mass;
        for j in 0..rhs.ncols() {
            for i in 0..rhs.nrows() {
                out[(i, j)] = s[i] * rhs[(i, j)];
            }
        }
        self.solve_in_place(out.as_mut(), stack);
        for j in 0..out.ncols() {
            for i in 0..out.nrows() {
                out[(i, j)] *= s[i];
            }
        }
    }

    fn conj_apply(
        &self,
        out: MatMut<'_, f64>,
        rhs: MatRef<'_, f64>,
        par: Par,
        stack: &mut MemStack,
    ) {
        self.apply(out, rhs, par, stack)
    }
}
