//! The binary's command line: commands whose standard output is closed early
//! (`airway-booth … | head`) end normally — every write goes through a locked handle that
//! reports the broken pipe as an error, and the binary treats that error as the reader having
//! had enough — and the data directory comes from `--data-dir`, then `AIRWAY_BOOTH_DATA`.

use std::process::{Command, Stdio};

const BIN: &str = env!("CARGO_BIN_EXE_airway-booth");

/// Runs the binary with `args` and a standard output whose reading end is already closed.
fn with_closed_stdout(args: &[&str]) -> std::process::Output {
    use std::os::fd::{FromRawFd, OwnedFd};
    let mut fds = [0; 2];
    // SAFETY: `pipe` fills both descriptors on success; each is owned exactly once below.
    assert_eq!(unsafe { libc::pipe(fds.as_mut_ptr()) }, 0);
    let (reader, writer) = unsafe { (OwnedFd::from_raw_fd(fds[0]), OwnedFd::from_raw_fd(fds[1])) };
    drop(reader);
    Command::new(BIN)
        .args(args)
        .stdout(Stdio::from(writer))
        .stderr(Stdio::piped())
        .output()
        .unwrap()
}

#[test]
fn a_closed_stdout_is_a_normal_end() {
    let dir = tempfile::tempdir().unwrap();
    let assessment = dir.path().join("visit.json");
    std::fs::write(
        &assessment,
        include_str!("../../src/domain/assessment_example.json"),
    )
    .unwrap();
    let recording = concat!(env!("CARGO_MANIFEST_DIR"), "/ui-assets/demo/recording");
    let cohort = dir.path().join("demo.csv");
    let commands: [Vec<&str>; 4] = [
        vec!["scores", "--json", assessment.to_str().unwrap()],
        vec!["replay", recording, "--info"],
        vec!["replay", recording, "--info", "--json"],
        vec!["demo-cohort", "--out", cohort.to_str().unwrap()],
    ];
    for args in &commands {
        let output = with_closed_stdout(args);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(
            output.status.success()
                && !stderr.contains("panicked")
                && !stderr.to_lowercase().contains("broken pipe"),
            "{args:?}: {:?}, stderr: {stderr}",
            output.status
        );
    }
    // A real failure still fails, with its message.
    let output = with_closed_stdout(&["replay", "/nonexistent/recording", "--info"]);
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("/nonexistent/recording"));
}

#[test]
fn the_data_directory_comes_from_the_flag_then_the_environment() {
    use airway_booth::store::data_dir::{DATABASE_FILE, DATA_DIR_ENV};
    let dir = tempfile::tempdir().unwrap();
    let from_env = dir.path().join("from-env");
    let from_flag = dir.path().join("from-flag");
    let init = |flag: Option<&std::path::Path>| {
        let mut command = Command::new(BIN);
        if let Some(flag) = flag {
            command.arg("--data-dir").arg(flag);
        }
        let output = command
            .args(["db", "init", "--admin", "admin"])
            .env(DATA_DIR_ENV, &from_env)
            .env("AIRWAY_BOOTH_PASSWORD", "administrator password 1")
            .env("AIRWAY_BOOTH_PASSPHRASE", "site passphrase for the test")
            .stdin(std::process::Stdio::null())
            .output()
            .unwrap();
        assert!(
            output.status.success(),
            "{}",
            String::from_utf8_lossy(&output.stderr)
        );
    };
    init(Some(&from_flag));
    assert!(from_flag.join(DATABASE_FILE).is_file());
    assert!(!from_env.exists());
    init(None);
    assert!(from_env.join(DATABASE_FILE).is_file());
    // The help says where the default can be set.
    let help = Command::new(BIN).arg("--help").output().unwrap();
    let help = String::from_utf8_lossy(&help.stdout);
    assert!(help.contains(&format!("[env: {DATA_DIR_ENV}")), "{help}");
}
