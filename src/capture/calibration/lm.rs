//! A small dense Levenberg–Marquardt (Marquardt 1963, with Nielsen's damping update): minimises
//! ½‖r(θ)‖² for a residual function whose Jacobian the caller supplies. The calibration
//! problems here have at most a few hundred parameters, so the normal equations are solved
//! densely by Cholesky.

use nalgebra::{DMatrix, DVector};

/// Outcome of a solve.
#[derive(Debug, Clone)]
pub struct LmReport {
    pub iterations: usize,
    /// Final ½‖r‖².
    pub cost: f64,
    pub converged: bool,
}

/// A least-squares problem: residuals and their Jacobian at `params`.
pub trait LeastSquares {
    fn residuals(&self, params: &DVector<f64>) -> DVector<f64>;
    fn jacobian(&self, params: &DVector<f64>) -> DMatrix<f64>;
}

/// Minimises from `params` in place; stops when the relative cost decrease or the step falls
/// below 1e-12 or after `max_iterations`.
pub fn levenberg_marquardt<P: LeastSquares>(
    problem: &P,
    params: &mut DVector<f64>,
    max_iterations: usize,
) -> LmReport {
    let mut r = problem.residuals(params);
    let mut cost = 0.5 * r.norm_squared();
    let mut lambda = -1.0;
    let mut nu = 2.0;
    let mut converged = false;
    let mut iterations = 0;
    while iterations < max_iterations {
        iterations += 1;
        let j = problem.jacobian(params);
        let jtj = j.transpose() * &j;
        let g = j.transpose() * &r;
        if lambda < 0.0 {
            let max_diag = (0..jtj.nrows()).map(|i| jtj[(i, i)]).fold(0.0, f64::max);
            lambda = 1e-3 * max_diag.max(1e-12);
        }
        let mut accepted = false;
        for _ in 0..20 {
            let mut a = jtj.clone();
            for i in 0..a.nrows() {
                a[(i, i)] += lambda * jtj[(i, i)].max(1e-12);
            }
            let Some(chol) = a.cholesky() else {
                lambda *= nu;
                nu *= 2.0;
                continue;
            };
            let step = chol.solve(&(-&g));
            let trial = &*params + &step;
            let rt = problem.residuals(&trial);
            let ct = 0.5 * rt.norm_squared();
            if ct.is_finite() && ct < cost {
                let decrease = cost - ct;
                let small_step = step.norm() <= 1e-12 * (params.norm() + 1e-12);
                *params = trial;
                r = rt;
                let old = cost;
                cost = ct;
                lambda = (lambda / 3.0).max(1e-15);
                nu = 2.0;
                accepted = true;
                if decrease <= 1e-12 * old || small_step {
                    converged = true;
                }
                break;
            }
            lambda *= nu;
            nu *= 2.0;
        }
        if !accepted || converged {
            converged = true;
            break;
        }
    }
    LmReport {
        iterations,
        cost,
        converged,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rosenbrock as residuals (10(y − x²), 1 − x): minimum at (1, 1).
    struct Rosenbrock;
    impl LeastSquares for Rosenbrock {
        fn residuals(&self, p: &DVector<f64>) -> DVector<f64> {
            DVector::from_vec(vec![10.0 * (p[1] - p[0] * p[0]), 1.0 - p[0]])
        }
        fn jacobian(&self, p: &DVector<f64>) -> DMatrix<f64> {
            DMatrix::from_row_slice(2, 2, &[-20.0 * p[0], 10.0, -1.0, 0.0])
        }
    }

    #[test]
    fn finds_the_rosenbrock_minimum() {
        let mut p = DVector::from_vec(vec![-1.2, 1.0]);
        let rep = levenberg_marquardt(&Rosenbrock, &mut p, 200);
        assert!(
            (p[0] - 1.0).abs() < 1e-6 && (p[1] - 1.0).abs() < 1e-6,
            "{p} {rep:?}"
        );
    }
}
