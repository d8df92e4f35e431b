//! K-fold cross-validation of the ERT trainer split by subject: every image of one person is
//! in the same fold, so a model is never tested on a face it was trained on (photographs of one
//! person are far more alike than those of two, and would flatter the error). Each fold's
//! model is trained on the other folds only; the held-out errors are pooled into one
//! [`ErrorReport`] (mean pixel and inter-ocular-normalised errors, per point, cumulative error
//! distribution as in thesis figs. 4.4/4.5) beside the per-fold means.

use std::collections::BTreeMap;
use std::sync::atomic::AtomicBool;

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::ert_train::{train_with, TrainError, TrainOptions, TrainProgress, TrainingImage};
use super::landmark_error::{ErrorAccumulator, ErrorReport};

/// Why a cross-validation cannot run.
#[derive(Debug, thiserror::Error)]
pub enum CvError {
    #[error(
        "{folds}-fold cross-validation needs at least {folds} subjects; the set has {subjects}"
    )]
    TooFewSubjects { folds: usize, subjects: usize },
    #[error("cross-validation needs at least 2 folds, not {0}")]
    TooFewFolds(usize),
    #[error("{images} images but {subjects} subject labels")]
    LabelCount { images: usize, subjects: usize },
    #[error("fold {fold}: {source}")]
    Train { fold: usize, source: TrainError },
}

/// Held-out results of one fold.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FoldResult {
    pub subjects: Vec<String>,
    pub test_objects: usize,
    pub mean_error_px: f64,
    pub mean_error_interocular: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CvReport {
    pub folds: Vec<FoldResult>,
    /// Every held-out object of every fold.
    pub pooled: ErrorReport,
}

/// Assigns subjects to `k` folds: shuffled with `seed`, then dealt round-robin, so fold sizes
/// differ by at most one subject.
pub fn subject_folds(subjects: &[String], k: usize, seed: u64) -> BTreeMap<String, usize> {
    let mut unique: Vec<&String> = subjects
        .iter()
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    unique.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    unique
        .into_iter()
        .enumerate()
        .map(|(i, s)| (s.clone(), i % k))
        .collect()
}

