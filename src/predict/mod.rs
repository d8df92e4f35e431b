//! Difficult-intubation prediction (thesis 4.3.3–4.4): random forests with out-of-bag
//! permutation-importance feature selection, the three threshold methods, and the evaluation
//! protocol of repeated stratified partitions for the two scenarios of the results chapter.
//!
//! - [`forest`]: CART random forest with the entropy criterion (our own implementation; why is
//!   documented there) and permutation importance;
//! - [`roc`]: ROC, AUC, thresholds (eq. 4.5, distance to (0,1), Youden), mean ROC, intervals;
//! - [`split`]: stratified train/test partitions and folds;
//! - [`cohort`]: the features CSV with easy/intermediate/difficult labels and the scenarios;
//! - [`protocol`]: the training pipeline and the R-partition evaluation;
//! - [`refit`]: the morphometry features with their PCA refitted inside every training set;
//! - [`demo`]: the synthetic demo cohort with a known signal;
//! - [`histogram`]: per-class feature histograms (figure 4.6) for the Models screen;
//! - [`model`]: the stored, versioned difficulty model with its model-card facts;
//! - [`svm`] and [`mallampati`]: the Mallampati classifier of chapter 3 (linear-SVM RFE, RBF
//!   SVMs one-against-one, majority vote, leave-one-subject-out);
//! - [`demo_shapes`]: synthetic demo patients as landmark shapes, for the whole chain;
//! - [`service`]: training on and predicting for the stored cohort (the store, the
//!   morphometry features and the classifier meet there and nowhere else);
//! - [`bench`]: timing figures for `airway-booth bench predict`.
//!
//! Pure computation apart from reading cohorts and reading/writing models, and [`service`],
//! which reads the store; the CLI lives in `crate::cli::predict` and `crate::cli::train`.

pub mod bench;
pub mod cohort;
pub mod demo;
pub mod demo_shapes;
pub mod forest;
pub mod histogram;
pub mod leakage;
pub mod mallampati;
pub mod model;
pub mod protocol;
pub mod refit;
pub mod roc;
pub mod service;
pub mod split;
pub mod stored_depth;
pub mod svm;
