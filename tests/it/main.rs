//! The single integration-test binary: one module per area, so the application links once.

mod booth;
mod capture;
mod scores;
mod store;
mod ui;
mod vision;
