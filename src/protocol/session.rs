//! The booth's state machine: waiting → gates holding (countdown) → captured → next step, with
//! manual capture, retake and skip, and resumption of an interrupted consultation.
//!
//! The session is pure: the caller feeds it the latest gate metrics of each stream with a
//! monotonic time in seconds, and executes the [`Action`]s it returns (store the capture, then
//! call [`Session::capture_stored`]). Nothing here reads a clock, a device or the database.

use super::gates::{evaluate_gate, GateReport, LatchState, Observations};
use super::spec::{Protocol, StepKind, StepSpec};

/// How a step ended.
#[derive(Debug, Clone, PartialEq)]
pub enum StepOutcome {
    /// Captured automatically when every gate held for the countdown.
    Captured,
    /// Captured by the operator although the gates did not hold; the reason is stored.
    CapturedManually { reason: String },
    /// Not captured; the reason is stored.
    Skipped { reason: String },
}

/// Where the current step is.
#[derive(Debug, Clone, PartialEq)]
pub enum Phase {
    /// Some gate does not hold.
    Waiting,
    /// Every gate holds since `since`; the capture fires at `since + countdown`.
    Holding { since: f64 },
    /// The gates of a step no gate can verify ([`StepSpec::operator_confirms`]) have held for
    /// the countdown; the capture waits for [`Session::confirm`]. Falls back to `Waiting` when
    /// a gate stops holding.
    AwaitingConfirmation,
    /// A capture was requested and awaits [`Session::capture_stored`].
    AwaitingStore,
    /// Every step has an outcome.
    Finished,
}

/// What the caller must do after an update.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Store the step's frames: the best frame of each stream is the one at `best_time`
    /// (the highest gate score seen while the gates held, or the latest frame for a manual
    /// capture); movement steps also keep the clip `[clip_start, best_time.max(now)]`.
    Capture {
        step_id: String,
        best_time: f64,
        best_score: f64,
        clip: Option<(f64, f64)>,
        manual_reason: Option<String>,
        /// The operator confirmed the pose of a step no gate can verify.
        confirmed_by_operator: bool,
    },
}

/// What the screen shows after an update.
#[derive(Debug, Clone, PartialEq)]
pub struct Update {
    pub step_index: usize,
    pub phase: Phase,
    pub gates: Vec<GateReport>,
    /// Seconds left before the automatic capture, while holding.
    pub countdown_remaining: Option<f64>,
    pub action: Option<Action>,
}

/// Errors of operator commands that do not fit the session's state.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SessionError {
    #[error("no step with id {0:?} in this protocol")]
    UnknownStep(String),
    #[error("a reason is required for {0}")]
    ReasonRequired(&'static str),
    #[error("the protocol is finished; retake a step to capture again")]
    Finished,
    #[error("no capture is awaiting storage")]
    NothingAwaiting,
    #[error("{0}")]
    NotAwaitingConfirmation(String),
}

/// One consultation's walk through a protocol.
#[derive(Debug, Clone)]
pub struct Session {
    protocol: Protocol,
    outcomes: Vec<Option<StepOutcome>>,
    current: usize,
    phase: Phase,
    step_started: Option<f64>,
    latches: Vec<LatchState>,
    best: Option<(f64, f64)>,
    pending: Option<(usize, StepOutcome)>,
}

impl Session {
    /// A new session at the first step.
    pub fn new(protocol: Protocol) -> Session {
        Session::resume(protocol, &[])
    }

    /// Resumes a consultation from the outcomes already stored (step id, outcome): the session
    /// continues at the first step without an outcome. Unknown step ids (from an older
    /// protocol version) are ignored.
    pub fn resume(protocol: Protocol, done: &[(String, StepOutcome)]) -> Session {
        let mut outcomes = vec![None; protocol.steps.len()];
        for (id, outcome) in done {
            if let Some(i) = protocol.steps.iter().position(|s| &s.id == id) {
                outcomes[i] = Some(outcome.clone());
            }
        }
        let mut session = Session {
            protocol,
            outcomes,
            current: 0,
            phase: Phase::Waiting,
            step_started: None,
            latches: Vec::new(),
            best: None,
            pending: None,
        };
        session.advance_to_first_open();
        session
    }

    pub fn protocol(&self) -> &Protocol {
        &self.protocol
    }

