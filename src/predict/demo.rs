//! Synthetic demo cohort: seeded, with the class proportions of thesis Table 4.1c (561 easy,
//! 345 intermediate, 60 difficult of 966 patients) and a known signal, so that the protocol can
//! be run and tested before any real ground truth exists — and so that what it should find is
//! known analytically. Everything written from it carries [`DEMO_BANNER`].
//!
//! Generating model: `informative` features are independent unit-variance Gaussians whose mean is
//! 0 for *easy*, `intermediate_shift · effect_size` for *intermediate* and `effect_size` for
//! *difficult* patients; `noise` further features are N(0, 1) for everybody. All class means lie
//! on one line, so the likelihood ratio of *difficult* against either control class is monotone
//! in the sum of the informative features, and the best achievable AUC follows in closed form
//! (see [`DemoCohortSpec::bayes_auc`]).

use std::fmt::Write as _;

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::cohort::{DifficultyLabel, Scenario, DEMO_BANNER};

/// Thesis Table 4.1c: easy, intermediate, difficult patients among the 966 used.
pub const THESIS_CLASS_COUNTS: [usize; 3] = [561, 345, 60];

#[derive(Debug, Clone, PartialEq)]
pub struct DemoCohortSpec {
    pub patients: usize,
    pub informative: usize,
    pub noise: usize,
    /// Mean shift of each informative feature between *easy* and *difficult*, in standard
    /// deviations (d′).
    pub effect_size: f64,
    /// Where *intermediate* patients sit between *easy* (0) and *difficult* (1).
    pub intermediate_shift: f64,
    pub seed: u64,
}

impl Default for DemoCohortSpec {
    /// 966 patients like the thesis; 6 informative features of d′ = 0.5 (a best AUC of 0.86 for
    /// easy vs difficult, close to the thesis' 0.81) among 40.
    fn default() -> Self {
        Self {
            patients: 966,
            informative: 6,
            noise: 34,
            effect_size: 0.5,
            intermediate_shift: 0.25,
            seed: 1,
        }
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DemoError {
    #[error("a demo cohort needs at least {minimum} patients to hold every class, {requested} requested")]
    TooFewPatients { requested: usize, minimum: usize },
    #[error("a demo cohort needs at least one informative feature")]
    NoInformativeFeature,
    #[error("demo cohort parameter {name} = {value} is not a finite number in its range")]
    BadParameter { name: &'static str, value: f64 },
    #[error("a demo cohort of {requested} patients × {features} features is larger than the {limit}-cell limit")]
    TooLarge {
        requested: usize,
        features: usize,
        limit: usize,
    },
}

/// Largest demo cohort generated (cells), keeping the text file under a few hundred megabytes.
pub const MAX_DEMO_CELLS: usize = 20_000_000;

/// Standard normal cumulative distribution Φ(x), from the complementary error function
/// (Chebyshev fit of Numerical Recipes' `erfcc`, relative error below 1.2·10⁻⁷).
pub fn normal_cdf(x: f64) -> f64 {
    let z = x.abs() / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.5 * z);
    let polynomial = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let erfc = t * polynomial.exp();
    if x >= 0.0 {
        1.0 - 0.5 * erfc
    } else {
        0.5 * erfc
    }
}

/// Class counts for `patients` in the proportions of Table 4.1c (largest remainder).
pub fn thesis_class_counts(patients: usize) -> [usize; 3] {
    let total: usize = THESIS_CLASS_COUNTS.iter().sum();
    let exact = THESIS_CLASS_COUNTS.map(|c| c as f64 * patients as f64 / total as f64);
    let mut counts = exact.map(|e| e.floor() as usize);
    let mut order = [0, 1, 2];
    order.sort_by(|&a, &b| (exact[b] - exact[b].floor()).total_cmp(&(exact[a] - exact[a].floor())));
    let missing = patients - counts.iter().sum::<usize>();
    for &class in order.iter().take(missing) {
        counts[class] += 1;
    }
    counts
}

/// A generated cohort, ready to be written as CSV.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoCohort {
    pub spec: DemoCohortSpec,
    pub ids: Vec<String>,
    pub labels: Vec<DifficultyLabel>,
    pub feature_names: Vec<String>,
    /// Row-major, `ids.len() × feature_names.len()`.
    pub values: Vec<f64>,
}

impl DemoCohortSpec {
    fn validate(&self) -> Result<(), DemoError> {
        let minimum = THESIS_CLASS_COUNTS
            .iter()
            .sum::<usize>()
            .div_ceil(THESIS_CLASS_COUNTS[2]);
        if self.patients < minimum {
            return Err(DemoError::TooFewPatients {
                requested: self.patients,
                minimum,
            });
        }
        if self.informative == 0 {
            return Err(DemoError::NoInformativeFeature);
        }
        let features = self.informative + self.noise;
        if self.patients.saturating_mul(features) > MAX_DEMO_CELLS {
            return Err(DemoError::TooLarge {
                requested: self.patients,
                features,
                limit: MAX_DEMO_CELLS,
            });
        }
        if !self.effect_size.is_finite() || self.effect_size < 0.0 {
            return Err(DemoError::BadParameter {
                name: "effect_size",
                value: self.effect_size,
            });
        }
        if !(0.0..=1.0).contains(&self.intermediate_shift) {
            return Err(DemoError::BadParameter {
                name: "intermediate_shift",
                value: self.intermediate_shift,
            });
        }
        Ok(())
    }

