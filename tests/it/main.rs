//! The single integration-test binary: one module per area, so the application links once.

mod auth;
mod auth_ui;
mod booth;
mod booth_restart;
mod capture;
mod predict;
mod scores;
mod store;
mod train;
mod ui;
mod vision;