    /// The step being run, or `None` when finished.
    pub fn current_step(&self) -> Option<&StepSpec> {
        (self.phase != Phase::Finished).then(|| &self.protocol.steps[self.current])
    }

    pub fn current_index(&self) -> usize {
        self.current
    }

    pub fn phase(&self) -> &Phase {
        &self.phase
    }

    pub fn outcome(&self, index: usize) -> Option<&StepOutcome> {
        self.outcomes.get(index).and_then(|o| o.as_ref())
    }

    pub fn is_finished(&self) -> bool {
        self.phase == Phase::Finished
    }

    /// Feeds the latest gate metrics at time `now` (seconds, monotonic).
    pub fn observe(&mut self, now: f64, observations: &Observations) -> Update {
        if matches!(self.phase, Phase::Finished | Phase::AwaitingStore) {
            return self.update(Vec::new(), None, None);
        }
        let step = &self.protocol.steps[self.current];
        let started = *self.step_started.get_or_insert(now);
        if self.latches.len() != step.gates.len() {
            self.latches = vec![LatchState::default(); step.gates.len()];
        }
        let reports: Vec<GateReport> = step
            .gates
            .iter()
            .zip(self.latches.iter_mut())
            .map(|(gate, latch)| evaluate_gate(gate, observations, now, latch))
            .collect();
        let all_hold = reports.iter().all(|r| r.satisfied);
        let score = if reports.is_empty() {
            1.0
        } else {
            reports.iter().map(|r| r.score).sum::<f64>() / reports.len() as f64
        };
        if !all_hold {
            self.phase = Phase::Waiting;
            self.best = None;
            return self.update(reports, None, None);
        }
        if self.phase == Phase::AwaitingConfirmation {
            // The operator confirms what they see now; the gates still hold.
            self.best = Some((score, now));
            return self.update(reports, Some(0.0), None);
        }
        let since = match self.phase {
            Phase::Holding { since } => since,
            _ => {
                self.best = None;
                now
            }
        };
        self.phase = Phase::Holding { since };
        if self.best.is_none_or(|(best_score, _)| score > best_score) {
            self.best = Some((score, now));
        }
        let remaining = (since + step.countdown_seconds - now).max(0.0);
        if remaining > 0.0 {
            return self.update(reports, Some(remaining), None);
        }
        if step.operator_confirms.is_some() {
            self.phase = Phase::AwaitingConfirmation;
            return self.update(reports, Some(0.0), None);
        }
        let (best_score, best_time) = self.best.unwrap_or((score, now));
        let clip = match step.kind {
            StepKind::Movement { clip_seconds } => Some(((now - clip_seconds).max(started), now)),
            StepKind::Still => None,
        };
        let action = Action::Capture {
            step_id: step.id.clone(),
            best_time,
            best_score,
            clip,
            manual_reason: None,
            confirmed_by_operator: false,
        };
        self.pending = Some((self.current, StepOutcome::Captured));
        self.phase = Phase::AwaitingStore;
        self.update(reports, Some(0.0), Some(action))
    }

    /// The operator confirms the pose of a step no gate can verify, once its gates have held
    /// for the countdown: the frame at `now` is kept (what the operator saw).
    pub fn confirm(&mut self, now: f64) -> Result<Action, SessionError> {
        if self.phase == Phase::Finished {
            return Err(SessionError::Finished);
        }
        let step = &self.protocol.steps[self.current];
        if step.operator_confirms.is_none() {
            return Err(SessionError::NotAwaitingConfirmation(format!(
                "{} is verified by its gates and captures by itself",
                step.title
            )));
        }
        if self.phase != Phase::AwaitingConfirmation {
            return Err(SessionError::NotAwaitingConfirmation(format!(
                "{}: wait until every check shows OK, or capture by hand with a reason",
                step.title
            )));
        }
        let started = self.step_started.unwrap_or(now);
        let clip = match step.kind {
            StepKind::Movement { clip_seconds } => Some(((now - clip_seconds).max(started), now)),
            StepKind::Still => None,
        };
        let action = Action::Capture {
            step_id: step.id.clone(),
            best_time: now,
            best_score: self.best.map_or(0.0, |(s, _)| s),
            clip,
            manual_reason: None,
            confirmed_by_operator: true,
        };
        self.pending = Some((self.current, StepOutcome::Captured));
        self.phase = Phase::AwaitingStore;
        Ok(action)
    }

