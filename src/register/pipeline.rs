//! The whole alignment pipeline of thesis 6.2: rigid initialisation (6.2.1) from landmarks —
//! or, without landmarks, point-to-plane ICP from the centroids (`recon::compare`) — then the
//! MPU surface of the scan (6.3–6.6) and the nonrigid fit of (6.14) by (6.19).

use std::time::Instant;

use glam::DVec3;
use serde::Serialize;

use super::error::RegisterError;
use super::harmonics::ManifoldHarmonics;
use super::mpu::{MpuSettings, MpuSurface};
use super::nonrigid::{register_nonrigid, LandmarkPairs, NonrigidResult, NonrigidSettings};
use super::rigid::landmark_similarity;
use crate::recon::compare::{icp_point_to_plane, percentile, Similarity, Surface};
use crate::recon::mesh::Mesh;

/// Landmarks of the template (vertex indices) and of the scan (positions, `None` if missing),
/// in the same order.
#[derive(Debug, Clone, Default)]
pub struct Landmarks {
    pub template_vertices: Vec<usize>,
    pub scan_points: Vec<Option<DVec3>>,
}

#[derive(Debug, Clone, Copy, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum RigidSource {
    Landmarks,
    Icp,
}

#[derive(Debug, Clone, Serialize)]
pub struct RigidReport {
    pub source: RigidSource,
    pub scale: f64,
    pub rotation_degrees: f64,
    pub translation_mm: [f64; 3],
}

#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Timings {
    pub rigid_s: f64,
    pub implicit_surface_s: f64,
    pub nonrigid_s: f64,
}

/// Residuals |𝔡| of the registered template on the scan's implicit surface.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct ResidualStats {
    pub covered_vertices: usize,
    pub mean_abs_mm: f64,
    pub p95_abs_mm: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Registration {
    pub rigid: RigidReport,
    pub mpu_leaves: usize,
    pub nonrigid: NonrigidResult,
    pub residuals: ResidualStats,
    pub timings: Timings,
    /// The registered template (its triangles, the new positions): dense correspondence.
    #[serde(skip)]
    pub mesh: Mesh,
}

/// Registers `template` (with its basis `harmonics`) to `scan`.
pub fn register_scan(
    template: &Mesh,
    harmonics: &ManifoldHarmonics,
    scan: &Mesh,
    landmarks: Option<&Landmarks>,
    mpu: MpuSettings,
    settings: &NonrigidSettings,
) -> Result<Registration, RegisterError> {
    template.validate()?;
    scan.validate()?;
    if scan.triangles.is_empty() {
        return Err(RegisterError::NoTriangles);
    }
    let started = Instant::now();
    let (similarity, source) = match landmarks {
        Some(l) => {
            let template_points = l
                .template_vertices
                .iter()
                .map(|&v| template.positions.get(v).map(|p| DVec3::from_array(*p)))
                .collect::<Vec<_>>();
            if let Some(k) = template_points.iter().position(Option::is_none) {
                return Err(RegisterError::Input {
                    what: "landmarks".into(),
                    reason: format!(
                        "template landmark {k} names vertex {} out of range",
                        l.template_vertices[k]
                    ),
                });
            }
            (
                landmark_similarity(&template_points, &l.scan_points)?,
                RigidSource::Landmarks,
            )
        }
        None => {
            let centroid = |m: &Mesh| {
                m.positions
                    .iter()
                    .map(|p| DVec3::from_array(*p))
                    .sum::<DVec3>()
                    / m.positions.len().max(1) as f64
            };
            let start = Similarity {
                translation: centroid(scan) - centroid(template),
                ..Similarity::IDENTITY
            };
            let surface = Surface::new(scan).map_err(|e| RegisterError::Input {
                what: "scan".into(),
                reason: e.to_string(),
            })?;
            (
                icp_point_to_plane(template, &surface, start, 40).transform,
                RigidSource::Icp,
            )
        }
    };
    let aligned = similarity.transform(template);
    let rigid_s = started.elapsed().as_secs_f64();
    let started = Instant::now();
    let surface = MpuSurface::from_mesh(scan, mpu)?;
    let implicit_surface_s = started.elapsed().as_secs_f64();
    let started = Instant::now();
    let pairs = match landmarks {
        Some(l) => {
            let (vertices, targets) = l
                .template_vertices
                .iter()
                .zip(&l.scan_points)
                .filter_map(|(&v, q)| Some((v, (*q)?)))
                .unzip();
            LandmarkPairs { vertices, targets }
        }
        None => LandmarkPairs::default(),
    };
    let positions: Vec<DVec3> = aligned
        .positions
        .iter()
        .map(|p| DVec3::from_array(*p))
        .collect();
    let nonrigid = register_nonrigid(&positions, harmonics, &surface, None, &pairs, settings)?;
    let nonrigid_s = started.elapsed().as_secs_f64();
    let mut abs: Vec<f64> = nonrigid
        .residuals
        .iter()
        .flatten()
        .map(|d| d.abs())
        .collect();
    abs.sort_by(f64::total_cmp);
    let residuals = ResidualStats {
        covered_vertices: abs.len(),
        mean_abs_mm: abs.iter().sum::<f64>() / abs.len().max(1) as f64,
        p95_abs_mm: if abs.is_empty() {
            f64::NAN
        } else {
            percentile(&abs, 0.95)
        },
    };
    let angle = ((similarity.rotation.x_axis.x
        + similarity.rotation.y_axis.y
        + similarity.rotation.z_axis.z
        - 1.0)
        / 2.0)
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees();
    let mesh = Mesh {
        positions: nonrigid.positions.iter().map(|p| p.to_array()).collect(),
        colors: None,
        triangles: template.triangles.clone(),
    };
    Ok(Registration {
        rigid: RigidReport {
            source,
            scale: similarity.scale,
            rotation_degrees: angle,
            translation_mm: similarity.translation.to_array(),
        },
        mpu_leaves: surface.leaf_count(),
        nonrigid,
        residuals,
        timings: Timings {
            rigid_s,
            implicit_surface_s,
            nonrigid_s,
        },
        mesh,
    })
}
