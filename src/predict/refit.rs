//! The morphometry features of a cohort of landmarked consultations as a [`FeatureSource`]:
//! every training set the evaluation protocol forms (each 80 % partition of thesis 4.4.2 and
//! each cross-validation fold of 4.3.3 inside it) gets its own [`FeatureExtractor`] fit — the
//! Procrustes shape PCA of eq. 4.2 per template and the oral-cavity texture PCA of 4.3.2 — which
//! is then applied, unchanged, to the patients held out of that set.
//!
//! The columns follow the whole-cohort decision of which features the cohort supports
//! (`predict::service`, [`super::service::FEATURE_COVERAGE`]): a model-free feature kept there
//! is a column of every fit; a fitted model's coefficients are columns as many as that fit
//! keeps (a training set may retain one shape mode more or less than another). A column some
//! training patient lacks is dropped from that fit; a held-out patient lacking a column gets
//! the training patients' median, so nothing of the held-out patients enters any fit.

use super::forest::FeatureMatrix;
use super::protocol::{FeatureSource, ProtocolError};
use crate::morphometry::{ConsultationShapes, ExtractorConfig, FeatureExtractor, FeatureSetId};

/// A cohort's landmarked consultations whose feature models are fitted per training set.
#[derive(Debug, Clone)]
pub struct RefittedFeatures {
    /// One per cohort row.
    shapes: Vec<ConsultationShapes>,
    set: FeatureSetId,
    config: ExtractorConfig,
    /// Feature names the whole-cohort fit kept.
    kept: Vec<String>,
}

/// The coefficients of one fitted model: `step.shape_pc` of `step.shape_pc03`.
fn family(name: &str) -> Option<&str> {
    let at = name.rfind("_pc")?;
    let digits = &name[at + 3..];
    (!digits.is_empty() && digits.bytes().all(|b| b.is_ascii_digit())).then(|| &name[..at + 3])
}

fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => values[n / 2],
        _ => (values[n / 2 - 1] + values[n / 2]) / 2.0,
    }
}

impl RefittedFeatures {
    /// `shapes` are the cohort's rows in order; `kept` the feature names the cohort supports.
    pub fn new(
        shapes: Vec<ConsultationShapes>,
        set: FeatureSetId,
        config: ExtractorConfig,
        kept: &[String],
    ) -> Self {
        Self {
            shapes,
            set,
            config,
            kept: kept.to_vec(),
        }
    }

    pub fn len(&self) -> usize {
        self.shapes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.shapes.is_empty()
    }

    fn wanted(&self, name: &str) -> bool {
        self.kept.iter().any(|k| k == name)
            || family(name).is_some_and(|f| self.kept.iter().any(|k| family(k) == Some(f)))
    }

    fn rows<'a>(&'a self, rows: &[usize]) -> Result<Vec<&'a ConsultationShapes>, ProtocolError> {
        rows.iter()
            .map(|&row| {
                self.shapes.get(row).ok_or_else(|| {
                    ProtocolError::Features(format!(
                        "row {row} of a cohort of {} consultations",
                        self.shapes.len()
                    ))
                })
            })
            .collect()
    }
}