    /// Best AUC any classifier can reach on the scenario (the population AUC of the sum of the
    /// informative features): with m features of shift d′ the sum separates *difficult* from a
    /// control class shifted by s·d′ with d′√m·(1−s), and the AUC of two unit-variance Gaussians
    /// at separation Δ is Φ(Δ/√2). In the real-world scenario the control class is the
    /// easy/intermediate mixture, so the AUC is their count-weighted mean.
    pub fn bayes_auc(&self, scenario: Scenario) -> f64 {
        self.auc_with_features(scenario, self.informative)
    }

    /// Best AUC from a single informative feature (a lower bound for any learner that combines
    /// several of them).
    pub fn single_feature_auc(&self, scenario: Scenario) -> f64 {
        self.auc_with_features(scenario, 1)
    }

    fn auc_with_features(&self, scenario: Scenario, m: usize) -> f64 {
        let separation = |shift: f64| {
            normal_cdf(
                self.effect_size * (m as f64).sqrt() * (1.0 - shift) / std::f64::consts::SQRT_2,
            )
        };
        let [easy, intermediate, _] = thesis_class_counts(self.patients);
        match scenario {
            Scenario::EasyVsDifficult => separation(0.0),
            Scenario::RealWorld => {
                (easy as f64 * separation(0.0)
                    + intermediate as f64 * separation(self.intermediate_shift))
                    / (easy + intermediate) as f64
            }
        }
    }

