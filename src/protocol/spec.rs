//! The booth protocol as data: steps, the streams each step records, its instruction and its
//! acceptance gates (thesis 4.2.1: the patient performs "neutral expression, opening the mouth,
//! sticking the tongue out, lateral rotation and vertical extension of the head").

use serde::{Deserialize, Serialize};
use std::path::Path;

/// Format version of protocol files; a file with another version is refused.
pub const PROTOCOL_FORMAT_VERSION: u32 = 1;

/// Folder the application's assets (protocols, illustrations, schemes, demo) ship in; a
/// protocol's illustration paths are relative to it.
pub const UI_ASSETS_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/ui-assets");

/// The default protocol reproducing the thesis booth, shipped with the application.
pub const DEFAULT_PROTOCOL_JSON: &str = include_str!("../../ui-assets/protocols/booth.json");

/// Which camera or sensor of the booth a step records.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StreamRole {
    /// Colour camera facing the patient.
    Frontal,
    /// Colour camera on the patient's left, about 40 cm away (thesis 4.2.1).
    Profile,
    /// Depth sensor facing the patient (thesis 5.3).
    Depth,
}

/// Whether a step keeps one frame or a clip of the movement.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "type", deny_unknown_fields)]
pub enum StepKind {
    /// A still pose: the best frame by gate score is kept.
    Still,
    /// A movement: the best frame and a clip of the last `clip_seconds` are kept.
    Movement { clip_seconds: f64 },
}

/// One acceptance condition over the live gate metrics of one stream.
///
/// Angles are in degrees with the head-pose convention of `vision`: positive yaw turns the
/// face towards the patient's left (the profile camera), positive pitch raises the chin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "gate", deny_unknown_fields)]
pub enum Gate {
    /// A face is found on the stream.
    FaceFound { stream: StreamRole },
    /// The head faces the camera: |yaw| and |pitch| at most `max_degrees`.
    Frontal {
        stream: StreamRole,
        max_degrees: f64,
    },
    /// Inner-lip height over inter-ocular distance at least `min_ratio`.
    MouthOpenAtLeast { stream: StreamRole, min_ratio: f64 },
    /// Inner-lip height over inter-ocular distance at most `max_ratio` (mouth closed).
    MouthClosedAtMost { stream: StreamRole, max_ratio: f64 },
    /// Landmark motion (RMS, in inter-ocular distances per frame) at most `max_motion`,
    /// continuously for `seconds`.
    Still {
        stream: StreamRole,
        max_motion: f64,
        seconds: f64,
    },
    /// Yaw reached `degrees` (sign gives the side) at least once during the step.
    YawReached { stream: StreamRole, degrees: f64 },
    /// Pitch reached `degrees` (sign gives extension or flexion) at least once.
    PitchReached { stream: StreamRole, degrees: f64 },
}

impl Gate {
    /// The stream whose metrics the gate reads.
    pub fn stream(&self) -> StreamRole {
        match self {
            Gate::FaceFound { stream }
            | Gate::Frontal { stream, .. }
            | Gate::MouthOpenAtLeast { stream, .. }
            | Gate::MouthClosedAtMost { stream, .. }
            | Gate::Still { stream, .. }
            | Gate::YawReached { stream, .. }
            | Gate::PitchReached { stream, .. } => *stream,
        }
    }
}

/// One step of the protocol.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepSpec {
    /// Stable identifier, stored with every capture of the step.
    pub id: String,
    /// Short title shown to the operator.
    pub title: String,
    /// What the operator tells the patient.
    pub instruction: String,
    /// Illustration under `ui-assets/`, if any.
    #[serde(default)]
    pub illustration: Option<String>,
    /// Streams recorded by the step.
    pub streams: Vec<StreamRole>,
    pub kind: StepKind,
    /// All gates must hold at once for the countdown to run.
    pub gates: Vec<Gate>,
    /// Countdown length while the gates hold, before the automatic capture.
    pub countdown_seconds: f64,
    /// Why no gate can verify this step's pose, for a step whose gates only check that the
    /// face is there, frontal and still (the upper lip bite: no gate sees whether the lower
    /// teeth cover the upper lip). Such a step never captures by itself: when its gates have
    /// held for the countdown it waits for the operator to confirm the pose.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub operator_confirms: Option<String>,
}

