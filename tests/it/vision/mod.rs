//! Integration tests of the vision engine: one file per part (geometry, detection, landmarks).
mod detect;
mod ert;
mod ert_train;
mod geometry;
