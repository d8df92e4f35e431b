//! Command-line interface: every command is usable headless; the binary only parses and
//! dispatches. Each concept keeps its subcommands in its own file here.

pub mod predict;
