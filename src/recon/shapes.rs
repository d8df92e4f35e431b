//! Meshes with known geometry, for tests, benchmarks and the demo data: a UV sphere (distances
//! and areas known in closed form) and the synthetic head of `capture::synthetic` in
//! millimetres (the same head the synthetic depth sensor images).

use super::mesh::Mesh;
use crate::capture::synthetic::{head_mesh, HeadShape};
use crate::capture::CaptureError;

/// A sphere of `radius` mm centred at the origin with poles on ±z: `rings` latitude bands and
/// `segments` longitudes, counter-clockwise seen from outside.
pub fn uv_sphere(radius: f64, rings: u32, segments: u32) -> Mesh {
    let rings = rings.max(2);
    let segments = segments.max(3);
    let mut positions = vec![[0.0, 0.0, radius]];
    for i in 1..rings {
        let theta = std::f64::consts::PI * f64::from(i) / f64::from(rings);
        for j in 0..segments {
            let phi = std::f64::consts::TAU * f64::from(j) / f64::from(segments);
            positions.push([
                radius * theta.sin() * phi.cos(),
                radius * theta.sin() * phi.sin(),
                radius * theta.cos(),
            ]);
        }
    }
    positions.push([0.0, 0.0, -radius]);
    let bottom = positions.len() as u32 - 1;
    let ring = |i: u32, j: u32| 1 + (i - 1) * segments + j % segments;
    let mut triangles = Vec::new();
    for j in 0..segments {
        triangles.push([0, ring(1, j), ring(1, j + 1)]);
        for i in 1..rings - 1 {
            triangles.push([ring(i, j), ring(i + 1, j), ring(i + 1, j + 1)]);
            triangles.push([ring(i, j), ring(i + 1, j + 1), ring(i, j + 1)]);
        }
        triangles.push([bottom, ring(rings - 1, j + 1), ring(rings - 1, j)]);
    }
    Mesh {
        positions,
        colors: None,
        triangles,
    }
}

/// The synthetic head (`capture::synthetic::head_mesh`) in millimetres, in the depth sensor's
/// frame convention (face towards −z, y down), with a skin tone shaded by height so that
/// vertex colours are visible.
pub fn synthetic_head(shape: &HeadShape) -> Result<Mesh, CaptureError> {
    let head = head_mesh(shape)?;
    let positions: Vec<[f64; 3]> = head
        .vertices
        .iter()
        .map(|v| [v.x * 1000.0, v.y * 1000.0, v.z * 1000.0])
        .collect();
    let height = shape.semi_axes.y * 1000.0;
    let colors = positions
        .iter()
        .map(|p| {
            let s = (0.85 + 0.15 * (-p[1] / height)).clamp(0.0, 1.0);
            [(224.0 * s) as u8, (172.0 * s) as u8, (150.0 * s) as u8]
        })
        .collect();
    Ok(Mesh {
        positions,
        colors: Some(colors),
        triangles: head.triangles,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Twice the signed volume by the divergence theorem: positive for outward-facing
    /// triangles.
    fn volume(mesh: &Mesh) -> f64 {
        mesh.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|v| glam::DVec3::from_array(mesh.positions[v as usize]));
                a.dot(b.cross(c)) / 6.0
            })
            .sum()
    }

    #[test]
    fn the_sphere_is_closed_outward_and_near_its_analytic_volume() {
        let mesh = uv_sphere(10.0, 60, 90);
        mesh.validate().unwrap();
        assert_eq!(mesh.positions.len(), 2 + 59 * 90);
        assert_eq!(mesh.triangles.len(), 2 * 90 * 59);
        let exact = 4.0 / 3.0 * std::f64::consts::PI * 1000.0;
        // An inscribed polyhedron: slightly smaller, by under 0.2 % at this resolution.
        let v = volume(&mesh);
        assert!(v < exact && v > exact * 0.998, "{v} vs {exact}");
    }

    #[test]
    fn the_head_is_in_millimetres_and_faces_the_sensor() {
        let head = synthetic_head(&HeadShape::default()).unwrap();
        head.validate().unwrap();
        let min_z = head
            .positions
            .iter()
            .map(|p| p[2])
            .fold(f64::INFINITY, f64::min);
        // Nose tip: 95 mm semi-axis plus the 22 mm nose bump, towards −z.
        assert!((-120.0..-100.0).contains(&min_z), "{min_z}");
        assert!(volume(&head) > 0.0);
    }
}
