//! Distance from points to a triangle mesh, the measure of reconstruction error against the
//! synthetic sensor's ground truth (issue 14's "mean vertex-to-truth distance"). Triangles
//! are binned in a uniform grid; a query searches cubic shells of cells around its point until
//! no unsearched cell can hold anything closer than the best triangle found.

use std::collections::HashMap;

use nalgebra::Vector3;

/// A triangle mesh prepared for distance queries.
pub struct MeshDistance {
    corners: Vec<[Vector3<f64>; 3]>,
    cell: f64,
    grid: HashMap<[i64; 3], Vec<u32>>,
}

impl MeshDistance {
    /// Bins the triangles of `positions`/`triangles` (any length unit) in cells of `cell`.
    pub fn new(positions: &[[f64; 3]], triangles: &[[u32; 3]], cell: f64) -> MeshDistance {
        let corners: Vec<[Vector3<f64>; 3]> = triangles
            .iter()
            .filter(|t| t.iter().all(|&i| (i as usize) < positions.len()))
            .map(|t| t.map(|i| Vector3::from(positions[i as usize])))
            .collect();
        let mut grid: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
        for (index, tri) in corners.iter().enumerate() {
            let lo = tri[0].inf(&tri[1]).inf(&tri[2]);
            let hi = tri[0].sup(&tri[1]).sup(&tri[2]);
            let (a, b) = (cell_of(&lo, cell), cell_of(&hi, cell));
            for z in a[2]..=b[2] {
                for y in a[1]..=b[1] {
                    for x in a[0]..=b[0] {
                        grid.entry([x, y, z]).or_default().push(index as u32);
                    }
                }
            }
        }
        MeshDistance {
            corners,
            cell,
            grid,
        }
    }

    /// Unsigned distance from `p` to the nearest triangle; `None` for an empty mesh.
    pub fn distance(&self, p: &Vector3<f64>) -> Option<f64> {
        if self.corners.is_empty() {
            return None;
        }
        let centre = cell_of(p, self.cell);
        let mut best = f64::INFINITY;
        let mut ring: i64 = 0;
        loop {
            for z in -ring..=ring {
                for y in -ring..=ring {
                    for x in -ring..=ring {
                        if x.abs().max(y.abs()).max(z.abs()) != ring {
                            continue;
                        }
                        let key = [centre[0] + x, centre[1] + y, centre[2] + z];
                        for &t in self.grid.get(&key).into_iter().flatten() {
                            best = best.min(point_triangle_distance(p, &self.corners[t as usize]));
                        }
                    }
                }
            }
            // Every point in an unsearched cell is at least `ring · cell` away.
            if best <= ring as f64 * self.cell || ring > 10_000 {
                return Some(best);
            }
            ring += 1;
        }
    }
}

fn cell_of(p: &Vector3<f64>, cell: f64) -> [i64; 3] {
    [
        (p.x / cell).floor() as i64,
        (p.y / cell).floor() as i64,
        (p.z / cell).floor() as i64,
    ]
}

/// Distance to the closest point of a triangle (Ericson, "Real-Time Collision Detection",
/// 2005, §5.1.5: Voronoi regions of the vertices, edges and face).
pub fn point_triangle_distance(p: &Vector3<f64>, t: &[Vector3<f64>; 3]) -> f64 {
    let [a, b, c] = t;
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(&ap), ac.dot(&ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return ap.norm();
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(&bp), ac.dot(&bp));
    if d3 >= 0.0 && d4 <= d3 {
        return bp.norm();
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return (p - (a + ab * v)).norm();
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(&cp), ac.dot(&cp));
    if d6 >= 0.0 && d5 <= d6 {
        return cp.norm();
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return (p - (a + ac * w)).norm();
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (p - (b + (c - b) * w)).norm();
    }
    let denom = 1.0 / (va + vb + vc);
    let (v, w) = (vb * denom, vc * denom);
    (p - (a + ab * v + ac * w)).norm()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distances_to_a_triangle_by_region() {
        let t = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(4.0, 0.0, 0.0),
            Vector3::new(0.0, 4.0, 0.0),
        ];
        // Above the face, beyond a vertex, beyond an edge, beyond the hypotenuse.
        assert!((point_triangle_distance(&Vector3::new(1.0, 1.0, 3.0), &t) - 3.0).abs() < 1e-12);
        assert!((point_triangle_distance(&Vector3::new(-3.0, -4.0, 0.0), &t) - 5.0).abs() < 1e-12);
        assert!((point_triangle_distance(&Vector3::new(2.0, -2.0, 0.0), &t) - 2.0).abs() < 1e-12);
        let d = point_triangle_distance(&Vector3::new(3.0, 3.0, 0.0), &t);
        assert!((d - 2f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn grid_search_matches_brute_force() {
        // A fan of small triangles; queries near and far.
        let mut positions = vec![[0.0, 0.0, 0.0]];
        let mut triangles = Vec::new();
        for k in 0..24 {
            let a = k as f64 * std::f64::consts::TAU / 24.0;
            positions.push([10.0 * a.cos(), 10.0 * a.sin(), (a * 3.0).sin()]);
        }
        for k in 0..24u32 {
            triangles.push([0, 1 + k, 1 + (k + 1) % 24]);
        }
        let index = MeshDistance::new(&positions, &triangles, 1.5);
        for q in [[0.5, 0.2, 2.0], [30.0, -4.0, 1.0], [7.0, 7.0, -0.5]] {
            let p = Vector3::from(q);
            let brute = triangles
                .iter()
                .map(|t| {
                    point_triangle_distance(&p, &t.map(|i| Vector3::from(positions[i as usize])))
                })
                .fold(f64::INFINITY, f64::min);
            assert!((index.distance(&p).unwrap() - brute).abs() < 1e-12);
        }
    }
}
