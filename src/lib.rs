//! airway-booth: a preoperative airway assessment booth.
//!
//! Anesthesia staff photograph and scan a patient's face and neck in a guided protocol; the
//! application landmarks the face live, predicts the difficulty of tracheal intubation and keeps
//! patients, captures, landmarks and the intubation ground truth in SQLite. The method follows
//! the EPFL thesis described in `docs/architecture.md`, which maps every module to its chapter.

pub mod booth;
pub mod capture;
pub mod cli;
pub mod domain;
pub mod morphometry;
pub mod predict;
pub mod protocol;
pub mod recon;
pub mod register;
pub mod store;
pub mod ui;
pub mod vision;