/// A whole protocol, as read from `ui-assets/protocols/*.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Protocol {
    pub format_version: u32,
    pub id: String,
    pub name: String,
    pub steps: Vec<StepSpec>,
}

/// Why a protocol file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    #[error("cannot read protocol file {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("protocol {origin} is not valid JSON: {source}")]
    Json {
        origin: String,
        source: serde_json::Error,
    },
    #[error("protocol {origin}: format version {found} is not supported (this build reads version {PROTOCOL_FORMAT_VERSION})")]
    Version { origin: String, found: u32 },
    #[error("protocol {origin}: {field}: {problem}")]
    Invalid {
        origin: String,
        field: String,
        problem: String,
    },
}

impl Protocol {
    /// The protocol shipped with the application (thesis 4.2.1).
    pub fn default_booth() -> Result<Protocol, ProtocolError> {
        Protocol::from_json(DEFAULT_PROTOCOL_JSON, "ui-assets/protocols/booth.json")
    }

    /// Reads and validates a protocol file.
    pub fn load(path: &Path) -> Result<Protocol, ProtocolError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ProtocolError::Read {
            path: origin.clone(),
            source,
        })?;
        Protocol::from_json(&text, &origin)
    }

    /// Parses and validates protocol JSON; `origin` names the source in errors.
    pub fn from_json(text: &str, origin: &str) -> Result<Protocol, ProtocolError> {
        let protocol: Protocol =
            serde_json::from_str(text).map_err(|source| ProtocolError::Json {
                origin: origin.to_string(),
                source,
            })?;
        if protocol.format_version != PROTOCOL_FORMAT_VERSION {
            return Err(ProtocolError::Version {
                origin: origin.to_string(),
                found: protocol.format_version,
            });
        }
        protocol.validate(origin)?;
        Ok(protocol)
    }

    fn validate(&self, origin: &str) -> Result<(), ProtocolError> {
        let invalid = |field: String, problem: &str| ProtocolError::Invalid {
            origin: origin.to_string(),
            field,
            problem: problem.to_string(),
        };
        if self.steps.is_empty() {
            return Err(invalid(
                "steps".into(),
                "a protocol needs at least one step",
            ));
        }
        let mut seen = std::collections::HashSet::new();
        for (index, step) in self.steps.iter().enumerate() {
            let field = |name: &str| format!("steps[{index}] ({}).{name}", step.id);
            if step.id.trim().is_empty() {
                return Err(invalid(format!("steps[{index}].id"), "must not be empty"));
            }
            if !seen.insert(step.id.as_str()) {
                return Err(invalid(field("id"), "duplicate step id"));
            }
            if step.streams.is_empty() {
                return Err(invalid(
                    field("streams"),
                    "a step records at least one stream",
                ));
            }
            if !(0.0..=60.0).contains(&step.countdown_seconds) {
                return Err(invalid(
                    field("countdown_seconds"),
                    "must be between 0 and 60",
                ));
            }
            if step
                .operator_confirms
                .as_ref()
                .is_some_and(|why| why.trim().is_empty())
            {
                return Err(invalid(
                    field("operator_confirms"),
                    "say why no gate can verify the pose (shown to the operator)",
                ));
            }
            if let StepKind::Movement { clip_seconds } = step.kind {
                if !(clip_seconds > 0.0 && clip_seconds <= 60.0) {
                    return Err(invalid(field("kind.clip_seconds"), "must be in (0, 60]"));
                }
            }
            for (gate_index, gate) in step.gates.iter().enumerate() {
                let gate_field = field(&format!("gates[{gate_index}]"));
                if !step.streams.contains(&gate.stream()) {
                    return Err(invalid(
                        gate_field,
                        "gate reads a stream the step does not record",
                    ));
                }
                let bad = match gate {
                    Gate::Frontal { max_degrees, .. } => {
                        !(*max_degrees > 0.0 && *max_degrees <= 90.0)
                    }
                    Gate::MouthOpenAtLeast { min_ratio, .. } => {
                        !(*min_ratio > 0.0 && *min_ratio < 5.0)
                    }
                    Gate::MouthClosedAtMost { max_ratio, .. } => {
                        !(*max_ratio > 0.0 && *max_ratio < 5.0)
                    }
                    Gate::Still {
                        max_motion,
                        seconds,
                        ..
                    } => !(*max_motion > 0.0 && *seconds > 0.0 && *seconds <= 30.0),
                    Gate::YawReached { degrees, .. } | Gate::PitchReached { degrees, .. } => {
                        !(degrees.abs() > 0.0 && degrees.abs() <= 90.0)
                    }
                    Gate::FaceFound { .. } => false,
                };
                if bad {
                    return Err(invalid(gate_field, "threshold out of its physical range"));
                }
            }
        }
        Ok(())
    }

    /// The step with this id.
    pub fn step(&self, id: &str) -> Option<&StepSpec> {
        self.steps.iter().find(|s| s.id == id)
    }
}