    /// The operator captures now although the gates do not hold (space bar).
    pub fn manual_capture(&mut self, now: f64, reason: &str) -> Result<Action, SessionError> {
        let reason = reason.trim();
        if reason.is_empty() {
            return Err(SessionError::ReasonRequired("a manual capture"));
        }
        if self.phase == Phase::Finished {
            return Err(SessionError::Finished);
        }
        let step = &self.protocol.steps[self.current];
        let started = self.step_started.unwrap_or(now);
        let clip = match step.kind {
            StepKind::Movement { clip_seconds } => Some(((now - clip_seconds).max(started), now)),
            StepKind::Still => None,
        };
        let action = Action::Capture {
            step_id: step.id.clone(),
            best_time: now,
            best_score: self.best.map_or(0.0, |(s, _)| s),
            clip,
            manual_reason: Some(reason.to_string()),
            confirmed_by_operator: false,
        };
        self.pending = Some((
            self.current,
            StepOutcome::CapturedManually {
                reason: reason.to_string(),
            },
        ));
        self.phase = Phase::AwaitingStore;
        Ok(action)
    }

    /// The caller stored the requested capture (in one transaction): move to the next step.
    pub fn capture_stored(&mut self) -> Result<(), SessionError> {
        let (index, outcome) = self.pending.take().ok_or(SessionError::NothingAwaiting)?;
        self.outcomes[index] = Some(outcome);
        self.advance_to_first_open();
        Ok(())
    }

    /// Storing the capture failed: stay on the step and wait for the gates again.
    pub fn capture_failed(&mut self) {
        if self.pending.take().is_some() {
            self.reset_step_state();
        }
    }

    /// Skips the current step with a reason (N key).
    pub fn skip(&mut self, reason: &str) -> Result<StepOutcome, SessionError> {
        let reason = reason.trim();
        if reason.is_empty() {
            return Err(SessionError::ReasonRequired("skipping a step"));
        }
        if self.phase == Phase::Finished {
            return Err(SessionError::Finished);
        }
        let outcome = StepOutcome::Skipped {
            reason: reason.to_string(),
        };
        self.outcomes[self.current] = Some(outcome.clone());
        self.pending = None;
        self.advance_to_first_open();
        Ok(outcome)
    }

    /// Runs a step again (R key, or from review): its outcome is cleared and it becomes current.
    pub fn retake(&mut self, step_id: &str) -> Result<(), SessionError> {
        let index = self
            .protocol
            .steps
            .iter()
            .position(|s| s.id == step_id)
            .ok_or_else(|| SessionError::UnknownStep(step_id.to_string()))?;
        self.outcomes[index] = None;
        self.pending = None;
        self.current = index;
        self.reset_step_state();
        Ok(())
    }

    fn advance_to_first_open(&mut self) {
        match self.outcomes.iter().position(|o| o.is_none()) {
            Some(i) => {
                self.current = i;
                self.reset_step_state();
            }
            None => self.phase = Phase::Finished,
        }
    }

    fn reset_step_state(&mut self) {
        self.phase = Phase::Waiting;
        self.step_started = None;
        self.latches.clear();
        self.best = None;
    }

