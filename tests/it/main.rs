//! The single integration-test binary: one module per area, so the application links once.
mod predict;
