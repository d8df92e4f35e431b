//! The booth's calibration as one value: per stream (frontal, profile, depth) the camera model
//! (intrinsics and distortion) with its RMS, and the rigid transforms between streams, the
//! unit the store versions (`store::calibrations`) and every recording's manifest carries
//! (thesis 4.2.1: the booth's cameras; 5.3.1: the depth sensor's K in eq. 5.1).
//!
//! Whatever uses it asks for a stream's model or the transform between two streams; a stream
//! the calibration does not cover falls back to the nominal intrinsics of its manifest, and
//! [`IntrinsicsOrigin`] says which of the two a millimetre value rests on.

use serde::{Deserialize, Serialize};

use super::{Board, CameraCalibration, CameraModel, Pose, StereoCalibration};
use crate::capture::StreamRole;

/// One stream's solved camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StreamCalibration {
    pub role: StreamRole,
    pub camera: CameraModel,
    /// RMS reprojection error over the views used (pixels).
    pub rms_px: f64,
    pub views_used: usize,
    pub board: Board,
}

impl StreamCalibration {
    pub fn from_solve(role: StreamRole, solve: &CameraCalibration) -> Self {
        StreamCalibration {
            role,
            camera: solve.camera,
            rms_px: solve.rms_px,
            views_used: solve.views_used(),
            board: solve.board,
        }
    }
}

/// The pose of stream `to` relative to stream `from`: `p_to = R p_from + t`, millimetres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StreamExtrinsics {
    pub from: StreamRole,
    pub to: StreamRole,
    pub pose: Pose,
    /// RMS over both images of the board pairs (pixels).
    pub rms_px: f64,
    pub views: usize,
}

impl StreamExtrinsics {
    pub fn from_solve(from: StreamRole, to: StreamRole, solve: &StereoCalibration) -> Self {
        StreamExtrinsics {
            from,
            to,
            pose: solve.a_to_b,
            rms_px: solve.rms_px,
            views: solve.views,
        }
    }
}

/// A booth's cameras and the transforms between them.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoothCalibration {
    pub streams: Vec<StreamCalibration>,
    pub extrinsics: Vec<StreamExtrinsics>,
}

impl BoothCalibration {
    pub fn stream(&self, role: StreamRole) -> Option<&StreamCalibration> {
        self.streams.iter().find(|s| s.role == role)
    }

    /// The transform taking `from`-camera coordinates into the `to` camera: stored directly,
    /// as the inverse of the stored reverse, or through the third stream.
    pub fn transform(&self, from: StreamRole, to: StreamRole) -> Option<Pose> {
        if from == to {
            return Some(Pose {
                rvec: [0.0; 3],
                tvec: [0.0; 3],
            });
        }
        let direct = |a: StreamRole, b: StreamRole| {
            self.extrinsics.iter().find_map(|e| {
                if (e.from, e.to) == (a, b) {
                    Some(e.pose)
                } else if (e.from, e.to) == (b, a) {
                    Some(e.pose.inverse())
                } else {
                    None
                }
            })
        };
        direct(from, to).or_else(|| {
            StreamRole::ALL
                .into_iter()
                .filter(|m| *m != from && *m != to)
                .find_map(|middle| Some(direct(middle, to)?.compose(&direct(from, middle)?)))
        })
    }

    /// Checks what a stored or received calibration must satisfy, naming the field.
    pub fn validate(&self) -> Result<(), String> {
        if self.streams.is_empty() {
            return Err("streams: a calibration needs at least one camera".into());
        }
        for (i, s) in self.streams.iter().enumerate() {
            let c = &s.camera;
            let d = c.distortion.as_array();
            let finite = [c.fx, c.fy, c.cx, c.cy, s.rms_px]
                .iter()
                .chain(d.iter())
                .all(|v| v.is_finite());
            if !finite || c.fx <= 0.0 || c.fy <= 0.0 || c.width == 0 || c.height == 0 {
                return Err(format!(
                    "streams[{i}] ({}): intrinsics must be finite with positive focal lengths and size",
                    s.role.name()
                ));
            }
            if self.streams[..i].iter().any(|o| o.role == s.role) {
                return Err(format!("streams: '{}' listed twice", s.role.name()));
            }
        }
        for (i, e) in self.extrinsics.iter().enumerate() {
            if e.from == e.to {
                return Err(format!(
                    "extrinsics[{i}]: from and to are both '{}'",
                    e.from.name()
                ));
            }
            let finite = e
                .pose
                .rvec
                .iter()
                .chain(e.pose.tvec.iter())
                .all(|v| v.is_finite());
            if !finite || !e.rms_px.is_finite() {
                return Err(format!("extrinsics[{i}]: non-finite pose or RMS"));
            }
        }
        Ok(())
    }
}

