//! The single integration-test binary: one module per area, so the application links once.

mod annotation;
mod annotation_ui;
mod auth;
mod auth_ui;
mod booth;
mod booth_restart;
mod calibration;
mod capture;
mod cli;
mod ground_truth;
mod ground_truth_ui;
mod predict;
mod provenance;
mod recon;
mod scan_compare;
mod scores;
mod store;
mod train;
mod ui;
mod ui_provenance;
mod viewer;
mod vision;
