//! Integration tests of the vision engine: one file per part (geometry, detection, landmarks).
mod geometry;
mod detect;
mod ert;
