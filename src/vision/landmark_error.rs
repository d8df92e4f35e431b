//! Landmark errors of a shape predictor against annotations: the mean point-to-point error in
//! pixels (what dlib's `test_shape_predictor` returns without scales), the same normalised by
//! the inter-ocular distance — the distance between the outer eye corners of the annotation, the
//! 300-W convention (parts 36 and 45 of iBUG 68) — per point, and the cumulative error
//! distribution of the per-image normalised errors (thesis figs. 4.4/4.5).

use serde::Serialize;

/// Outer eye corners of the iBUG 68-point scheme (0-based: right eye's outer corner 36, left
/// eye's 45).
pub const IBUG68_OUTER_EYE_CORNERS: (usize, usize) = (36, 45);

/// Accumulated errors over objects.
#[derive(Debug, Clone, Default)]
pub struct ErrorAccumulator {
    eyes: Option<(usize, usize)>,
    per_point_px: Vec<(f64, u64)>,
    per_point_norm: Vec<(f64, u64)>,
    sum_px: f64,
    sum_norm: f64,
    count: u64,
    count_norm: u64,
    per_object_norm: Vec<f64>,
}

/// The summary printed by `landmarks test` and shown by the annotation workspace.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ErrorReport {
    pub objects: usize,
    pub points: u64,
    /// Mean over every annotated point of every object, in pixels.
    pub mean_error_px: f64,
    /// Mean of the point errors divided by their object's inter-ocular distance; `None` when
    /// no eye corners are defined or annotated.
    pub mean_error_interocular: Option<f64>,
    pub per_point_px: Vec<Option<f64>>,
    pub per_point_interocular: Vec<Option<f64>>,
    /// Per-object mean normalised errors, sorted (the cumulative error distribution: the
    /// fraction of objects with error ≤ `e` is the rank of `e` over the count).
    pub ced: Vec<f64>,
}

impl ErrorAccumulator {
    /// `eyes`: the parts whose annotated distance normalises the errors.
    pub fn new(num_parts: usize, eyes: Option<(usize, usize)>) -> Self {
        Self {
            eyes: eyes.filter(|&(a, b)| a < num_parts && b < num_parts && a != b),
            per_point_px: vec![(0.0, 0); num_parts],
            per_point_norm: vec![(0.0, 0); num_parts],
            ..Self::default()
        }
    }

    /// Adds one object: `predicted` points against `truth` (`None` where not annotated).
    /// Returns `false` (and adds nothing) when the point counts differ.
    pub fn add(&mut self, predicted: &[[f64; 2]], truth: &[Option<[f64; 2]>]) -> bool {
        if predicted.len() != truth.len() || truth.len() != self.per_point_px.len() {
            return false;
        }
        let iod = self.eyes.and_then(|(a, b)| match (truth[a], truth[b]) {
            (Some(p), Some(q)) => {
                let d = (p[0] - q[0]).hypot(p[1] - q[1]);
                (d > 0.0).then_some(d)
            }
            _ => None,
        });
        let (mut object_sum, mut object_count) = (0.0, 0u64);
        for (k, (p, t)) in predicted.iter().zip(truth).enumerate() {
            let Some(t) = t else { continue };
            let e = (p[0] - t[0]).hypot(p[1] - t[1]);
            self.sum_px += e;
            self.count += 1;
            self.per_point_px[k].0 += e;
            self.per_point_px[k].1 += 1;
            if let Some(iod) = iod {
                self.sum_norm += e / iod;
                self.count_norm += 1;
                self.per_point_norm[k].0 += e / iod;
                self.per_point_norm[k].1 += 1;
                object_sum += e / iod;
                object_count += 1;
            }
        }
        if object_count > 0 {
            self.per_object_norm.push(object_sum / object_count as f64);
        }
        true
    }

    pub fn report(&self, objects: usize) -> ErrorReport {
        let mean = |(s, n): &(f64, u64)| (*n > 0).then(|| s / *n as f64);
        let mut ced = self.per_object_norm.clone();
        ced.sort_by(f64::total_cmp);
        ErrorReport {
            objects,
            points: self.count,
            mean_error_px: if self.count > 0 {
                self.sum_px / self.count as f64
            } else {
                0.0
            },
            mean_error_interocular: (self.count_norm > 0)
                .then(|| self.sum_norm / self.count_norm as f64),
            per_point_px: self.per_point_px.iter().map(mean).collect(),
            per_point_interocular: self.per_point_norm.iter().map(mean).collect(),
            ced,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_by_hand() {
        // Two parts, eyes = (0, 1) at distance 10. Errors 3-4-5 → 5 px and 0 px.
        let mut acc = ErrorAccumulator::new(2, Some((0, 1)));
        assert!(acc.add(
            &[[3.0, 4.0], [10.0, 0.0]],
            &[Some([0.0, 0.0]), Some([10.0, 0.0])]
        ));
        // A second object with part 1 missing: no normalisation (eye missing), 1 px error.
        assert!(acc.add(&[[1.0, 0.0], [50.0, 50.0]], &[Some([0.0, 0.0]), None]));
        assert!(!acc.add(&[[0.0, 0.0]], &[Some([0.0, 0.0])]));
        let r = acc.report(2);
        assert_eq!(r.points, 3);
        assert!((r.mean_error_px - 2.0).abs() < 1e-12);
        assert!((r.mean_error_interocular.unwrap() - 0.25).abs() < 1e-12);
        assert_eq!(r.per_point_px, vec![Some(3.0), Some(0.0)]);
        assert_eq!(r.ced, vec![0.25]);
    }
}
