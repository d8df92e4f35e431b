//! The provenance stored with each stream's captures ([`CaptureSource`]): the settings' words
//! (`demo`, a device, a recording folder) resolved with what the opened stream reports.

use super::StreamSource;
use crate::capture::provenance::{demo_source, describe_device};
use crate::capture::{CaptureError, StreamInfo};
use crate::domain::CaptureSource;

/// The source of a stream opened from `configured`. Reads a recording's files to hash them
/// (the booth thread calls it before capturing).
pub(super) fn describe(
    configured: &StreamSource,
    info: &StreamInfo,
) -> Result<CaptureSource, CaptureError> {
    match configured {
        StreamSource::Demo => demo_source(),
        StreamSource::Device(text) => describe_device(text, &info.device),
        // An `Off` stream is never opened; should one be, its frames are of no known source.
        StreamSource::Off => Ok(CaptureSource::Unknown),
    }
}

impl super::BoothSettings {
    /// The streams whose frames will not be photographs of the patient, as (role, what
    /// replaces the camera): the demo recording, typed as `demo` or as its folder, or a
    /// synthetic sensor. Cheap (no file is read), for the confirmation before a capture.
    pub fn non_patient_streams(&self) -> Vec<(&'static str, &'static str)> {
        use crate::capture::devices::DeviceSpec;
        use crate::capture::provenance::is_demo_recording;
        [
            ("frontal", &self.frontal),
            ("profile", &self.profile),
            ("depth", &self.depth),
        ]
        .into_iter()
        .filter_map(|(role, source)| match source {
            StreamSource::Demo => Some((role, "the demo recording")),
            StreamSource::Device(text) => match DeviceSpec::parse(text) {
                DeviceSpec::Synthetic => Some((role, "a synthetic sensor")),
                DeviceSpec::Recording(dir) if is_demo_recording(&dir) => {
                    Some((role, "the demo recording"))
                }
                _ => None,
            },
            StreamSource::Off => None,
        })
        .collect()
    }
}
