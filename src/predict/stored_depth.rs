//! Depth registered to a stored colour capture (issue 14), the input the millimetre features
//! need (`docs/morphometry.md`, "Millimetre distances"): for a landmarked frontal or profile
//! capture, the depth frame of the same step nearest its timestamp, registered into that
//! colour camera by [`register_depth`] (thesis eq. 5.1: back-projection through the depth
//! camera, the booth's transform, projection into the colour camera).
//!
//! The cameras are those in force when the frames were stored — the capture's `intrinsics`
//! quality key names the calibration version or says nominal (`booth::writer`) — never the
//! calibration in force today: a later recalibration does not change what an old capture
//! measured. A stream the calibration does not cover at the frame's size falls back to the
//! nominal intrinsics the writer stored with the frame ([`NOMINAL_INTRINSICS_KEY`] for colour,
//! `booth::fuser::DEPTH_INTRINSICS_KEY` for depth), and the millimetres are then marked
//! [`IntrinsicsOrigin::Nominal`]. The transform between the depth camera and the colour camera
//! exists only in a calibration (stereo views of the board): without one, depth cannot be
//! registered to a separate webcam at all, and the millimetre features are missing with that
//! reason rather than guessed from a nominal rig.

use std::collections::HashMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::booth::fuser::{DEPTH_INTRINSICS_KEY, DEPTH_SCALE_KEY};
use crate::capture::calibration::reproject::register_depth;
use crate::capture::calibration::{CalibrationInForce, CameraModel, Distortion, IntrinsicsOrigin};
use crate::capture::frame::{decode_png, DecodedPng};
use crate::capture::{Intrinsics, StreamRole};
use crate::morphometry::DepthView;
use crate::store::captures::CaptureRecord;
use crate::store::{RowId, Store, StoreError};

/// Quality key of a colour capture holding its stream's nominal intrinsics ([`Intrinsics`] as
/// JSON), written by the booth with every colour frame.
pub const NOMINAL_INTRINSICS_KEY: &str = "nominal_intrinsics";

/// A depth frame farther than this from the colour frame (microseconds) is not used. The
/// booth takes each stream's frame nearest the step's best frame (`booth::frames`), so on a
/// 30 fps sensor the two are at most half a frame (17 ms) apart; a still step's gates held
/// the head within 4 % of the face size per second, so 100 ms allows a late frame or two at
/// well under a millimetre of movement, and refuses a frame from another moment of the step.
pub const MAX_DEPTH_GAP_US: u64 = 100_000;

/// Where a step's registered depth came from: its provenance, stored with every millimetre.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DepthProvenance {
    /// The landmarked colour capture the depth was registered to.
    pub colour_capture: RowId,
    /// The depth capture registered.
    pub depth_capture: RowId,
    /// |t_colour − t_depth| in microseconds.
    pub gap_us: u64,
    /// The intrinsics and transform the registration used.
    pub origin: IntrinsicsOrigin,
}

/// Stored calibration versions read once per run.
#[derive(Default)]
pub struct CalibrationVersions {
    versions: HashMap<u32, Option<CalibrationInForce>>,
}

impl CalibrationVersions {
    fn get(
        &mut self,
        store: &Store,
        version: u32,
    ) -> Result<Option<&CalibrationInForce>, StoreError> {
        if !self.versions.contains_key(&version) {
            let read = store.calibration_version(version)?;
            self.versions.insert(version, read);
        }
        Ok(self.versions.get(&version).and_then(Option::as_ref))
    }
}

/// What [`registered_depth`] found: the registered map with its provenance, or why there is
/// none (shown as the reason the step's millimetre features are missing).
pub type DepthLookup = Result<(DepthView, DepthProvenance), String>;

fn origin_of(capture: &CaptureRecord) -> IntrinsicsOrigin {
    capture
        .capture
        .quality
        .get("intrinsics")
        .and_then(|v| serde_json::from_value(v.clone()).ok())
        .unwrap_or(IntrinsicsOrigin::Nominal)
}

fn pinhole(intrinsics: Intrinsics, width: u32, height: u32) -> CameraModel {
    CameraModel {
        width,
        height,
        fx: intrinsics.fx,
        fy: intrinsics.fy,
        cx: intrinsics.cx,
        cy: intrinsics.cy,
        distortion: Distortion::default(),
    }
}

fn stored_intrinsics(capture: &CaptureRecord, key: &str) -> Option<Intrinsics> {
    let k: Intrinsics = serde_json::from_value(capture.capture.quality.get(key)?.clone()).ok()?;
    let usable = [k.fx, k.fy, k.cx, k.cy].iter().all(|v| v.is_finite()) && k.fx > 0.0 && k.fy > 0.0;
    usable.then_some(k)
}

/// The camera of `role` at `size`: the calibration's where it covers the stream at that size,
/// else the nominal intrinsics stored with the frame under `key`. The flag says whether the
/// calibration's was used.
fn camera_for(
    calibration: Option<&CalibrationInForce>,
    role: StreamRole,
    size: (u32, u32),
    capture: &CaptureRecord,
    key: &str,
) -> Result<(CameraModel, bool), String> {
    let calibrated = calibration
        .and_then(|c| c.calibration.stream(role))
        .map(|s| s.camera)
        .filter(|camera| (camera.width, camera.height) == size);
    if let Some(camera) = calibrated {
        return Ok((camera, true));
    }
    let nominal = stored_intrinsics(capture, key).ok_or_else(|| {
        format!(
            "{} capture {} records no usable intrinsics ({key})",
            role.name(),
            capture.id
        )
    })?;
    Ok((pinhole(nominal, size.0, size.1), false))
}

