//! The booth killed mid-protocol and restarted (issue 5): a step's captures and its outcome are
//! one transaction, so after a `SIGKILL` every stored outcome has all its captures, no capture
//! is left without its outcome, nothing committed before the kill is lost, and the restarted
//! booth resumes at the first step without an outcome.
//!
//! The booth runs in a child process — this test binary re-run on [`child_booth`] — so the
//! kill is a real one: no destructor, no rollback, the SQLite write lock released by the
//! kernel, possibly in the middle of a transaction whose media files are already on disk.

use std::fs::File;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use airway_booth::booth::{BoothCommand, BoothRunner, BoothSettings, BoothView};
use airway_booth::protocol::{Protocol, StepKind, StepOutcome, StreamRole};
use airway_booth::store::check::{check, remove_orphans};
use airway_booth::store::media::MediaEntry;
use airway_booth::store::{DataDir, RowId, Store};

use crate::booth::{consultation_fixture, dlib_model_available};

/// Data directory of the booth the child process runs; absent in ordinary test runs.
const CHILD_DATA_ENV: &str = "AIRWAY_BOOTH_CHILD_DATA";
/// Consultation the child process captures.
const CHILD_CONSULTATION_ENV: &str = "AIRWAY_BOOTH_CHILD_CONSULTATION";
const OPERATOR: &str = "nurse";
const MANUAL_REASON: &str = "pose not in the demo recording";
/// How long a child lives if its parent died without killing it, so no booth is left running.
const CHILD_LIFETIME: Duration = Duration::from_secs(120);
/// Start-up (model load) plus the automatic capture of frontal_neutral on the 3 s demo loop,
/// with room for a machine shared by several builds.
const KILL_POINT_TIMEOUT: Duration = Duration::from_secs(60);

/// How long the child's operator lets the patient move on a movement step before pressing
/// space: 3 s of clip at the demo's 15 fps is 45 frames per stream, a transaction long enough
/// for the parent to kill the process inside it.
const MOVEMENT_HOLD: Duration = Duration::from_secs(3);

