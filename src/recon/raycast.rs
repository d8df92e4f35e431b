//! Surface prediction (thesis 5.3.4): the zero level set F_k = 0 of the TSDF rendered from a
//! pose by marching each pixel's ray (Parker et al. 1998), giving the model vertex and normal
//! maps V̂, N̂ that the next frame is tracked against (eq. 5.4).
//!
//! A ray skips unallocated blocks in one step (they hold no surface), steps by 0.8·F·μ while
//! it is in free space (F is a distance in units of μ, so the step cannot jump over the
//! surface), and interpolates the crossing from the last positive and the first negative
//! sample. The normal is the normalised gradient of F, which points into free space, i.e.
//! towards the camera.

use nalgebra::{Isometry3, Point3, Vector3};

use super::depth_image::PinholeCamera;
use super::maps::{PointMaps, INVALID};
use super::tsdf::{TsdfVolume, BLOCK_SIDE};

/// Renders the model from `camera_to_world`; vertices and normals in the world frame.
pub fn raycast(
    volume: &TsdfVolume,
    camera: &PinholeCamera,
    width: usize,
    height: usize,
    camera_to_world: &Isometry3<f32>,
) -> PointMaps {
    let mut maps = PointMaps {
        width,
        height,
        vertices: vec![INVALID; width * height],
        normals: vec![INVALID; width * height],
    };
    let Some((lo, hi)) = volume.allocated_bounds() else {
        return maps;
    };
    let Some((x0, x1, y0, y1)) = pixel_bounds(&lo, &hi, camera, width, height, camera_to_world)
    else {
        return maps;
    };
    let origin = camera_to_world.translation.vector;
    let rotation = camera_to_world.rotation;
    let mu = volume.truncation_mm();
    let voxel = volume.voxel_mm();
    let block_mm = voxel * BLOCK_SIDE as f32;
    for y in y0..=y1 {
        for x in x0..=x1 {
            let dir = (rotation * camera.ray(x as f32, y as f32)).normalize();
            let Some((t_enter, t_exit)) = slab(&origin, &dir, &lo, &hi) else {
                continue;
            };
            let mut t = t_enter.max(0.0) + 1e-3;
            let mut previous: Option<(f32, f32)> = None;
            while t < t_exit {
                let p = origin + dir * t;
                let Some(b) = volume.block_of(&p) else {
                    break;
                };
                if !volume.is_allocated(b) {
                    // Jump to where the ray leaves this block.
                    let block_lo = volume.origin() + Vector3::from(b.map(|c| c as f32)) * block_mm;
                    let block_hi = block_lo + Vector3::repeat(block_mm);
                    let exit = slab(&origin, &dir, &block_lo, &block_hi).map_or(t, |(_, e)| e);
                    t = exit.max(t) + 1e-3;
                    previous = None;
                    continue;
                }
                let Some(f) = volume.sample(&p) else {
                    t += voxel;
                    previous = None;
                    continue;
                };
                if let Some((tp, fp)) = previous {
                    if fp > 0.0 && f <= 0.0 {
                        let t_hit = tp + (t - tp) * fp / (fp - f);
                        let hit = origin + dir * t_hit;
                        if let Some(n) = gradient(volume, &hit) {
                            maps.vertices[y * width + x] = hit;
                            maps.normals[y * width + x] = n;
                        }
                        break;
                    }
                    if fp < 0.0 && f > 0.0 {
                        // Leaving a surface from behind: a back face, not visible.
                        break;
                    }
                }
                previous = Some((t, f));
                t += if f > 0.0 {
                    (0.8 * f * mu).max(0.5 * voxel)
                } else {
                    0.5 * voxel
                };
            }
        }
    }
    maps
}

/// Normalised ∇F by central differences of the trilinear interpolation, one voxel apart.
fn gradient(volume: &TsdfVolume, p: &Vector3<f32>) -> Option<Vector3<f32>> {
    let h = volume.voxel_mm();
    let mut g = Vector3::zeros();
    for axis in 0..3 {
        let mut e = Vector3::zeros();
        e[axis] = h;
        g[axis] = volume.sample(&(p + e))? - volume.sample(&(p - e))?;
    }
    let norm = g.norm();
    (norm > 0.0).then(|| g / norm)
}

/// Ray/box intersection by slabs: the parameter interval inside the box, if any.
fn slab(
    origin: &Vector3<f32>,
    dir: &Vector3<f32>,
    lo: &Vector3<f32>,
    hi: &Vector3<f32>,
) -> Option<(f32, f32)> {
    let mut t0 = f32::NEG_INFINITY;
    let mut t1 = f32::INFINITY;
    for axis in 0..3 {
        if dir[axis].abs() < 1e-12 {
            if origin[axis] < lo[axis] || origin[axis] > hi[axis] {
                return None;
            }
            continue;
        }
        let a = (lo[axis] - origin[axis]) / dir[axis];
        let b = (hi[axis] - origin[axis]) / dir[axis];
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
    }
    (t1 > t0.max(0.0)).then_some((t0, t1))
}

/// The pixel rectangle covered by the projection of the box, `None` if it is off screen; the
/// whole image if the camera is inside the box or behind one of its corners.
fn pixel_bounds(
    lo: &Vector3<f32>,
    hi: &Vector3<f32>,
    camera: &PinholeCamera,
    width: usize,
    height: usize,
    camera_to_world: &Isometry3<f32>,
) -> Option<(usize, usize, usize, usize)> {
    let world_to_camera = camera_to_world.inverse();
    let mut u = (f32::INFINITY, f32::NEG_INFINITY);
    let mut v = (f32::INFINITY, f32::NEG_INFINITY);
    for c in 0..8 {
        let corner = Vector3::new(
            if c & 1 == 0 { lo.x } else { hi.x },
            if c & 2 == 0 { lo.y } else { hi.y },
            if c & 4 == 0 { lo.z } else { hi.z },
        );
        let q = world_to_camera * Point3::from(corner);
        if q.z <= 1.0 {
            return Some((0, width - 1, 0, height - 1));
        }
        let (pu, pv) = camera.project(&q.coords);
        u = (u.0.min(pu), u.1.max(pu));
        v = (v.0.min(pv), v.1.max(pv));
    }
    let x0 = u.0.floor().max(0.0);
    let x1 = u.1.ceil().min(width as f32 - 1.0);
    let y0 = v.0.floor().max(0.0);
    let y1 = v.1.ceil().min(height as f32 - 1.0);
    (x0 <= x1 && y0 <= y1).then_some((x0 as usize, x1 as usize, y0 as usize, y1 as usize))
}
