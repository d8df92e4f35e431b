//! Where a stored capture's pixels came from: a device in front of the patient, a recording
//! replayed, the demo recording shipped with the application, or a synthetic sensor.
//!
//! The thesis cohort (4.2.2) is only meaningful if every photograph is of the patient it is
//! filed under. The booth can also replay recordings and the bundled demo portrait in place of
//! cameras, so each capture records its source ([`CaptureSource`]), and a consultation is
//! summarised by the kinds of its captures ([`SourceSummary`]) wherever it is shown, exported or
//! trained on: demo and synthetic captures are never patient data.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// The source of one capture, as stored with it (migration 0005).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum CaptureSource {
    /// A live camera or depth sensor.
    Device {
        /// What the operator configured (`/dev/video0`, a camera index or name, `openni2:URI`).
        spec: String,
        /// What the device reported: product name and bus path or serial.
        description: String,
    },
    /// A recording folder replayed in place of a device.
    Recording {
        path: String,
        /// SHA-256 over the recording's files (relative path, length and bytes of each, in
        /// path order), so the same take is recognised wherever it is copied.
        sha256: String,
        /// The recording's own description of the device it was made with.
        description: String,
    },
    /// The demo recording shipped in `ui-assets/demo` (a public-domain portrait, not a
    /// patient).
    Demo { path: String, sha256: String },
    /// A synthetic sensor or generated frames.
    Synthetic { description: String },
    /// Stored before sources were recorded (schema version 4 or older); never written anew.
    Unknown,
}

/// The kind of a [`CaptureSource`], as stored in `captures.source_kind`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SourceKind {
    Device,
    Recording,
    Demo,
    Synthetic,
    Unknown,
}

impl SourceKind {
    pub const ALL: [SourceKind; 5] = [
        SourceKind::Device,
        SourceKind::Recording,
        SourceKind::Demo,
        SourceKind::Synthetic,
        SourceKind::Unknown,
    ];

    /// The stored text.
    pub fn as_str(self) -> &'static str {
        match self {
            SourceKind::Device => "device",
            SourceKind::Recording => "recording",
            SourceKind::Demo => "demo",
            SourceKind::Synthetic => "synthetic",
            SourceKind::Unknown => "unknown",
        }
    }

    pub fn parse(text: &str) -> Option<SourceKind> {
        SourceKind::ALL.into_iter().find(|k| k.as_str() == text)
    }

    /// Whether captures of this kind may be photographs of the patient: demo and synthetic
    /// frames never are, and frames of unknown source may be the demo (the booth's default
    /// before sources were recorded), so neither may train a clinical model.
    pub fn may_be_patient_data(self) -> bool {
        matches!(self, SourceKind::Device | SourceKind::Recording)
    }
}

impl CaptureSource {
    pub fn kind(&self) -> SourceKind {
        match self {
            CaptureSource::Device { .. } => SourceKind::Device,
            CaptureSource::Recording { .. } => SourceKind::Recording,
            CaptureSource::Demo { .. } => SourceKind::Demo,
            CaptureSource::Synthetic { .. } => SourceKind::Synthetic,
            CaptureSource::Unknown => SourceKind::Unknown,
        }
    }

    /// One line for the operator: "the DEMO recording (sha256 1a2b…)", "device /dev/video0 (…)".
    pub fn describe(&self) -> String {
        let short = |hash: &str| hash.chars().take(12).collect::<String>();
        match self {
            CaptureSource::Device { spec, description } => {
                format!("device {spec} ({description})")
            }
            CaptureSource::Recording { path, sha256, .. } => {
                format!("recording {path} (sha256 {}…)", short(sha256))
            }
            // The demo's folder is the application's own: its hash says which demo it was.
            CaptureSource::Demo { sha256, .. } => {
                format!("the DEMO recording (sha256 {}…)", short(sha256))
            }
            CaptureSource::Synthetic { description } => format!("SYNTHETIC {description}"),
            CaptureSource::Unknown => "source not recorded".into(),
        }
    }
}

/// How many of a consultation's captures came from each kind of source.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SourceSummary {
    pub captures: BTreeMap<SourceKind, u64>,
}

