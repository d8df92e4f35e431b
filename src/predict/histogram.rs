//! Per-class histograms of one feature (thesis figure 4.6), for the Models screen: how the
//! easy, intermediate and difficult patients of a cohort distribute along a selected feature.

use super::cohort::DifficultyLabel;

/// Histograms of one feature for the easy, intermediate and difficult patients over common
/// bins, each normalised to unit area so that the 60 difficult patients of a thesis-sized
/// cohort compare with the 561 easy ones (figure 4.6 shows densities for the same reason).
#[derive(Debug, Clone, PartialEq)]
pub struct ClassHistograms {
    pub low: f64,
    pub width: f64,
    /// Per class, the density of each bin (count / (class size · bin width)).
    pub density: [Vec<f64>; 3],
    /// Patients per class with a finite value.
    pub counts: [usize; 3],
}

impl ClassHistograms {
    /// `None` when no value is finite. A constant feature gets one bin of unit width.
    pub fn of(values: &[f64], labels: &[DifficultyLabel], bins: usize) -> Option<Self> {
        let finite = || values.iter().zip(labels).filter(|(v, _)| v.is_finite());
        let low = finite().map(|(v, _)| *v).reduce(f64::min)?;
        let high = finite().map(|(v, _)| *v).reduce(f64::max)?;
        let (bins, width) = if high > low {
            (bins.max(1), (high - low) / bins.max(1) as f64)
        } else {
            (1, 1.0)
        };
        let mut counts_per_bin = [vec![0usize; bins], vec![0usize; bins], vec![0usize; bins]];
        let mut counts = [0usize; 3];
        for (&value, &label) in finite() {
            let class = label.index();
            let bin = (((value - low) / width) as usize).min(bins - 1);
            counts_per_bin[class][bin] += 1;
            counts[class] += 1;
        }
        let density = std::array::from_fn(|class| {
            counts_per_bin[class]
                .iter()
                .map(|&n| match counts[class] {
                    0 => 0.0,
                    total => n as f64 / (total as f64 * width),
                })
                .collect()
        });
        Some(ClassHistograms {
            low,
            width,
            density,
            counts,
        })
    }

    /// Centre of bin `bin`.
    pub fn centre(&self, bin: usize) -> f64 {
        self.low + (bin as f64 + 0.5) * self.width
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use DifficultyLabel::{Difficult, Easy, Intermediate};

    #[test]
    fn class_histograms_have_unit_area_per_class_over_common_bins() {
        let values = [0.0, 1.0, 2.0, 3.0, 4.0, 4.0, f64::NAN, 2.0];
        let labels = [
            Easy,
            Easy,
            Easy,
            Difficult,
            Difficult,
            Difficult,
            Intermediate,
            Intermediate,
        ];
        let h = ClassHistograms::of(&values, &labels, 4).unwrap();
        assert_eq!(h.counts, [3, 1, 3]);
        assert_eq!(h.width, 1.0);
        for class in 0..3 {
            let area: f64 = h.density[class].iter().map(|d| d * h.width).sum();
            assert!((area - 1.0).abs() < 1e-12, "class {class}: area {area}");
        }
        // The maximum falls into the last bin, not past it.
        assert_eq!(h.density[2], vec![0.0, 0.0, 0.0, 1.0]);
        assert_eq!(h.centre(0), 0.5);
    }

    #[test]
    fn histograms_of_no_finite_value_or_a_constant_feature() {
        assert!(ClassHistograms::of(&[f64::NAN], &[Easy], 5).is_none());
        let h = ClassHistograms::of(&[2.0, 2.0], &[Easy, Difficult], 5).unwrap();
        assert_eq!(h.density, [vec![1.0], vec![0.0], vec![1.0]]);
    }
}