    fn update(
        &self,
        gates: Vec<GateReport>,
        countdown_remaining: Option<f64>,
        action: Option<Action>,
    ) -> Update {
        Update {
            step_index: self.current,
            phase: self.phase.clone(),
            gates,
            countdown_remaining,
            action,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::gates::StreamMetrics;

    fn frontal(yaw: f64, pitch: f64, mouth: f64, motion: f64) -> Observations {
        Observations {
            frontal: Some(StreamMetrics {
                face_found: true,
                yaw_degrees: Some(yaw),
                pitch_degrees: Some(pitch),
                mouth_opening: Some(mouth),
                motion: Some(motion),
            }),
            profile: Some(StreamMetrics {
                face_found: true,
                ..Default::default()
            }),
            depth: None,
        }
    }

    /// Runs observations at 30 fps from `t0` for `seconds`; returns the first capture action.
    fn run(
        session: &mut Session,
        t0: f64,
        seconds: f64,
        obs: impl Fn(f64) -> Observations,
    ) -> (f64, Option<Action>) {
        let mut t = t0;
        while t < t0 + seconds {
            let update = session.observe(t, &obs(t));
            if update.action.is_some() {
                return (t, update.action);
            }
            t += 1.0 / 30.0;
        }
        (t, None)
    }

    #[test]
    fn still_step_captures_after_stillness_and_countdown_at_the_best_frame() {
        let mut s = Session::new(Protocol::default_booth().unwrap());
        // Gates of frontal_neutral: still ≥ 1.0 s then a 1.5 s countdown.
        let (t, action) = run(&mut s, 0.0, 10.0, |t| {
            frontal(2.0 * (t * 3.0).sin(), 1.0, 0.02, 0.005)
        });
        let Some(Action::Capture {
            step_id,
            best_time,
            clip,
            manual_reason,
            ..
        }) = action
        else {
            panic!("no capture");
        };
        assert_eq!(step_id, "frontal_neutral");
        assert!(manual_reason.is_none() && clip.is_none());
        assert!((t - 2.5).abs() <= 2.0 / 30.0, "captured at {t}");
        assert!(best_time <= t && best_time >= 1.0 - 1.0 / 30.0);
        assert_eq!(s.phase(), &Phase::AwaitingStore);
        s.capture_stored().unwrap();
        assert_eq!(s.current_step().unwrap().id, "frontal_mouth_open");
        assert_eq!(s.outcome(0), Some(&StepOutcome::Captured));
    }

    #[test]
    fn moving_or_turned_head_resets_the_countdown_and_hints_what_to_do() {
        let mut s = Session::new(Protocol::default_booth().unwrap());
        let (_, action) = run(&mut s, 0.0, 2.0, |_| frontal(0.0, 0.0, 0.0, 0.0));
        assert!(action.is_none());
        assert!(matches!(s.phase(), Phase::Holding { .. }));
        let update = s.observe(2.1, &frontal(25.0, 0.0, 0.0, 0.0));
        assert_eq!(update.phase, Phase::Waiting);
        let hint = update.gates.iter().find_map(|g| g.hint.clone()).unwrap();
        assert_eq!(hint, "Turn your head a little to your right");
        let update = s.observe(2.2, &frontal(0.0, 0.0, 0.6, 0.0));
        assert!(update
            .gates
            .iter()
            .any(|g| g.hint.as_deref() == Some("Close your mouth")));
        let update = s.observe(2.3, &Observations::default());
        assert!(update.gates.iter().all(|g| !g.satisfied));
    }

    #[test]
    fn mouth_open_step_needs_the_ratio() {
        let p = Protocol::default_booth().unwrap();
        let done = vec![("frontal_neutral".to_string(), StepOutcome::Captured)];
        let mut s = Session::resume(p, &done);
        assert_eq!(s.current_step().unwrap().id, "frontal_mouth_open");
        let (_, action) = run(&mut s, 0.0, 5.0, |_| frontal(0.0, 0.0, 0.30, 0.0));
        assert!(action.is_none());
        let update = s.observe(5.0, &frontal(0.0, 0.0, 0.30, 0.0));
        assert!(update
            .gates
            .iter()
            .any(|g| g.hint.as_deref() == Some("Open your mouth wider")));
        let (_, action) = run(&mut s, 5.1, 5.0, |_| frontal(0.0, 0.0, 0.55, 0.0));
        assert!(
            matches!(action, Some(Action::Capture { ref step_id, .. }) if step_id == "frontal_mouth_open")
        );
    }

    #[test]
    fn rotation_step_latches_the_yaw_and_keeps_a_clip() {
        let p = Protocol::default_booth().unwrap();
        let mut s = Session::new(p);
        s.retake("rotation_left").unwrap();
        // Turn to 60° left and back over 4 s.
        let yaw = |t: f64| 60.0 * (std::f64::consts::PI * (t / 4.0).min(1.0)).sin();
        let (t, action) = run(&mut s, 10.0, 8.0, |t| {
            frontal(yaw(t - 10.0), 0.0, 0.0, 0.05)
        });
        let Some(Action::Capture {
            clip: Some((start, end)),
            ..
        }) = action
        else {
            panic!("no clip");
        };
        assert!(
            t >= 13.5,
            "the head must be back to frontal, captured at {t}"
        );
        assert!((start - 10.0).abs() < 1e-9 && (end - t).abs() < 1e-9);
    }

    #[test]
    fn manual_capture_and_skip_need_a_reason_and_resume_finds_the_first_open_step() {
        let p = Protocol::default_booth().unwrap();
        let n = p.steps.len();
        let mut s = Session::new(p.clone());
        assert_eq!(
            s.manual_capture(0.0, "  "),
            Err(SessionError::ReasonRequired("a manual capture"))
        );
        let action = s.manual_capture(0.0, "patient cannot keep still").unwrap();
        assert!(matches!(
            action,
            Action::Capture {
                manual_reason: Some(_),
                ..
            }
        ));
        s.capture_stored().unwrap();
        assert_eq!(
            s.skip(""),
            Err(SessionError::ReasonRequired("skipping a step"))
        );
        s.skip("patient refuses").unwrap();
        assert_eq!(s.current_index(), 2);

        let done: Vec<(String, StepOutcome)> = (0..n)
            .filter(|&i| i != 3)
            .map(|i| {
                (
                    p.steps[i].id.clone(),
                    s.outcome(i).cloned().unwrap_or(StepOutcome::Captured),
                )
            })
            .collect();
        let resumed = Session::resume(p.clone(), &done);
        assert_eq!(resumed.current_index(), 3);
        let all: Vec<(String, StepOutcome)> = p
            .steps
            .iter()
            .map(|st| (st.id.clone(), StepOutcome::Captured))
            .collect();
        let mut finished = Session::resume(p, &all);
        assert!(finished.is_finished());
        assert_eq!(finished.skip("x"), Err(SessionError::Finished));
        finished.retake("frontal_tongue_out").unwrap();
        assert_eq!(finished.current_step().unwrap().id, "frontal_tongue_out");
        assert_eq!(
            finished.capture_stored(),
            Err(SessionError::NothingAwaiting)
        );
    }

    #[test]
    fn a_step_no_gate_verifies_waits_for_the_operator_instead_of_capturing() {
        let p = Protocol::default_booth().unwrap();
        let mut s = Session::new(p);
        s.retake("upper_lip_bite").unwrap();
        assert!(s.current_step().unwrap().operator_confirms.is_some());
        assert!(matches!(
            s.confirm(0.0),
            Err(SessionError::NotAwaitingConfirmation(_))
        ));
        // A frontal, still face for 20 s: its gates (face, frontal, 0.8 s still, 1 s
        // countdown) hold after 1.8 s, and frontal_neutral would have captured by then.
        let (_, action) = run(&mut s, 0.0, 20.0, |_| frontal(0.0, 0.0, 0.0, 0.0));
        assert_eq!(action, None, "captured without the operator");
        assert_eq!(s.phase(), &Phase::AwaitingConfirmation);
        // A turned head withdraws the readiness; holding again brings it back.
        s.observe(20.0, &frontal(30.0, 0.0, 0.0, 0.0));
        assert_eq!(s.phase(), &Phase::Waiting);
        assert!(matches!(
            s.confirm(20.0),
            Err(SessionError::NotAwaitingConfirmation(_))
        ));
        let (_, action) = run(&mut s, 20.1, 5.0, |_| frontal(0.0, 0.0, 0.0, 0.0));
        assert_eq!(action, None);
        assert_eq!(s.phase(), &Phase::AwaitingConfirmation);
        let Action::Capture {
            step_id,
            best_time,
            manual_reason,
            confirmed_by_operator,
            ..
        } = s.confirm(25.2).unwrap();
        assert_eq!(step_id, "upper_lip_bite");
        assert_eq!(
            (best_time, manual_reason, confirmed_by_operator),
            (25.2, None, true)
        );
        s.capture_stored().unwrap();
        assert_eq!(s.outcome(7), Some(&StepOutcome::Captured));
        // A gate-verified step refuses a confirmation.
        let mut s = Session::new(Protocol::default_booth().unwrap());
        assert!(s.confirm(0.0).is_err());
    }

    #[test]
    fn a_failed_store_keeps_the_step() {
        let mut s = Session::new(Protocol::default_booth().unwrap());
        let (_, action) = run(&mut s, 0.0, 10.0, |_| frontal(0.0, 0.0, 0.0, 0.0));
        assert!(action.is_some());
        s.capture_failed();
        assert_eq!(s.current_index(), 0);
        assert_eq!(s.phase(), &Phase::Waiting);
        assert!(s.outcome(0).is_none());
    }
}
