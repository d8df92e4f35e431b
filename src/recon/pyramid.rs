//! The three-level depth pyramid of thesis 5.3.1: "halving the resolution for each successive
//! level of the pyramid by averaging and sub-sampling the filtered depth map". ICP runs coarse
//! to fine over it (5.3.2) so that larger motions are caught at the coarse levels.

use super::depth_image::{DepthImage, PinholeCamera};

/// Number of pyramid levels (KinectFusion's three).
pub const LEVELS: usize = 3;

/// Half-resolution depth: each output pixel averages the valid readings of its 2×2 block that
/// lie within `max_jump_mm` of the block's nearest reading, so that a block straddling a depth
/// edge takes the foreground and never a depth between the two surfaces. Pairs with
/// [`PinholeCamera::half`].
pub fn half_sample(depth: &DepthImage, max_jump_mm: f32) -> DepthImage {
    let (w, h) = (depth.width / 2, depth.height / 2);
    let mut out = DepthImage::empty(w, h);
    for y in 0..h {
        for x in 0..w {
            let block = [
                depth.at(2 * x, 2 * y),
                depth.at(2 * x + 1, 2 * y),
                depth.at(2 * x, 2 * y + 1),
                depth.at(2 * x + 1, 2 * y + 1),
            ];
            let nearest = block
                .iter()
                .filter(|&&d| d > 0.0)
                .fold(f32::INFINITY, |a, &b| a.min(b));
            if !nearest.is_finite() {
                continue;
            }
            let (sum, n) = block
                .iter()
                .filter(|&&d| d > 0.0 && d - nearest <= max_jump_mm)
                .fold((0.0, 0.0), |(s, n), &d| (s + d, n + 1.0));
            out.mm[y * w + x] = sum / n;
        }
    }
    out
}

/// Levels 0 (the input) to [`LEVELS`] − 1 with their cameras.
pub fn depth_pyramid(
    depth: DepthImage,
    camera: PinholeCamera,
    max_jump_mm: f32,
) -> Vec<(DepthImage, PinholeCamera)> {
    let mut levels = vec![(depth, camera)];
    for _ in 1..LEVELS {
        let (last, cam) = &levels[levels.len() - 1];
        let next = (half_sample(last, max_jump_mm), cam.half());
        levels.push(next);
    }
    levels
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plane_stays_on_its_plane_at_every_level() {
        // Plane z = 500 + 0.5·x_mm seen by a 64×48 camera: back-projected points of every level,
        // with that level's camera, must satisfy the plane equation.
        let camera = PinholeCamera {
            fx: 60.0,
            fy: 60.0,
            cx: 31.5,
            cy: 23.5,
        };
        let mut depth = DepthImage::empty(64, 48);
        for y in 0..48 {
            for x in 0..64 {
                // Ray (a, b, 1): z = 500 + 0.5·a·z  =>  z = 500 / (1 − 0.5·a).
                let a = (x as f32 - camera.cx) / camera.fx;
                depth.mm[y * 64 + x] = 500.0 / (1.0 - 0.5 * a);
            }
        }
        for (level, (d, cam)) in depth_pyramid(depth, camera, 30.0).iter().enumerate() {
            assert_eq!(d.width, 64 >> level);
            for y in 0..d.height {
                for x in 0..d.width {
                    let z = d.at(x, y);
                    let p = cam.ray(x as f32, y as f32) * z;
                    // Depth on a tilted plane is not linear in the pixel coordinates, so
                    // averaging it leaves a second-order error: here under 0.1 mm at level 2.
                    assert!(
                        (p.z - 500.0 - 0.5 * p.x).abs() < 0.1,
                        "level {level} ({x}, {y}): {p:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_block_on_an_edge_takes_the_foreground() {
        let mut depth = DepthImage::empty(2, 2);
        depth.mm = vec![600.0, 700.0, 602.0, 0.0];
        let half = half_sample(&depth, 30.0);
        assert_eq!(half.mm, vec![601.0]);
    }
}
