//! Camera trajectories in the TUM RGB-D benchmark's text format (Sturm et al., IROS 2012):
//! one pose per line, `timestamp tx ty tz qx qy qz qw`, seconds and metres, camera to world,
//! `#` starting a comment. `fuse --poses` integrates with such a trajectory instead of
//! tracking, and the benchmark writes the synthetic ground truth in it.

use std::io::Write;
use std::path::Path;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use super::error::ReconError;

/// Largest trajectory file read, so a wrong path cannot make the reader allocate without
/// bound (10 MB is ~150 000 poses, over an hour at 30 Hz).
const MAX_TRAJECTORY_BYTES: u64 = 10 << 20;

/// Largest time difference for a frame to take a trajectory pose, seconds: the TUM tools'
/// default association window.
pub const MAX_ASSOCIATION_S: f64 = 0.02;

/// A timed sequence of camera-to-world poses, translations in millimetres.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Trajectory {
    pub poses: Vec<(f64, Isometry3<f64>)>,
}

impl Trajectory {
    /// Reads a TUM trajectory file; errors name the file and line.
    pub fn read(path: &Path) -> Result<Trajectory, ReconError> {
        let size = std::fs::metadata(path)
            .map_err(|e| ReconError::io(path, e))?
            .len();
        if size > MAX_TRAJECTORY_BYTES {
            return Err(ReconError::Trajectory {
                path: path.to_path_buf(),
                line: 0,
                reason: format!("{size} bytes, more than {MAX_TRAJECTORY_BYTES}"),
            });
        }
        let text = std::fs::read_to_string(path).map_err(|e| ReconError::io(path, e))?;
        Trajectory::parse(&text).map_err(|(line, reason)| ReconError::Trajectory {
            path: path.to_path_buf(),
            line,
            reason,
        })
    }

    /// Parses the text of a trajectory; the error is `(line, reason)`.
    pub fn parse(text: &str) -> Result<Trajectory, (usize, String)> {
        let mut poses: Vec<(f64, Isometry3<f64>)> = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let line_no = i + 1;
            let content = line.split('#').next().unwrap_or("").trim();
            if content.is_empty() {
                continue;
            }
            let fields: Vec<&str> = content.split_whitespace().collect();
            if fields.len() != 8 {
                return Err((
                    line_no,
                    format!(
                        "expected 8 fields 'timestamp tx ty tz qx qy qz qw', found {}",
                        fields.len()
                    ),
                ));
            }
            let mut v = [0f64; 8];
            for (k, (slot, field)) in v.iter_mut().zip(&fields).enumerate() {
                *slot = field
                    .parse::<f64>()
                    .ok()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| {
                        (
                            line_no,
                            format!("field {} ('{field}') is not a finite number", k + 1),
                        )
                    })?;
            }
            let q = Quaternion::new(v[7], v[4], v[5], v[6]);
            let norm = q.norm();
            if (norm - 1.0).abs() > 1e-3 {
                return Err((line_no, format!("quaternion norm {norm:.6} is not 1")));
            }
            if let Some(&(last, _)) = poses.last() {
                if v[0] <= last {
                    return Err((line_no, format!("timestamp {} does not increase", v[0])));
                }
            }
            let pose = Isometry3::from_parts(
                Translation3::new(v[1] * 1000.0, v[2] * 1000.0, v[3] * 1000.0),
                UnitQuaternion::from_quaternion(q),
            );
            poses.push((v[0], pose));
        }
        Ok(Trajectory { poses })
    }

    /// Writes the trajectory in TUM format (metres).
    pub fn write(&self, out: &mut impl Write) -> std::io::Result<()> {
        writeln!(
            out,
            "# timestamp tx ty tz qx qy qz qw (camera to world, metres)"
        )?;
        for (t, pose) in &self.poses {
            let p = pose.translation.vector / 1000.0;
            let q = pose.rotation;
            writeln!(
                out,
                "{t:.9} {:.9} {:.9} {:.9} {:.12} {:.12} {:.12} {:.12}",
                p.x, p.y, p.z, q.i, q.j, q.k, q.w
            )?;
        }
        Ok(())
    }

    /// The pose nearest in time to `t_s`, if within [`MAX_ASSOCIATION_S`].
    pub fn at(&self, t_s: f64) -> Option<Isometry3<f64>> {
        let i = self.poses.partition_point(|(t, _)| *t < t_s);
        [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter_map(|k| self.poses.get(k))
            .map(|(t, p)| ((t - t_s).abs(), p))
            .filter(|(dt, _)| *dt <= MAX_ASSOCIATION_S)
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, p)| *p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_association() {
        let text = "# ground truth\n1.0 0.1 0.2 0.3 0 0 0 1\n1.5 0 0 0.7 0 0.7071067811865476 0 0.7071067811865476  # turned\n";
        let t = Trajectory::parse(text).unwrap();
        assert_eq!(t.poses.len(), 2);
        assert!((t.poses[0].1.translation.vector.x - 100.0).abs() < 1e-9);
        let mut out = Vec::new();
        t.write(&mut out).unwrap();
        let again = Trajectory::parse(std::str::from_utf8(&out).unwrap()).unwrap();
        for (a, b) in t.poses.iter().zip(&again.poses) {
            assert!((a.0 - b.0).abs() < 1e-9);
            assert!((a.1.translation.vector - b.1.translation.vector).norm() < 1e-6);
            assert!(a.1.rotation.angle_to(&b.1.rotation) < 1e-9);
        }
        assert!(t.at(1.015).is_some());
        assert!(t.at(1.03).is_none());
        assert_eq!(t.at(1.49), Some(t.poses[1].1));
    }

    #[test]
    fn errors_name_the_line() {
        assert_eq!(Trajectory::parse("1 2 3\n").unwrap_err().0, 1);
        let e = Trajectory::parse("1 0 0 0 0 0 0 1\n\n2 0 0 0 0 0 0 2\n").unwrap_err();
        assert_eq!(e.0, 3);
        assert!(e.1.contains("norm"), "{}", e.1);
        let e = Trajectory::parse("2 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n").unwrap_err();
        assert!(e.1.contains("increase"));
        let e = Trajectory::parse("1 0 nan 0 0 0 0 1\n").unwrap_err();
        assert!(e.1.contains("field 3"), "{}", e.1);
    }
}
