//! Limited-memory BFGS (Nocedal, "Updating quasi-Newton matrices with limited storage",
//! Math. Comp. 1980; the two-loop recursion of Nocedal and Wright, Algorithm 7.4) with a
//! backtracking Armijo line search: the minimiser of the registration energy (6.19), which
//! the thesis describes only as "a gradient descent solver". Written here (about a hundred
//! lines) rather than taken from `argmin`, to keep the dependency count down.

/// Stopping rules and memory.
#[derive(Debug, Clone, Copy)]
pub struct LbfgsSettings {
    /// Correction pairs kept.
    pub memory: usize,
    pub max_iterations: usize,
    /// Stop when ‖∇E‖∞ ≤ this × max(1, |E|).
    pub gradient_tolerance: f64,
    /// Stop when the relative decrease of E over one iteration is below this.
    pub value_tolerance: f64,
}

impl Default for LbfgsSettings {
    fn default() -> Self {
        LbfgsSettings {
            memory: 10,
            max_iterations: 100,
            gradient_tolerance: 1e-7,
            value_tolerance: 1e-9,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct LbfgsReport {
    pub iterations: usize,
    pub evaluations: usize,
    pub value: f64,
    pub converged: bool,
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Minimises `f` from `x` in place; `f(x, g)` returns E(x) and writes ∇E(x) into `g`
/// (E may be +∞ where it is undefined: the line search then backtracks).
pub fn minimise(
    x: &mut [f64],
    mut f: impl FnMut(&[f64], &mut [f64]) -> f64,
    settings: LbfgsSettings,
) -> LbfgsReport {
    let n = x.len();
    let mut g = vec![0.0; n];
    let mut value = f(x, &mut g);
    let mut evaluations = 1;
    let mut history: std::collections::VecDeque<(Vec<f64>, Vec<f64>, f64)> = Default::default();
    let (mut x_new, mut g_new, mut direction) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    let mut alpha = vec![0.0; settings.memory];
    for iteration in 0..settings.max_iterations {
        let g_max = g.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        if g_max <= settings.gradient_tolerance * value.abs().max(1.0) {
            return LbfgsReport {
                iterations: iteration,
                evaluations,
                value,
                converged: true,
            };
        }
        // Two-loop recursion: direction = −H ∇E.
        direction.copy_from_slice(&g);
        for (k, (s, y, rho)) in history.iter().enumerate().rev() {
            alpha[k] = rho * dot(s, &direction);
            direction
                .iter_mut()
                .zip(y)
                .for_each(|(d, y)| *d -= alpha[k] * y);
        }
        let gamma = history
            .back()
            .map_or(1.0 / g_max.max(f64::MIN_POSITIVE), |(s, y, _)| {
                dot(s, y) / dot(y, y)
            });
        direction.iter_mut().for_each(|d| *d *= gamma);
        for (k, (s, y, rho)) in history.iter().enumerate() {
            let beta = rho * dot(y, &direction);
            direction
                .iter_mut()
                .zip(s)
                .for_each(|(d, s)| *d += (alpha[k] - beta) * s);
        }
        direction.iter_mut().for_each(|d| *d = -*d);
        let mut slope = dot(&g, &direction);
        if slope >= 0.0 {
            // Not a descent direction (curvature lost): restart from steepest descent.
            history.clear();
            direction
                .iter_mut()
                .zip(&g)
                .for_each(|(d, g)| *d = -g / g_max);
            slope = dot(&g, &direction);
        }
        let mut step = 1.0;
        let mut accepted = None;
        for _ in 0..40 {
            x_new
                .iter_mut()
                .zip(x.iter())
                .zip(&direction)
                .for_each(|((n, x), d)| *n = x + step * d);
            let v = f(&x_new, &mut g_new);
            evaluations += 1;
            if v.is_finite() && v <= value + 1e-4 * step * slope {
                accepted = Some(v);
                break;
            }
            step *= 0.5;
        }
        let Some(v) = accepted else {
            return LbfgsReport {
                iterations: iteration,
                evaluations,
                value,
                converged: false,
            };
        };
        let s: Vec<f64> = x_new.iter().zip(x.iter()).map(|(a, b)| a - b).collect();
        let y: Vec<f64> = g_new.iter().zip(&g).map(|(a, b)| a - b).collect();
        let sy = dot(&s, &y);
        if sy > 1e-12 * dot(&s, &s).sqrt() * dot(&y, &y).sqrt() {
            if history.len() == settings.memory {
                history.pop_front();
            }
            history.push_back((s, y, 1.0 / sy));
        }
        x.copy_from_slice(&x_new);
        g.copy_from_slice(&g_new);
        let decrease = (value - v) / value.abs().max(f64::MIN_POSITIVE);
        value = v;
        if decrease < settings.value_tolerance {
            return LbfgsReport {
                iterations: iteration + 1,
                evaluations,
                value,
                converged: true,
            };
        }
    }
    LbfgsReport {
        iterations: settings.max_iterations,
        evaluations,
        value,
        converged: false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The Rosenbrock function's minimum (1, 1) from the classic start (−1.2, 1).
    #[test]
    fn minimises_rosenbrock() {
        let mut x = vec![-1.2, 1.0];
        let report = minimise(
            &mut x,
            |x, g| {
                let (a, b) = (x[0], x[1]);
                g[0] = -2.0 * (1.0 - a) - 400.0 * a * (b - a * a);
                g[1] = 200.0 * (b - a * a);
                (1.0 - a).powi(2) + 100.0 * (b - a * a).powi(2)
            },
            LbfgsSettings {
                max_iterations: 500,
                value_tolerance: 0.0,
                gradient_tolerance: 1e-10,
                ..Default::default()
            },
        );
        assert!(report.converged, "{report:?}");
        assert!(
            (x[0] - 1.0).abs() < 1e-6 && (x[1] - 1.0).abs() < 1e-6,
            "{x:?}"
        );
    }
}
