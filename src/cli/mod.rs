//! Command-line interface: every command is usable headless; the binary only parses and
//! dispatches. Each concept keeps its subcommands in its own file here.

pub mod access;
pub mod audit;
pub mod calibrate;
pub mod capture;
pub mod consultations;
pub mod db;
pub mod detect;
pub mod ert_vs_dlib;
pub mod export;
pub mod fuse;
pub mod ground_truth_bench;
pub mod intubation;
pub mod landmarks;
pub mod landmarks_bench;
pub mod landmarks_exchange;
pub mod morphometry;
pub mod output;
pub mod patients;
pub mod predict;
pub mod recon_bench;
pub mod scan;
pub mod scores;
pub mod train;
pub mod ui_bench;
pub mod users;
pub mod vision;

/// The account the audit log names for a command: the signed-in account, or the login name
/// on a store that has no account yet (scratch stores of tests and benchmarks).
pub fn actor(store: &crate::store::Store) -> String {
    match store.session().account_name() {
        Some(name) => name.to_owned(),
        None => std::env::var("USER").unwrap_or_else(|_| "unknown-operator".into()),
    }
}

/// Whether a command failed only because its standard output was closed (`… --json | head`):
/// the reader has what it wanted, so the program ends normally, as Unix tools do on SIGPIPE.
/// Every command writes through a locked `stdout` handle and passes write errors up, so a
/// closed pipe arrives here as an `io::Error` rather than a `println!` panic.
pub fn is_broken_pipe(error: &anyhow::Error) -> bool {
    error.chain().any(|cause| {
        cause
            .downcast_ref::<std::io::Error>()
            .is_some_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe)
    })
}