impl SourceSummary {
    pub fn add(&mut self, kind: SourceKind, count: u64) {
        *self.captures.entry(kind).or_default() += count;
    }

    pub fn is_empty(&self) -> bool {
        self.captures.values().all(|&n| n == 0)
    }

    pub fn has(&self, kind: SourceKind) -> bool {
        self.captures.get(&kind).is_some_and(|&n| n > 0)
    }

    /// Whether every capture may be of the patient (see [`SourceKind::may_be_patient_data`]);
    /// true for a consultation without captures.
    pub fn is_patient_data(&self) -> bool {
        self.captures
            .iter()
            .all(|(kind, &n)| n == 0 || kind.may_be_patient_data())
    }

    /// The export's `source` column: the kinds present, joined by `+` in a fixed order
    /// (`device`, `demo`, `device+demo`…); empty without captures.
    pub fn column_text(&self) -> String {
        self.captures
            .iter()
            .filter(|(_, &n)| n > 0)
            .map(|(kind, _)| kind.as_str())
            .collect::<Vec<_>>()
            .join("+")
    }

    /// The mark shown beside the consultation, when it is not plain device data: "DEMO",
    /// "SYNTHETIC", "SOURCE NOT RECORDED" or "RECORDING" (the strongest present).
    pub fn mark(&self) -> Option<&'static str> {
        if self.has(SourceKind::Demo) {
            Some("DEMO")
        } else if self.has(SourceKind::Synthetic) {
            Some("SYNTHETIC")
        } else if self.has(SourceKind::Unknown) {
            Some("SOURCE NOT RECORDED")
        } else if self.has(SourceKind::Recording) {
            Some("RECORDING")
        } else {
            None
        }
    }

    /// The sentence a clinician reads next to the mark.
    pub fn warning(&self) -> Option<String> {
        let mark = self.mark()?;
        Some(match mark {
            "DEMO" => "DEMO — captures replayed from the demo recording, not photographs of this patient; never used for training".into(),
            "SYNTHETIC" => "SYNTHETIC — captures from a synthetic sensor, not photographs of this patient; never used for training".into(),
            "SOURCE NOT RECORDED" => "SOURCE NOT RECORDED — captures stored before their source was recorded (they may be the demo); retake them to use them for training".into(),
            _ => "RECORDING — captures replayed from a recording, not taken live at this consultation".into(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_marks_the_strongest_kind_and_excludes_non_patient_data() {
        let mut summary = SourceSummary::default();
        assert!(summary.is_empty() && summary.is_patient_data());
        assert_eq!(
            (summary.column_text(), summary.mark()),
            (String::new(), None)
        );
        summary.add(SourceKind::Device, 3);
        assert!(summary.is_patient_data());
        assert_eq!(summary.mark(), None);
        summary.add(SourceKind::Recording, 1);
        assert_eq!(summary.mark(), Some("RECORDING"));
        assert!(summary.is_patient_data());
        summary.add(SourceKind::Demo, 2);
        assert_eq!(summary.column_text(), "device+recording+demo");
        assert_eq!(summary.mark(), Some("DEMO"));
        assert!(!summary.is_patient_data());
        let mut unknown = SourceSummary::default();
        unknown.add(SourceKind::Unknown, 1);
        assert!(!unknown.is_patient_data());
    }

    #[test]
    fn sources_round_trip_through_json_with_their_kind() {
        let source = CaptureSource::Recording {
            path: "/data/take1".into(),
            sha256: "ab".repeat(32),
            description: "Logitech C920 usb-0000:00:14.0-1".into(),
        };
        let json = serde_json::to_string(&source).unwrap();
        assert!(json.starts_with("{\"kind\":\"recording\""), "{json}");
        assert_eq!(
            serde_json::from_str::<CaptureSource>(&json).unwrap(),
            source
        );
        for kind in SourceKind::ALL {
            assert_eq!(SourceKind::parse(kind.as_str()), Some(kind));
            assert_eq!(
                serde_json::to_string(&kind).unwrap(),
                format!("\"{}\"", kind.as_str())
            );
        }
    }
}