impl StepSpec {
    /// Where the step's illustration is: relative paths are under [`UI_ASSETS_DIR`].
    pub fn illustration_path(&self) -> Option<std::path::PathBuf> {
        self.illustration
            .as_ref()
            .map(|relative| Path::new(UI_ASSETS_DIR).join(relative))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_protocol_reproduces_the_thesis_poses() {
        let p = Protocol::default_booth().unwrap();
        let ids: Vec<&str> = p.steps.iter().map(|s| s.id.as_str()).collect();
        for expected in [
            "frontal_neutral",
            "frontal_mouth_open",
            "frontal_tongue_out",
            "profile_neutral",
            "rotation_left",
            "rotation_right",
            "head_extension",
            "upper_lip_bite",
            "depth_scan",
        ] {
            assert!(ids.contains(&expected), "missing step {expected}");
        }
        let tongue = p.step("frontal_tongue_out").unwrap();
        assert!(tongue
            .gates
            .iter()
            .any(|g| matches!(g, Gate::MouthOpenAtLeast { .. })));
        // No gate sees the lower teeth over the upper lip: the operator confirms that pose, and
        // only that one (every other default step has a gate on the pose itself).
        let confirmed: Vec<&str> = p
            .steps
            .iter()
            .filter(|s| s.operator_confirms.is_some())
            .map(|s| s.id.as_str())
            .collect();
        assert_eq!(confirmed, ["upper_lip_bite"]);
        let scan = p.step("depth_scan").unwrap();
        assert!(scan.streams.contains(&StreamRole::Depth));
        assert!(matches!(scan.kind, StepKind::Movement { clip_seconds } if clip_seconds >= 15.0));
    }

    #[test]
    fn every_default_step_has_a_readable_illustration() {
        for step in Protocol::default_booth().unwrap().steps {
            let path = step
                .illustration_path()
                .unwrap_or_else(|| panic!("{} has no illustration", step.id));
            let image = image::open(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert!(
                image.width() >= 120 && image.height() >= 120,
                "{} is too small to read",
                path.display()
            );
        }
    }

    #[test]
    fn unknown_fields_versions_and_bad_thresholds_are_refused_with_the_field_named() {
        let mut p = Protocol::default_booth().unwrap();
        let typo = DEFAULT_PROTOCOL_JSON.replacen("\"countdown_seconds\"", "\"countdown_secs\"", 1);
        let err = Protocol::from_json(&typo, "typo.json")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("typo.json") && err.contains("countdown_secs"),
            "{err}"
        );

        p.format_version = 7;
        let err = Protocol::from_json(&serde_json::to_string(&p).unwrap(), "v7.json").unwrap_err();
        assert!(matches!(err, ProtocolError::Version { found: 7, .. }));

        let mut p = Protocol::default_booth().unwrap();
        p.steps[0].gates.push(Gate::Frontal {
            stream: StreamRole::Frontal,
            max_degrees: 400.0,
        });
        let err = Protocol::from_json(&serde_json::to_string(&p).unwrap(), "x").unwrap_err();
        assert!(
            err.to_string()
                .contains("steps[0] (frontal_neutral).gates["),
            "{err}"
        );

        let mut p = Protocol::default_booth().unwrap();
        // frontal_tongue_out records the frontal camera only.
        p.steps[2].gates.push(Gate::FaceFound {
            stream: StreamRole::Depth,
        });
        let err = Protocol::from_json(&serde_json::to_string(&p).unwrap(), "x").unwrap_err();
        assert!(err.to_string().contains("does not record"), "{err}");
    }
}
