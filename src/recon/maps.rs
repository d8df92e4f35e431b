//! Vertex and normal maps (thesis eqs. 5.1 and 5.2): the filtered depth back-projected to
//! camera-frame points, V_k(u) = D_k(u)·K⁻¹·u̇, and the normal of the local surface,
//! N_k(u) = ν[(V_k(u+1, v) − V_k(u, v)) × (V_k(u, v+1) − V_k(u, v))].
//!
//! Eq. (5.2)'s cross product points away from the camera in the OpenCV convention (x right,
//! y down); the maps store its negative, so that every normal faces the sensor, as the normals
//! of the raycast model (the TSDF gradient, pointing into free space) do.

use nalgebra::Vector3;

use super::depth_image::{DepthImage, PinholeCamera};

/// Marks a pixel without a vertex or normal.
pub const INVALID: Vector3<f32> = Vector3::new(f32::NAN, f32::NAN, f32::NAN);

/// Largest depth difference between neighbours, in pixel footprints (z/f), for a normal to be
/// computed: 8 footprints is an incidence of atan 8 ≈ 83°, past the sensor's own limit, so
/// only depth discontinuities are refused.
const MAX_NEIGHBOUR_JUMP_FOOTPRINTS: f32 = 8.0;

/// Vertex and normal maps of one pyramid level, in one frame (camera or world).
#[derive(Debug, Clone)]
pub struct PointMaps {
    pub width: usize,
    pub height: usize,
    pub vertices: Vec<Vector3<f32>>,
    pub normals: Vec<Vector3<f32>>,
}

/// Whether a map entry holds a value.
pub fn is_valid(v: &Vector3<f32>) -> bool {
    !v.x.is_nan()
}

/// Eq. (5.1): V_k(u) = D_k(u)·K⁻¹·u̇; holes give [`INVALID`].
pub fn vertex_map(depth: &DepthImage, camera: &PinholeCamera) -> Vec<Vector3<f32>> {
    let mut out = vec![INVALID; depth.width * depth.height];
    for y in 0..depth.height {
        for x in 0..depth.width {
            let d = depth.at(x, y);
            if d > 0.0 {
                out[y * depth.width + x] = camera.ray(x as f32, y as f32) * d;
            }
        }
    }
    out
}

/// Eq. (5.2), turned towards the camera; invalid where a neighbour is missing or across a
/// depth discontinuity.
pub fn normal_map(
    vertices: &[Vector3<f32>],
    width: usize,
    height: usize,
    camera: &PinholeCamera,
) -> Vec<Vector3<f32>> {
    let mut out = vec![INVALID; width * height];
    for y in 0..height.saturating_sub(1) {
        for x in 0..width.saturating_sub(1) {
            let i = y * width + x;
            let (v, right, down) = (vertices[i], vertices[i + 1], vertices[i + width]);
            if !(is_valid(&v) && is_valid(&right) && is_valid(&down)) {
                continue;
            }
            let limit = MAX_NEIGHBOUR_JUMP_FOOTPRINTS * v.z / camera.fx;
            if (right.z - v.z).abs() > limit || (down.z - v.z).abs() > limit {
                continue;
            }
            let n = (down - v).cross(&(right - v));
            let norm = n.norm();
            if norm > 0.0 {
                out[i] = n / norm;
            }
        }
    }
    out
}

impl PointMaps {
    /// Eqs. (5.1) and (5.2) for one level, camera frame.
    pub fn from_depth(depth: &DepthImage, camera: &PinholeCamera) -> PointMaps {
        let vertices = vertex_map(depth, camera);
        let normals = normal_map(&vertices, depth.width, depth.height, camera);
        PointMaps {
            width: depth.width,
            height: depth.height,
            vertices,
            normals,
        }
    }

    /// Maps of no pixels, to be filled by [`PointMaps::half_into`] or a raycast.
    pub fn empty() -> PointMaps {
        PointMaps {
            width: 0,
            height: 0,
            vertices: Vec::new(),
            normals: Vec::new(),
        }
    }

    /// Half resolution by averaging the valid vertices (and normals) of each 2×2 block, the
    /// way the raycast model is brought to the coarser ICP levels; pairs with
    /// [`PinholeCamera::half`]. Written into `out`, whose buffers are reused.
    pub fn half_into(&self, out: &mut PointMaps) {
        let (w, h) = (self.width / 2, self.height / 2);
        out.width = w;
        out.height = h;
        out.vertices.clear();
        out.vertices.resize(w * h, INVALID);
        out.normals.clear();
        out.normals.resize(w * h, INVALID);
        let (vertices, normals) = (&mut out.vertices, &mut out.normals);
        for y in 0..h {
            for x in 0..w {
                let mut v_sum = Vector3::zeros();
                let mut n_sum = Vector3::zeros();
                let mut count = 0.0;
                for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    let i = (2 * y + dy) * self.width + 2 * x + dx;
                    if is_valid(&self.vertices[i]) && is_valid(&self.normals[i]) {
                        v_sum += self.vertices[i];
                        n_sum += self.normals[i];
                        count += 1.0;
                    }
                }
                let n_norm = n_sum.norm();
                if count == 4.0 && n_norm > 0.0 {
                    vertices[y * w + x] = v_sum / count;
                    normals[y * w + x] = n_sum / n_norm;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vertices_and_normals_of_a_tilted_plane() {
        let camera = PinholeCamera {
            fx: 100.0,
            fy: 100.0,
            cx: 31.5,
            cy: 23.5,
        };
        // Plane n·p = d with n = (sin 30°, 0, −cos 30°) facing the camera, d = −500·cos 30°.
        let n = Vector3::new(0.5f32, 0.0, -(3f32.sqrt()) / 2.0);
        let d = -500.0 * 3f32.sqrt() / 2.0;
        let mut depth = DepthImage::empty(64, 48);
        for y in 0..48 {
            for x in 0..64 {
                let ray = camera.ray(x as f32, y as f32);
                depth.mm[y * 64 + x] = d / n.dot(&ray);
            }
        }
        let maps = PointMaps::from_depth(&depth, &camera);
        for y in 0..47 {
            for x in 0..63 {
                let i = y * 64 + x;
                let v = maps.vertices[i];
                assert!((n.dot(&v) - d).abs() < 1e-2, "vertex off the plane");
                // The projection of the vertex is the pixel it came from (eq. 5.1 inverts π).
                let (u, w) = camera.project(&v);
                assert!((u - x as f32).abs() < 1e-3 && (w - y as f32).abs() < 1e-3);
                assert!((maps.normals[i] - n).norm() < 1e-3, "{:?}", maps.normals[i]);
            }
        }
        // The last column and row have no right/down neighbour.
        assert!(!is_valid(&maps.normals[63]));
    }

    #[test]
    fn no_normal_across_a_depth_edge() {
        let camera = PinholeCamera {
            fx: 100.0,
            fy: 100.0,
            cx: 1.5,
            cy: 1.5,
        };
        let mut depth = DepthImage::empty(4, 4);
        depth.mm = vec![
            600.0, 600.0, 700.0, 700.0, 600.0, 600.0, 700.0, 700.0, 600.0, 600.0, 700.0, 700.0,
            600.0, 600.0, 700.0, 700.0,
        ];
        let maps = PointMaps::from_depth(&depth, &camera);
        assert!(is_valid(&maps.normals[0]));
        assert!(!is_valid(&maps.normals[1]), "normal across the 100 mm edge");
    }
}