/// The booth as the child process runs it: frontal_neutral captured by its gates, then every
/// following step captured manually as soon as the booth reaches it (movement steps after
/// [`MOVEMENT_HOLD`]), until the parent kills the process. Returns at once (and passes)
/// outside the child process.
#[test]
#[ignore = "the booth child process of killed_booth_keeps_captured_steps_and_resumes_at_the_first_open_step"]
fn child_booth() {
    let (Some(data_dir), Some(consultation)) = (
        std::env::var_os(CHILD_DATA_ENV),
        std::env::var_os(CHILD_CONSULTATION_ENV),
    ) else {
        return;
    };
    let consultation: RowId = consultation
        .to_str()
        .expect("consultation id is UTF-8")
        .parse()
        .unwrap();
    let settings = BoothSettings::demo().unwrap();
    let protocol = settings.protocol.clone();
    let runner =
        BoothRunner::start(&DataDir::at(data_dir), consultation, OPERATOR, settings).unwrap();
    let born = Instant::now();
    let alive = |view: &BoothView| {
        assert!(view.fatal.is_none(), "booth stopped: {view:?}");
        assert!(
            born.elapsed() < CHILD_LIFETIME,
            "the parent did not kill this booth within {CHILD_LIFETIME:?}"
        );
    };
    // An operator presses space only once the previews show something.
    loop {
        let view = runner.view();
        alive(&view);
        if !view.streams.is_empty() && view.streams.iter().all(|s| s.frames_received > 0) {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let mut last_sent = None;
    let mut current_since = (None, Instant::now());
    loop {
        let view = runner.view();
        alive(&view);
        if current_since.0 != view.current {
            current_since = (view.current, Instant::now());
        }
        match view.current {
            // The demo portrait holds frontal_neutral's gates: it is captured by itself.
            Some(0) | None => {}
            Some(index) if last_sent != Some(index) => {
                let hold = match protocol.steps[index].kind {
                    StepKind::Movement { .. } => MOVEMENT_HOLD,
                    StepKind::Still => Duration::ZERO,
                };
                if current_since.1.elapsed() >= hold {
                    runner.send(BoothCommand::ManualCapture {
                        reason: MANUAL_REASON.into(),
                    });
                    last_sent = Some(index);
                    println!("child: manual capture sent for step {index}");
                }
            }
            Some(_) => {}
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// The child process; killed when dropped, so a failing assertion leaves no booth running.
struct ChildBooth {
    process: Child,
    log: std::path::PathBuf,
}

impl ChildBooth {
    fn spawn(data_dir: &Path, consultation: RowId, log: &Path) -> ChildBooth {
        let out = File::create(log).unwrap();
        let err = out.try_clone().unwrap();
        let process = Command::new(std::env::current_exe().unwrap())
            .args([
                "booth_restart::child_booth",
                "--exact",
                "--include-ignored",
                "--nocapture",
                "--test-threads=1",
            ])
            .env(CHILD_DATA_ENV, data_dir)
            .env(CHILD_CONSULTATION_ENV, consultation.to_string())
            .stdin(Stdio::null())
            .stdout(Stdio::from(out))
            .stderr(Stdio::from(err))
            .spawn()
            .unwrap();
        ChildBooth {
            process,
            log: log.to_path_buf(),
        }
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log)
            .unwrap_or_else(|e| format!("(log {} unreadable: {e})", self.log.display()))
    }

    /// `SIGKILL` (what `Child::kill` sends on Unix), then reaps the process.
    fn kill(&mut self) {
        self.process.kill().unwrap();
        self.process.wait().unwrap();
    }
}

impl Drop for ChildBooth {
    fn drop(&mut self) {
        let _ = self.process.kill();
        let _ = self.process.wait();
    }
}

/// When the parent kills the child.
#[derive(Debug, Clone, Copy)]
enum KillPoint {
    /// As soon as this many steps have an outcome (between two transactions, or at the start
    /// of the next one).
    Outcomes(usize),
    /// Once this many steps have an outcome and the next step's transaction has written media
    /// files that no committed row names yet: inside the transaction.
    InsideTransaction(usize),
}

/// Whether a transaction is writing: a media file (or temporary file) exists that no committed
/// `media` row names. Files are listed before rows are counted, so a transaction committing in
/// between is not mistaken for one in flight.
fn transaction_in_flight(store: &Store) -> bool {
    let entries = store.media().scan().unwrap();
    let rows: i64 = store
        .connection()
        .query_row("SELECT count(*) FROM media", [], |row| row.get(0))
        .unwrap();
    let temporary = entries
        .iter()
        .any(|e| matches!(e, MediaEntry::Temporary { .. }));
    let content = entries
        .iter()
        .filter(|e| matches!(e, MediaEntry::Content { .. }))
        .count();
    temporary || i64::try_from(content).unwrap() > rows
}

/// What one kill did, for the printed figures.
struct KillFigures {
    kill_at: KillPoint,
    seen_before_kill: usize,
    found_after_kill: usize,
    captures: usize,
    leftover_files: usize,
    resumed_at: Option<usize>,
    losses: usize,
}

fn capture_role_name(role: StreamRole) -> &'static str {
    match role {
        StreamRole::Frontal => "frontal",
        StreamRole::Profile => "profile",
        StreamRole::Depth => "depth",
    }
}

/// Every step outcome stored is whole: a captured step has a best frame of each of its streams
/// the booth records, all its captures come from the transaction of its outcome (linked to it,
/// same timestamp, which is set once per transaction), no capture lacks its step's outcome,
/// and no step was stored twice (nothing here retakes, so no outcome supersedes another).
/// Returns the number of captures.
fn assert_steps_whole(
    store: &Store,
    consultation: RowId,
    protocol: &Protocol,
    recorded_roles: &[&str],
) -> usize {
    let outcomes = store.current_step_outcomes(consultation).unwrap();
    let captures = store.captures_of(consultation).unwrap();
    for capture in &captures {
        let step = &capture.capture.protocol_step;
        let outcome = outcomes.iter().find(|o| &o.protocol_step == step);
        assert!(
            outcome.is_some(),
            "capture {} of step {step} has no outcome: a half-written step",
            capture.id
        );
        assert_eq!(
            capture.capture.step_outcome_id,
            outcome.map(|o| o.id),
            "capture {} of step {step} is not linked to the step's outcome",
            capture.id
        );
    }
    for record in &outcomes {
        let step = protocol
            .step(&record.protocol_step)
            .expect("outcome of a protocol step");
        assert_eq!(record.supersedes, None, "step {} was stored twice", step.id);
        let of_step: Vec<_> = captures
            .iter()
            .filter(|c| c.capture.protocol_step == step.id)
            .collect();
        match &record.outcome {
            StepOutcome::Captured | StepOutcome::CapturedManually { .. } => {
                for role in step
                    .streams
                    .iter()
                    .map(|r| capture_role_name(*r))
                    .filter(|r| recorded_roles.contains(r))
                {
                    assert!(
                        of_step.iter().any(|c| c.capture.stream_role == role
                            && c.capture.quality["best_frame"] == true),
                        "step {} is {:?} but has no best {role} frame: a half-written step",
                        step.id,
                        record.outcome
                    );
                }
                for capture in &of_step {
                    assert_eq!(
                        capture.captured_at, record.recorded_at,
                        "capture {} of {} is not from the transaction of the step's outcome",
                        capture.id, step.id
                    );
                }
                if let StepOutcome::CapturedManually { reason } = &record.outcome {
                    assert_eq!(reason, MANUAL_REASON);
                    assert!(of_step
                        .iter()
                        .all(|c| c.capture.quality["manual_reason"] == MANUAL_REASON));
                }
            }
            StepOutcome::Skipped { .. } => panic!(
                "step {} is skipped, which nothing in this test does",
                step.id
            ),
        }
    }
    captures.len()
}

#[test]
fn killed_booth_keeps_captured_steps_and_resumes_at_the_first_open_step() {
    assert!(
        dlib_model_available(),
        "install libdlib-data (make test does)"
    );
    let dir = tempfile::tempdir().unwrap();
    let data_dir = DataDir::at(dir.path().join("data"));
    let consultation = consultation_fixture(&data_dir);
    let protocol = Protocol::default_booth().unwrap();
    let mut store = Store::open(&data_dir).unwrap();
    // Cumulative (each child resumes what the previous one left): right after the automatic
    // capture, in the burst of manual captures, inside the transaction of rotation_left's clip
    // (the fifth step), and after the clips of both rotations.
    let kill_points = [
        KillPoint::Outcomes(1),
        KillPoint::Outcomes(3),
        KillPoint::InsideTransaction(4),
        KillPoint::Outcomes(6),
    ];
    let mut figures = Vec::new();
    for (round, &kill_at) in kill_points.iter().enumerate() {
        let mut child = ChildBooth::spawn(
            data_dir.root(),
            consultation,
            &dir.path().join(format!("child-{round}.log")),
        );
        let started = Instant::now();
        let seen = loop {
            let outcomes = store.current_step_outcomes(consultation).unwrap();
            let reached = match kill_at {
                KillPoint::Outcomes(n) => outcomes.len() >= n,
                KillPoint::InsideTransaction(n) => {
                    outcomes.len() >= n && transaction_in_flight(&store)
                }
            };
            if reached {
                child.kill();
                break outcomes;
            }
            if let Some(status) = child.process.try_wait().unwrap() {
                panic!(
                    "the child booth exited ({status}) before {kill_at:?}:\n{}",
                    child.log()
                );
            }
            assert!(
                started.elapsed() < KILL_POINT_TIMEOUT,
                "{kill_at:?} not reached within {KILL_POINT_TIMEOUT:?}:\n{}",
                child.log()
            );
            std::thread::sleep(Duration::from_millis(2));
        };

        let found = store.current_step_outcomes(consultation).unwrap();
        let losses = seen
            .iter()
            .filter(|s| {
                !found
                    .iter()
                    .any(|f| f.protocol_step == s.protocol_step && f.id == s.id)
            })
            .count();
        assert_eq!(
            losses, 0,
            "outcomes committed before the kill were lost: seen {seen:?}, found {found:?}"
        );

        // A kill inside a transaction leaves its media files without rows (orphans); rows
        // themselves must be intact, and nothing else may be left over.
        let report = check(&store).unwrap();
        assert!(report.data_intact(), "{report}");
        assert!(report.foreign_files.is_empty(), "{report}");
        let leftover_files = report.orphaned_files.len() + report.temporary_files.len();
        if let KillPoint::InsideTransaction(_) = kill_at {
            // The kill came after the transaction's first file and, unless it committed in the
            // microseconds between the poll and the signal, before its commit: then its step
            // is open again and its files are orphans.
            let committed_meanwhile = found.len() == seen.len() + 1 && leftover_files == 0;
            let interrupted = found.len() == seen.len() && leftover_files > 0;
            assert!(
                committed_meanwhile || interrupted,
                "seen {}, found {}, {report}",
                seen.len(),
                found.len()
            );
        }
        let removed = remove_orphans(&mut store).unwrap();
        assert_eq!(removed.len(), leftover_files);
        let report = check(&store).unwrap();
        assert!(report.is_ok(), "{report}");

        let runner = BoothRunner::start(
            &data_dir,
            consultation,
            OPERATOR,
            BoothSettings::demo().unwrap(),
        )
        .unwrap();
        let view = runner.view();
        let recorded_roles: Vec<&str> = view.streams.iter().map(|s| s.role.name()).collect();
        let captures = assert_steps_whole(&store, consultation, &protocol, &recorded_roles);
        let first_open = protocol
            .steps
            .iter()
            .position(|s| !found.iter().any(|f| f.protocol_step == s.id));
        assert_eq!(
            view.current, first_open,
            "resumed at the wrong step: {view:?}"
        );
        for (index, step) in protocol.steps.iter().enumerate() {
            let stored = found
                .iter()
                .find(|f| f.protocol_step == step.id)
                .map(|f| f.outcome.clone());
            assert_eq!(
                view.steps[index].outcome, stored,
                "step {} after the restart",
                step.id
            );
        }
        assert_eq!(
            found
                .iter()
                .find(|f| f.protocol_step == protocol.steps[0].id)
                .map(|f| &f.outcome),
            Some(&StepOutcome::Captured),
            "frontal_neutral is captured by its gates on the demo"
        );
        drop(runner);
        figures.push(KillFigures {
            kill_at,
            seen_before_kill: seen.len(),
            found_after_kill: found.len(),
            captures,
            leftover_files,
            resumed_at: first_open,
            losses,
        });
    }

    // The last restart finishes the consultation: every step ends with exactly one outcome
    // (none superseded, checked by assert_steps_whole), so no kill made the booth store a step
    // twice or forget one.
    let runner = BoothRunner::start(
        &data_dir,
        consultation,
        OPERATOR,
        BoothSettings::demo().unwrap(),
    )
    .unwrap();
    let recorded_roles: Vec<&str> = runner
        .view()
        .streams
        .iter()
        .map(|s| s.role.name())
        .collect();
    let started = Instant::now();
    let mut last_sent = None;
    loop {
        let view = runner.view();
        assert!(view.fatal.is_none(), "{view:?}");
        if view.finished {
            break;
        }
        let frames_flowing = view.streams.iter().all(|s| s.frames_received > 0);
        if let (Some(index), true) = (view.current, frames_flowing) {
            if last_sent != Some(index) {
                runner.send(BoothCommand::ManualCapture {
                    reason: MANUAL_REASON.into(),
                });
                last_sent = Some(index);
            }
        }
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "the resumed protocol did not finish: {view:?}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    drop(runner);
    let outcomes = store.current_step_outcomes(consultation).unwrap();
    for step in &protocol.steps {
        let count = outcomes
            .iter()
            .filter(|r| r.protocol_step == step.id)
            .count();
        assert_eq!(
            count, 1,
            "step {} has {count} outcomes: {outcomes:?}",
            step.id
        );
    }
    let captures = assert_steps_whole(&store, consultation, &protocol, &recorded_roles);
    let report = check(&store).unwrap();
    assert!(report.is_ok(), "{report}");

    for (round, f) in figures.iter().enumerate() {
        println!(
            "kill {round}: at {:?}, {} outcomes seen before SIGKILL, {} found after, {} captures, \
             {} media files of an interrupted transaction, resumed at step {:?}, losses {}",
            f.kill_at,
            f.seen_before_kill,
            f.found_after_kill,
            f.captures,
            f.leftover_files,
            f.resumed_at,
            f.losses
        );
    }
    println!(
        "finished after the kills: {} steps, one outcome each, {captures} captures, check ok",
        protocol.steps.len()
    );
}