impl FeatureSource for RefittedFeatures {
    fn fit_apply(
        &self,
        fit: &[usize],
        apply: &[usize],
    ) -> Result<(FeatureMatrix, FeatureMatrix), ProtocolError> {
        let training = self.rows(fit)?;
        let held_out = self.rows(apply)?;
        let extractor = FeatureExtractor::fit(&training, self.set, &self.config)
            .map_err(|e| ProtocolError::Features(e.to_string()))?;
        let fit_vectors: Vec<_> = training.iter().map(|s| extractor.extract(s)).collect();
        let apply_vectors: Vec<_> = held_out.iter().map(|s| extractor.extract(s)).collect();
        let names: Vec<String> = extractor
            .feature_names()
            .into_iter()
            .filter(|name| self.wanted(name))
            .filter(|name| {
                fit_vectors
                    .iter()
                    .all(|v| v.values.get(name).is_some_and(|x| x.is_finite()))
            })
            .collect();
        if names.is_empty() {
            return Err(ProtocolError::Features(format!(
                "no feature of the {} set is computable for all {} training consultations",
                self.set,
                fit.len()
            )));
        }
        let mut fit_columns = Vec::with_capacity(names.len());
        let mut apply_columns = Vec::with_capacity(names.len());
        for name in &names {
            let column: Vec<f64> = fit_vectors.iter().map(|v| v.values[name]).collect();
            let fallback = median(&mut column.clone());
            apply_columns.push(
                apply_vectors
                    .iter()
                    .map(|v| {
                        v.values
                            .get(name)
                            .copied()
                            .filter(|x| x.is_finite())
                            .unwrap_or(fallback)
                    })
                    .collect(),
            );
            fit_columns.push(column);
        }
        Ok((
            FeatureMatrix::from_columns(names.clone(), fit_columns)?,
            FeatureMatrix::from_columns(names, apply_columns)?,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::predict::demo_shapes::DemoShapeSpec;

    #[test]
    fn coefficient_families_are_recognised() {
        assert_eq!(
            family("frontal_neutral.shape_pc03"),
            Some("frontal_neutral.shape_pc")
        );
        assert_eq!(
            family("frontal_tongue_out.texture_pc12"),
            Some("frontal_tongue_out.texture_pc")
        );
        assert_eq!(family("frontal_neutral.face_width/iod"), None);
        assert_eq!(family("x_pc"), None);
    }

    /// The held-out patients take no part in the fit: moving their landmarks anywhere leaves
    /// the training features bit-identical, and the held-out features follow the training
    /// fit (the same patient gets the same coefficients whoever else is held out).
    #[test]
    fn held_out_patients_do_not_shape_the_training_features() {
        let cohort = DemoShapeSpec {
            patients: 120,
            seed: 5,
            ..DemoShapeSpec::default()
        }
        .generate();
        let set = FeatureExtractor::choose_feature_set(&cohort.shapes);
        let whole =
            FeatureExtractor::fit(&cohort.shapes, set, &ExtractorConfig::default()).unwrap();
        let kept = whole.feature_names();
        assert!(kept.iter().any(|n| n.contains(".shape_pc")), "{kept:?}");
        let source = RefittedFeatures::new(
            cohort.shapes.clone(),
            set,
            ExtractorConfig::default(),
            &kept,
        );
        let fit: Vec<usize> = (0..90).collect();
        let apply: Vec<usize> = (90..120).collect();
        let (train, test) = source.fit_apply(&fit, &apply).unwrap();
        assert_eq!(train.names(), test.names());
        assert_eq!((train.n_samples(), test.n_samples()), (90, 30));

        // Distort the held-out faces (a non-rigid stretch of every point's height).
        let mut moved = cohort.shapes.clone();
        for shapes in &mut moved[90..] {
            for image in shapes.steps.values_mut() {
                let top = image
                    .points
                    .iter()
                    .map(|p| p.y)
                    .fold(f64::INFINITY, f64::min);
                for p in &mut image.points {
                    p.y += 0.005 * (p.y - top).powi(2);
                }
            }
        }
        let distorted = RefittedFeatures::new(moved, set, ExtractorConfig::default(), &kept);
        let (train_again, test_again) = distorted.fit_apply(&fit, &apply).unwrap();
        assert_eq!(
            train, train_again,
            "training features moved with the held-out ones"
        );
        assert_ne!(test, test_again);

        // Fitted on everyone, the same distortion would move the training features: the
        // check above can fail.
        let all: Vec<usize> = (0..120).collect();
        let (everyone, _) = source.fit_apply(&all, &[]).unwrap();
        let (everyone_moved, _) = distorted.fit_apply(&all, &[]).unwrap();
        let shape_column = everyone
            .names()
            .iter()
            .position(|n| n.contains(".shape_pc"))
            .unwrap();
        assert_ne!(
            everyone.column(shape_column)[..90],
            everyone_moved.column(shape_column)[..90]
        );
    }
}
