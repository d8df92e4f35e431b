//! Evaluation of one acceptance gate against the live gate metrics, with the instruction the
//! operator reads out when it does not hold ("open your mouth wider", "turn left").

use super::spec::{Gate, StreamRole};

/// The latest gate metrics of one stream, as published by the vision pipeline.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StreamMetrics {
    pub face_found: bool,
    /// Head yaw in degrees, positive towards the patient's left.
    pub yaw_degrees: Option<f64>,
    /// Head pitch in degrees, positive when the chin rises (extension).
    pub pitch_degrees: Option<f64>,
    /// Inner-lip height over inter-ocular distance.
    pub mouth_opening: Option<f64>,
    /// RMS landmark motion between the last frames, in inter-ocular distances.
    pub motion: Option<f64>,
}

/// The latest metrics of every stream; a stream without metrics is `None`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Observations {
    pub frontal: Option<StreamMetrics>,
    pub profile: Option<StreamMetrics>,
    pub depth: Option<StreamMetrics>,
}

impl Observations {
    pub fn stream(&self, role: StreamRole) -> Option<&StreamMetrics> {
        match role {
            StreamRole::Frontal => self.frontal.as_ref(),
            StreamRole::Profile => self.profile.as_ref(),
            StreamRole::Depth => self.depth.as_ref(),
        }
    }
}

/// Per-gate memory across frames: since when a stillness gate holds, whether a "reached"
/// gate has been reached during the step.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LatchState {
    still_since: Option<f64>,
    reached: bool,
}

/// The state of one gate after an observation.
#[derive(Debug, Clone, PartialEq)]
pub struct GateReport {
    pub satisfied: bool,
    /// Closeness to the goal in [0, 1]; the best frame of a step maximises the mean score.
    pub score: f64,
    /// What the patient must do while the gate does not hold.
    pub hint: Option<String>,
    /// Short label for the gate indicator.
    pub label: String,
}

fn report(label: String, satisfied: bool, score: f64, hint: Option<&str>) -> GateReport {
    GateReport {
        satisfied,
        score: score.clamp(0.0, 1.0),
        hint: if satisfied {
            None
        } else {
            hint.map(str::to_string)
        },
        label,
    }
}

/// Evaluates `gate` on the observations at time `now`, updating its latch.
pub fn evaluate_gate(
    gate: &Gate,
    observations: &Observations,
    now: f64,
    latch: &mut LatchState,
) -> GateReport {
    let metrics = observations.stream(gate.stream()).filter(|m| m.face_found);
    let Some(m) = metrics else {
        latch.still_since = None;
        let label = match gate {
            Gate::FaceFound { stream } => format!("face on {stream:?} camera"),
            _ => gate_label(gate),
        };
        let reached =
            matches!(gate, Gate::YawReached { .. } | Gate::PitchReached { .. }) && latch.reached;
        return report(
            label,
            reached,
            if reached { 1.0 } else { 0.0 },
            Some("Face not found: sit up and look at the camera"),
        );
    };
    let label = gate_label(gate);
    match *gate {
        Gate::FaceFound { .. } => report(label, true, 1.0, None),
        Gate::Frontal { max_degrees, .. } => {
            let (yaw, pitch) = (
                m.yaw_degrees.unwrap_or(f64::NAN),
                m.pitch_degrees.unwrap_or(f64::NAN),
            );
            if yaw.is_nan() || pitch.is_nan() {
                return report(
                    label,
                    false,
                    0.0,
                    Some("Head pose unknown: look at the camera"),
                );
            }
            let worst = yaw.abs().max(pitch.abs());
            let hint = if yaw.abs() >= pitch.abs() {
                if yaw > 0.0 {
                    "Turn your head a little to your right"
                } else {
                    "Turn your head a little to your left"
                }
            } else if pitch > 0.0 {
                "Lower your chin a little"
            } else {
                "Raise your chin a little"
            };
            report(
                label,
                worst <= max_degrees,
                1.0 - worst / (2.0 * max_degrees),
                Some(hint),
            )
        }
        Gate::MouthOpenAtLeast { min_ratio, .. } => match m.mouth_opening {
            Some(r) => report(
                label,
                r >= min_ratio,
                r / min_ratio,
                Some("Open your mouth wider"),
            ),
            None => report(label, false, 0.0, Some("Mouth not found: face the camera")),
        },
        Gate::MouthClosedAtMost { max_ratio, .. } => match m.mouth_opening {
            Some(r) => report(
                label,
                r <= max_ratio,
                1.0 - r / (4.0 * max_ratio),
                Some("Close your mouth"),
            ),
            None => report(label, false, 0.0, Some("Mouth not found: face the camera")),
        },
        Gate::Still {
            max_motion,
            seconds,
            ..
        } => {
            let motion = m.motion.unwrap_or(f64::INFINITY);
            if motion <= max_motion {
                let since = *latch.still_since.get_or_insert(now);
                let held = now - since;
                report(
                    label,
                    held >= seconds,
                    0.5 + 0.5 * (1.0 - motion / max_motion),
                    Some("Hold still"),
                )
            } else {
                latch.still_since = None;
                report(label, false, 0.5 * max_motion / motion, Some("Hold still"))
            }
        }
        Gate::YawReached { degrees, .. } => reached_gate(
            label,
            m.yaw_degrees,
            degrees,
            latch,
            (
                "Turn your head further to your left",
                "Turn your head further to your right",
            ),
        ),
        Gate::PitchReached { degrees, .. } => reached_gate(
            label,
            m.pitch_degrees,
            degrees,
            latch,
            (
                "Tilt your head further back",
                "Bring your chin further down",
            ),
        ),
    }
}

fn reached_gate(
    label: String,
    value: Option<f64>,
    target: f64,
    latch: &mut LatchState,
    hints: (&str, &str),
) -> GateReport {
    if let Some(v) = value {
        if (target > 0.0 && v >= target) || (target < 0.0 && v <= target) {
            latch.reached = true;
        }
    }
    let progress = value.map_or(0.0, |v| v / target);
    let hint = if target > 0.0 { hints.0 } else { hints.1 };
    if latch.reached {
        report(label, true, 1.0, None)
    } else {
        report(label, false, progress, Some(hint))
    }
}

fn gate_label(gate: &Gate) -> String {
    match gate {
        Gate::FaceFound { stream } => format!("face on {stream:?} camera"),
        Gate::Frontal { max_degrees, .. } => format!("facing camera (±{max_degrees:.0}°)"),
        Gate::MouthOpenAtLeast { min_ratio, .. } => format!("mouth open >= {min_ratio:.2}"),
        Gate::MouthClosedAtMost { .. } => "mouth closed".to_string(),
        Gate::Still { seconds, .. } => format!("still for {seconds:.1} s"),
        Gate::YawReached { degrees, .. } => {
            format!(
                "turned {} {:.0}°",
                if *degrees > 0.0 { "left" } else { "right" },
                degrees.abs()
            )
        }
        Gate::PitchReached { degrees, .. } => {
            format!(
                "{} {:.0}°",
                if *degrees > 0.0 {
                    "extension"
                } else {
                    "flexion"
                },
                degrees.abs()
            )
        }
    }
}