    pub fn generate(&self) -> Result<DemoCohort, DemoError> {
        self.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let labels = thesis_labels(self.patients, &mut rng);
        let n_features = self.informative + self.noise;
        let mut values = Vec::with_capacity(self.patients * n_features);
        for label in &labels {
            let mean = match label {
                DifficultyLabel::Easy => 0.0,
                DifficultyLabel::Intermediate => self.intermediate_shift * self.effect_size,
                DifficultyLabel::Difficult => self.effect_size,
            };
            for feature in 0..n_features {
                let shift = if feature < self.informative {
                    mean
                } else {
                    0.0
                };
                values.push(shift + standard_normal(&mut rng));
            }
        }
        let width = self.patients.to_string().len().max(4);
        Ok(DemoCohort {
            spec: self.clone(),
            ids: (1..=self.patients)
                .map(|i| format!("DEMO-{i:0width$}"))
                .collect(),
            labels,
            feature_names: (1..=self.informative)
                .map(|i| format!("informative_{i:02}"))
                .chain((1..=self.noise).map(|i| format!("noise_{i:02}")))
                .collect(),
            values,
        })
    }
}

/// `patients` labels in the thesis' class proportions (Table 4.1c), in random order.
pub(crate) fn thesis_labels(patients: usize, rng: &mut impl Rng) -> Vec<DifficultyLabel> {
    let mut labels: Vec<DifficultyLabel> = DifficultyLabel::ALL
        .iter()
        .zip(thesis_class_counts(patients))
        .flat_map(|(&l, n)| std::iter::repeat_n(l, n))
        .collect();
    labels.shuffle(rng);
    labels
}

/// Box–Muller transform of two uniform draws.
pub(crate) fn standard_normal(rng: &mut impl Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // in (0, 1], so the logarithm is finite
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

impl DemoCohort {
    /// The cohort as CSV (columns `id`, `label`, then the features), headed by comment lines
    /// with the demo banner, the generating parameters and the analytic AUCs.
    pub fn to_csv(&self) -> String {
        let spec = &self.spec;
        let mut out = String::new();
        let _ = writeln!(out, "# {DEMO_BANNER}");
        let _ = writeln!(
            out,
            "# airway-booth demo-cohort: seed {}, {} patients (Table 4.1c proportions), {} informative features (d' = {}, intermediate at {} of it), {} noise features",
            spec.seed, spec.patients, spec.informative, spec.effect_size, spec.intermediate_shift, spec.noise
        );
        for scenario in Scenario::BOTH {
            let _ = writeln!(
                out,
                "# best achievable AUC {}: {:.4} (one informative feature alone: {:.4})",
                scenario.as_str(),
                spec.bayes_auc(scenario),
                spec.single_feature_auc(scenario)
            );
        }
        let _ = writeln!(out, "id,label,{}", self.feature_names.join(","));
        let width = self.feature_names.len();
        for (row, (id, label)) in self.ids.iter().zip(&self.labels).enumerate() {
            let _ = write!(out, "{id},{}", label.as_str());
            for value in &self.values[row * width..(row + 1) * width] {
                let _ = write!(out, ",{value:.6}");
            }
            out.push('\n');
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::predict::cohort::Cohort;

    #[test]
    fn normal_cdf_matches_tabulated_values() {
        // Φ(0) = 0.5, Φ(1) = 0.841345, Φ(1.96) = 0.975002, Φ(−2) = 0.022750.
        assert!((normal_cdf(0.0) - 0.5).abs() < 1e-7);
        assert!((normal_cdf(1.0) - 0.841_344_7).abs() < 1e-6);
        assert!((normal_cdf(1.96) - 0.975_002_1).abs() < 1e-6);
        assert!((normal_cdf(-2.0) - 0.022_750_1).abs() < 1e-6);
    }

    #[test]
    fn class_counts_follow_table_4_1c() {
        assert_eq!(thesis_class_counts(966), [561, 345, 60]);
        let counts = thesis_class_counts(100);
        assert_eq!(counts.iter().sum::<usize>(), 100);
        assert_eq!(counts, [58, 36, 6]);
    }

    #[test]
    fn generated_cohort_has_the_designed_means_and_reads_back_as_demo() {
        let spec = DemoCohortSpec {
            patients: 3000,
            informative: 2,
            noise: 1,
            effect_size: 1.0,
            ..Default::default()
        };
        let demo = spec.generate().unwrap();
        let cohort = Cohort::parse(&demo.to_csv(), "demo.csv", "id", "label").unwrap();
        assert!(cohort.demo);
        assert_eq!(cohort.label_counts(), thesis_class_counts(3000));
        // Class means of informative_01: 0 (easy, n≈1742), 0.25 (intermediate), 1 (difficult,
        // n≈186); with unit variance the standard error is ≤ 1/√186 ≈ 0.073, tolerance 4 SE.
        for (label, expected) in [
            (DifficultyLabel::Easy, 0.0),
            (DifficultyLabel::Intermediate, 0.25),
            (DifficultyLabel::Difficult, 1.0),
        ] {
            let values: Vec<f64> = (0..cohort.ids.len())
                .filter(|&r| cohort.labels[r] == label)
                .map(|r| cohort.features.value(r, 0))
                .collect();
            let mean = values.iter().sum::<f64>() / values.len() as f64;
            let tolerance = 4.0 / (values.len() as f64).sqrt();
            assert!((mean - expected).abs() < tolerance, "{label:?}: {mean}");
        }
        assert_eq!(spec.generate().unwrap(), demo, "same seed, same cohort");
    }

    #[test]
    fn analytic_aucs() {
        let spec = DemoCohortSpec {
            informative: 4,
            effect_size: 1.0,
            intermediate_shift: 0.5,
            ..Default::default()
        };
        // Φ(1·2/√2) = Φ(1.4142) = 0.92135; one feature: Φ(0.7071) = 0.76025.
        assert!((spec.bayes_auc(Scenario::EasyVsDifficult) - 0.921_35).abs() < 1e-4);
        assert!((spec.single_feature_auc(Scenario::EasyVsDifficult) - 0.760_25).abs() < 1e-4);
        // Real world: (561·Φ(1.4142) + 345·Φ(0.7071)) / 906.
        let expected = (561.0 * 0.921_35 + 345.0 * 0.760_25) / 906.0;
        assert!((spec.bayes_auc(Scenario::RealWorld) - expected).abs() < 1e-4);
    }

    #[test]
    fn invalid_specs_are_rejected() {
        assert!(matches!(
            DemoCohortSpec {
                patients: 10,
                ..Default::default()
            }
            .generate(),
            Err(DemoError::TooFewPatients { .. })
        ));
        assert!(matches!(
            DemoCohortSpec {
                informative: 0,
                ..Default::default()
            }
            .generate(),
            Err(DemoError::NoInformativeFeature)
        ));
        assert!(matches!(
            DemoCohortSpec {
                effect_size: f64::NAN,
                ..Default::default()
            }
            .generate(),
            Err(DemoError::BadParameter {
                name: "effect_size",
                ..
            })
        ));
    }
}
