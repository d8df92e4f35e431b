//! The single integration-test binary: one module per area, so the application links once.

mod booth;
mod booth_restart;
mod capture;
mod predict;
mod scan_compare;
mod scores;
mod store;
mod train;
mod ui;
mod viewer;
mod vision;