/// Cross-validates `options` on `images`, `subjects[i]` naming the person in image `i`;
/// `progress` gets (fold, the fold's training progress).
pub fn cross_validate(
    images: &[TrainingImage],
    subjects: &[String],
    k: usize,
    seed: u64,
    eyes: Option<(usize, usize)>,
    options: &TrainOptions,
    cancel: &AtomicBool,
    progress: &mut (dyn FnMut(usize, &TrainProgress) + Send),
) -> Result<CvReport, CvError> {
    if k < 2 {
        return Err(CvError::TooFewFolds(k));
    }
    if images.len() != subjects.len() {
        return Err(CvError::LabelCount {
            images: images.len(),
            subjects: subjects.len(),
        });
    }
    let folds = subject_folds(subjects, k, seed);
    if folds.len() < k {
        return Err(CvError::TooFewSubjects {
            folds: k,
            subjects: folds.len(),
        });
    }
    let num_parts = images
        .iter()
        .flat_map(|i| &i.objects)
        .map(|o| o.parts.len())
        .next()
        .unwrap_or(0);
    let mut pooled = ErrorAccumulator::new(num_parts, eyes);
    let mut pooled_objects = 0;
    let mut results = Vec::with_capacity(k);
    for fold in 0..k {
        let in_fold = |i: usize| folds[&subjects[i]] == fold;
        let train: Vec<TrainingImage> = (0..images.len())
            .filter(|&i| !in_fold(i))
            .map(|i| images[i].clone())
            .collect();
        let model = train_with(&train, options, cancel, &mut |p| progress(fold, p))
            .map_err(|source| CvError::Train { fold, source })?;
        let mut acc = ErrorAccumulator::new(num_parts, eyes);
        let mut objects = 0;
        for i in (0..images.len()).filter(|&i| in_fold(i)) {
            for object in &images[i].objects {
                let fit = model.fit(&images[i].image, object.rect);
                let points: Vec<[f64; 2]> = fit
                    .rounded()
                    .iter()
                    .map(|p| [p[0] as f64, p[1] as f64])
                    .collect();
                if acc.add(&points, &object.parts) {
                    pooled.add(&points, &object.parts);
                    objects += 1;
                }
            }
        }
        pooled_objects += objects;
        let report = acc.report(objects);
        results.push(FoldResult {
            subjects: folds
                .iter()
                .filter(|(_, &f)| f == fold)
                .map(|(s, _)| s.clone())
                .collect(),
            test_objects: objects,
            mean_error_px: report.mean_error_px,
            mean_error_interocular: report.mean_error_interocular,
        });
    }
    Ok(CvReport {
        folds: results,
        pooled: pooled.report(pooled_objects),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::detect::DlibRect;
    use crate::vision::ert_train::TrainingObject;
    use image::GrayImage;

    #[test]
    fn subjects_stay_in_one_fold_and_folds_are_balanced() {
        let subjects: Vec<String> = (0..23).map(|i| format!("s{}", i % 7)).collect();
        let folds = subject_folds(&subjects, 3, 9);
        assert_eq!(folds.len(), 7);
        let mut sizes = [0; 3];
        for f in folds.values() {
            sizes[*f] += 1;
        }
        assert!(
            sizes.iter().max().unwrap() - sizes.iter().min().unwrap() <= 1,
            "{sizes:?}"
        );
        assert_eq!(subject_folds(&subjects, 3, 9), folds);
    }

    /// Each subject's images show a bright dot at a subject-specific place; with every fold
    /// trained apart, each held-out object is predicted once and only by a model that never
    /// saw its subject.
    #[test]
    fn every_object_is_held_out_once() {
        let mut images = Vec::new();
        let mut subjects = Vec::new();
        for s in 0..6 {
            for r in 0..3 {
                let (x, y) = (20.0 + 3.0 * s as f64 + r as f64, 30.0);
                let image = GrayImage::from_fn(64, 64, |px, py| {
                    image::Luma([if (f64::from(px) - x).hypot(f64::from(py) - y) < 3.0 {
                        250
                    } else {
                        30
                    }])
                });
                images.push(TrainingImage {
                    name: format!("{s}-{r}"),
                    image,
                    objects: vec![TrainingObject {
                        rect: DlibRect {
                            left: 8,
                            top: 8,
                            right: 56,
                            bottom: 56,
                        },
                        parts: vec![Some([x, y]), Some([x + 10.0, y + 10.0])],
                    }],
                });
                subjects.push(format!("subject {s}"));
            }
        }
        let options = TrainOptions {
            cascade_depth: 2,
            num_trees_per_cascade_level: 5,
            tree_depth: 2,
            oversampling_amount: 4,
            feature_pool_size: 50,
            ..TrainOptions::default()
        };
        let mut calls = 0;
        let report = cross_validate(
            &images,
            &subjects,
            3,
            1,
            Some((0, 1)),
            &options,
            &AtomicBool::new(false),
            &mut |_, _| calls += 1,
        )
        .unwrap();
        assert_eq!(report.folds.len(), 3);
        assert_eq!(
            report.folds.iter().map(|f| f.test_objects).sum::<usize>(),
            18
        );
        assert_eq!(report.pooled.objects, 18);
        assert_eq!(report.pooled.ced.len(), 18);
        assert_eq!(calls, 3 * 10);
        let all: Vec<&String> = report.folds.iter().flat_map(|f| &f.subjects).collect();
        assert_eq!(all.len(), 6);
        let too_many = cross_validate(
            &images,
            &subjects,
            7,
            1,
            None,
            &options,
            &AtomicBool::new(false),
            &mut |_, _| {},
        );
        assert!(matches!(
            too_many,
            Err(CvError::TooFewSubjects {
                folds: 7,
                subjects: 6
            })
        ));
    }
}