fn image_size(
    store: &Store,
    capture: &CaptureRecord,
) -> Result<Result<(u32, u32), String>, StoreError> {
    Ok(store
        .media_info(&capture.capture.media)?
        .and_then(|m| m.dimensions)
        .ok_or_else(|| format!("capture {} records no image size", capture.id)))
}

/// The depth frame of `colour`'s step nearest its timestamp among `depth` (the consultation's
/// depth captures in force), registered into the colour camera. Store failures are errors;
/// everything about the captures themselves (no depth on the step, too far apart in time, no
/// calibrated transform, an unreadable frame) is a reason in the `Err` of the lookup.
pub fn registered_depth(
    store: &Store,
    colour: &CaptureRecord,
    depth: &[CaptureRecord],
    calibrations: &mut CalibrationVersions,
) -> Result<DepthLookup, StoreError> {
    let role = match colour.capture.stream_role.as_str() {
        "frontal" => StreamRole::Frontal,
        "profile" => StreamRole::Profile,
        other => {
            return Ok(Err(format!(
                "capture {} is a {other} frame, not colour",
                colour.id
            )))
        }
    };
    let step = &colour.capture.protocol_step;
    let gap = |d: &CaptureRecord| {
        d.capture
            .frame_time_us
            .abs_diff(colour.capture.frame_time_us)
    };
    let Some(nearest) = depth
        .iter()
        .filter(|d| d.capture.protocol_step == *step && d.capture.stream_role == "depth")
        .min_by_key(|d| gap(d))
    else {
        return Ok(Err(format!("no depth frame was stored on step {step}")));
    };
    let gap_us = gap(nearest);
    if gap_us > MAX_DEPTH_GAP_US {
        return Ok(Err(format!(
            "the nearest depth frame (capture {}) is {:.0} ms from the colour frame, more than {} ms",
            nearest.id,
            gap_us as f64 / 1000.0,
            MAX_DEPTH_GAP_US / 1000
        )));
    }
    let calibration = match origin_of(colour) {
        IntrinsicsOrigin::Calibrated(version) => match calibrations.get(store, version)? {
            Some(c) => Some(c),
            None => {
                return Ok(Err(format!(
                    "capture {} names calibration v{version}, which is not stored",
                    colour.id
                )))
            }
        },
        IntrinsicsOrigin::Nominal => None,
    };
    let Some(calibration) = calibration else {
        return Ok(Err(format!(
            "the booth was not calibrated when capture {} was taken: the depth camera's pose \
             relative to the {} camera is unknown (calibrate the booth with the board seen by both)",
            colour.id,
            role.name()
        )));
    };
    let Some(depth_to_colour) = calibration.calibration.transform(StreamRole::Depth, role) else {
        return Ok(Err(format!(
            "calibration v{} has no transform between the depth and {} cameras",
            calibration.version,
            role.name()
        )));
    };
    let colour_size = match image_size(store, colour)? {
        Ok(size) => size,
        Err(reason) => return Ok(Err(reason)),
    };
    let depth_size = match image_size(store, nearest)? {
        Ok(size) => size,
        Err(reason) => return Ok(Err(reason)),
    };
    let cameras = camera_for(
        Some(calibration),
        role,
        colour_size,
        colour,
        NOMINAL_INTRINSICS_KEY,
    )
    .and_then(|c| {
        let d = camera_for(
            Some(calibration),
            StreamRole::Depth,
            depth_size,
            nearest,
            DEPTH_INTRINSICS_KEY,
        )?;
        Ok((c, d))
    });
    let ((colour_camera, colour_calibrated), (depth_camera, depth_calibrated)) = match cameras {
        Ok(cameras) => cameras,
        Err(reason) => return Ok(Err(reason)),
    };
    let Some(scale_mm) = nearest
        .capture
        .quality
        .get(DEPTH_SCALE_KEY)
        .and_then(serde_json::Value::as_f64)
    else {
        return Ok(Err(format!(
            "depth capture {} records no depth scale ({DEPTH_SCALE_KEY})",
            nearest.id
        )));
    };
    let bytes = store.read_media(&nearest.capture.media)?;
    let label = format!("depth capture {}", nearest.id);
    let values = match decode_png(&bytes, depth_size.0, depth_size.1, Path::new(&label), false) {
        Ok(DecodedPng::Gray16(values)) => values,
        Ok(DecodedPng::Rgb8(_)) => return Ok(Err(format!("{label} is a colour image, not depth"))),
        Err(e) => return Ok(Err(e.to_string())),
    };
    let registered = match register_depth(
        &values,
        scale_mm,
        &depth_camera,
        &depth_to_colour,
        &colour_camera,
    ) {
        Ok(registered) => registered,
        Err(e) => return Ok(Err(format!("{label}: {e}"))),
    };
    let origin = if colour_calibrated && depth_calibrated {
        IntrinsicsOrigin::Calibrated(calibration.version)
    } else {
        IntrinsicsOrigin::Nominal
    };
    Ok(Ok((
        DepthView {
            width: registered.width,
            height: registered.height,
            depth_mm: registered.depth_mm,
            intrinsics: colour_camera.intrinsics(),
            distortion: colour_camera.distortion,
            origin,
        },
        DepthProvenance {
            colour_capture: colour.id,
            depth_capture: nearest.id,
            gap_us,
            origin,
        },
    )))
}