/// A stored calibration: the booth's values with their version, date and author.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationInForce {
    /// 1, 2, … in the order they were saved; the latest is in force.
    pub version: u32,
    /// RFC 3339, UTC.
    pub created_at: String,
    /// The account that saved it.
    pub created_by: String,
    pub calibration: BoothCalibration,
}

/// What the intrinsics behind a millimetre value are: a stored calibration (by version) or
/// the nominal values of an uncalibrated booth (a field of view, not a measurement).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", content = "version")]
pub enum IntrinsicsOrigin {
    Calibrated(u32),
    /// Until a calibration is known, a millimetre is nominal.
    #[default]
    Nominal,
}

impl IntrinsicsOrigin {
    pub fn of(calibration: Option<&CalibrationInForce>) -> Self {
        calibration.map_or(IntrinsicsOrigin::Nominal, |c| {
            IntrinsicsOrigin::Calibrated(c.version)
        })
    }

    /// The words shown beside a millimetre value.
    pub fn label(self) -> String {
        match self {
            IntrinsicsOrigin::Calibrated(v) => format!("calibration v{v}"),
            IntrinsicsOrigin::Nominal => "uncalibrated: nominal intrinsics".into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::capture::calibration::Distortion;
    use nalgebra::{Point3, Rotation3, Vector3};

    fn camera() -> CameraModel {
        CameraModel {
            width: 640,
            height: 480,
            fx: 600.0,
            fy: 600.0,
            cx: 319.5,
            cy: 239.5,
            distortion: Distortion::default(),
        }
    }

    fn pose(roll: f64, x: f64) -> Pose {
        Pose::from_rotation(
            &Rotation3::from_euler_angles(roll, 0.2, -0.1),
            &Vector3::new(x, 5.0, -2.0),
        )
    }

    #[test]
    fn transform_inverts_and_chains_stored_extrinsics() {
        let depth_to_frontal = pose(0.05, 25.0);
        let frontal_to_profile = pose(-0.6, 300.0);
        let cal = BoothCalibration {
            streams: vec![],
            extrinsics: vec![
                StreamExtrinsics {
                    from: StreamRole::Depth,
                    to: StreamRole::Frontal,
                    pose: depth_to_frontal,
                    rms_px: 0.2,
                    views: 5,
                },
                StreamExtrinsics {
                    from: StreamRole::Frontal,
                    to: StreamRole::Profile,
                    pose: frontal_to_profile,
                    rms_px: 0.2,
                    views: 5,
                },
            ],
        };
        let p = Point3::new(10.0, -20.0, 400.0);
        let in_frontal = depth_to_frontal.transform(&p);
        let back = cal
            .transform(StreamRole::Frontal, StreamRole::Depth)
            .unwrap()
            .transform(&in_frontal);
        assert!((back - p).norm() < 1e-9);
        let chained = cal
            .transform(StreamRole::Depth, StreamRole::Profile)
            .unwrap()
            .transform(&p);
        assert!((chained - frontal_to_profile.transform(&in_frontal)).norm() < 1e-9);
    }

    #[test]
    fn validate_names_the_bad_field() {
        let mut cal = BoothCalibration {
            streams: vec![StreamCalibration {
                role: StreamRole::Frontal,
                camera: camera(),
                rms_px: 0.1,
                views_used: 10,
                board: Board::new(9, 6, 25.0).unwrap(),
            }],
            extrinsics: vec![],
        };
        assert_eq!(cal.validate(), Ok(()));
        cal.streams.push(cal.streams[0].clone());
        assert!(cal
            .validate()
            .unwrap_err()
            .contains("'frontal' listed twice"));
        cal.streams.pop();
        cal.streams[0].camera.fx = f64::NAN;
        assert!(cal.validate().unwrap_err().contains("streams[0] (frontal)"));
        assert!(BoothCalibration::default().validate().is_err());
    }
}
