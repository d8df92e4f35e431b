//! Command-line interface: every command is usable headless; the binary only parses and
//! dispatches. Each concept keeps its subcommands in its own file here.

pub mod capture;
pub mod db;
pub mod detect;
pub mod export;
pub mod fuse;
pub mod morphometry;
pub mod patients;
pub mod predict;
pub mod recon_bench;
pub mod scores;
pub mod train;
pub mod ui_bench;
pub mod vision;
