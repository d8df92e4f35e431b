//! A bounding-volume hierarchy over a mesh's triangles, for the two queries the scan viewer
//! and the scan comparison ask many times: the first triangle a ray hits (picking a point on
//! the surface) and the closest point of the surface to a point (distance maps).
//!
//! Axis-aligned boxes split at the median centroid along the longest axis (Wald, "On fast
//! construction of SAH-based bounding volume hierarchies", 2007, discusses the alternatives;
//! the median split is enough for scan meshes, whose triangles are of similar size). The ray
//! test is Möller–Trumbore ("Fast, minimum storage ray/triangle intersection", 1997); the
//! closest point on a triangle follows Ericson, "Real-Time Collision Detection" (2005) §5.1.5.

use glam::DVec3;

use super::mesh::Mesh;

/// Triangles per leaf: below this the box tests cost more than the triangle tests they save.
const LEAF_SIZE: usize = 4;

#[derive(Debug, Clone, Copy)]
struct Aabb {
    min: DVec3,
    max: DVec3,
}

impl Aabb {
    const EMPTY: Aabb = Aabb {
        min: DVec3::splat(f64::INFINITY),
        max: DVec3::splat(f64::NEG_INFINITY),
    };

    fn grow(&mut self, p: DVec3) {
        self.min = self.min.min(p);
        self.max = self.max.max(p);
    }

    fn union(self, other: Aabb) -> Aabb {
        Aabb {
            min: self.min.min(other.min),
            max: self.max.max(other.max),
        }
    }

    /// Entry distance of the ray into the box, if it enters before `t_max`.
    fn ray_entry(&self, origin: DVec3, inverse_direction: DVec3, t_max: f64) -> Option<f64> {
        let t1 = (self.min - origin) * inverse_direction;
        let t2 = (self.max - origin) * inverse_direction;
        // NaN (0 · ∞ for a ray in a box face's plane) is dropped by min/max.
        let near = t1.min(t2).max_element().max(0.0);
        let far = t1.max(t2).min_element().min(t_max);
        (near <= far).then_some(near)
    }

    /// Squared distance from `p` to the box (0 inside).
    fn distance_squared(&self, p: DVec3) -> f64 {
        let d = (self.min - p).max(p - self.max).max(DVec3::ZERO);
        d.length_squared()
    }
}

#[derive(Debug, Clone, Copy)]
struct Node {
    bounds: Aabb,
    /// Leaf: first index into `order`; inner node: index of the left child (right = left + 1).
    first: u32,
    /// Triangles in a leaf; 0 for an inner node.
    count: u32,
}

/// The hierarchy; it refers to the mesh it was built from by triangle index, so queries take
/// that mesh again.
#[derive(Debug, Clone)]
pub struct Bvh {
    nodes: Vec<Node>,
    /// Triangle indices, grouped by leaf.
    order: Vec<u32>,
}

/// Where a ray meets the surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayHit {
    /// Distance along the ray, in units of the direction's length.
    pub t: f64,
    pub triangle: u32,
    /// Barycentric weights of the triangle's three corners.
    pub barycentric: [f64; 3],
    pub point: [f64; 3],
}

/// The closest point of the surface to a query point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosestPoint {
    pub point: [f64; 3],
    pub triangle: u32,
    pub distance: f64,
    /// Barycentric weights of the closest point in its triangle; a zero weight means it lies
    /// on an edge, two zeros on a vertex.
    pub barycentric: [f64; 3],
}

fn corners(mesh: &Mesh, triangle: u32) -> [DVec3; 3] {
    mesh.triangles[triangle as usize].map(|v| DVec3::from_array(mesh.positions[v as usize]))
}

impl Bvh {
    /// Builds the hierarchy of a mesh that passed [`Mesh::validate`].
    pub fn build(mesh: &Mesh) -> Bvh {
        let count = mesh.triangles.len();
        let mut order: Vec<u32> = (0..count as u32).collect();
        let centroids: Vec<DVec3> = (0..count as u32)
            .map(|t| {
                let [a, b, c] = corners(mesh, t);
                (a + b + c) / 3.0
            })
            .collect();
        let bounds: Vec<Aabb> = (0..count as u32)
            .map(|t| {
                let mut b = Aabb::EMPTY;
                corners(mesh, t).into_iter().for_each(|p| b.grow(p));
                b
            })
            .collect();
        let mut nodes = vec![Node {
            bounds: Aabb::EMPTY,
            first: 0,
            count: 0,
        }];
        // (node, start, end) ranges of `order` still to split; an explicit stack keeps deep
        // degenerate meshes off the call stack.
        let mut pending = vec![(0usize, 0usize, count)];
        while let Some((node, start, end)) = pending.pop() {
            let range = &mut order[start..end];
            let mut node_bounds = Aabb::EMPTY;
            let mut centroid_bounds = Aabb::EMPTY;
            for &t in range.iter() {
                node_bounds = node_bounds.union(bounds[t as usize]);
                centroid_bounds.grow(centroids[t as usize]);
            }
            nodes[node].bounds = node_bounds;
            if range.len() <= LEAF_SIZE {
                nodes[node].first = start as u32;
                nodes[node].count = range.len() as u32;
                continue;
            }
            let extent = centroid_bounds.max - centroid_bounds.min;
            let axis = if extent.x >= extent.y && extent.x >= extent.z {
                0
            } else if extent.y >= extent.z {
                1
            } else {
                2
            };
            let middle = range.len() / 2;
            range.select_nth_unstable_by(middle, |&a, &b| {
                centroids[a as usize][axis].total_cmp(&centroids[b as usize][axis])
            });
            let left = nodes.len();
            nodes.push(Node {
                bounds: Aabb::EMPTY,
                first: 0,
                count: 0,
            });
            nodes.push(Node {
                bounds: Aabb::EMPTY,
                first: 0,
                count: 0,
            });
            nodes[node].first = left as u32;
            pending.push((left, start, start + middle));
            pending.push((left + 1, start + middle, end));
        }
        Bvh { nodes, order }
    }

    /// The nearest intersection of the ray `origin + t·direction`, t ≥ 0, with the mesh, from
    /// either side of the triangles (a reviewer may point through a hole at the inside).
    pub fn intersect_ray(
        &self,
        mesh: &Mesh,
        origin: [f64; 3],
        direction: [f64; 3],
    ) -> Option<RayHit> {
        let origin = DVec3::from_array(origin);
        let direction = DVec3::from_array(direction);
        if mesh.triangles.is_empty() || direction.length_squared() == 0.0 {
            return None;
        }
        let inverse = direction.recip();
        let mut best: Option<RayHit> = None;
        let mut t_max = f64::INFINITY;
        let mut stack = vec![0usize];
        while let Some(index) = stack.pop() {
            let node = &self.nodes[index];
            if node.bounds.ray_entry(origin, inverse, t_max).is_none() {
                continue;
            }
            if node.count == 0 {
                stack.push(node.first as usize);
                stack.push(node.first as usize + 1);
                continue;
            }
            let leaf = &self.order[node.first as usize..(node.first + node.count) as usize];
            for &triangle in leaf {
                let [a, b, c] = corners(mesh, triangle);
                if let Some((t, u, v)) = moller_trumbore(origin, direction, a, b, c) {
                    if t < t_max {
                        t_max = t;
                        best = Some(RayHit {
                            t,
                            triangle,
                            barycentric: [1.0 - u - v, u, v],
                            point: (origin + direction * t).to_array(),
                        });
                    }
                }
            }
        }
        best
    }

    /// The closest point of the mesh's surface to `query`; `None` for a mesh without triangles.
    pub fn closest_point(&self, mesh: &Mesh, query: [f64; 3]) -> Option<ClosestPoint> {
        let p = DVec3::from_array(query);
        let mut best: Option<ClosestPoint> = None;
        let mut best_squared = f64::INFINITY;
        if mesh.triangles.is_empty() {
            return None;
        }
        let mut stack = vec![0usize];
        while let Some(index) = stack.pop() {
            let node = &self.nodes[index];
            if node.bounds.distance_squared(p) >= best_squared {
                continue;
            }
            if node.count == 0 {
                // Visit the nearer child first (pushed last) so the bound tightens early.
                let (l, r) = (node.first as usize, node.first as usize + 1);
                let dl = self.nodes[l].bounds.distance_squared(p);
                let dr = self.nodes[r].bounds.distance_squared(p);
                if dl < dr {
                    stack.push(r);
                    stack.push(l);
                } else {
                    stack.push(l);
                    stack.push(r);
                }
                continue;
            }
            let leaf = &self.order[node.first as usize..(node.first + node.count) as usize];
            for &triangle in leaf {
                let [a, b, c] = corners(mesh, triangle);
                let (point, barycentric) = closest_on_triangle(p, a, b, c);
                let squared = (point - p).length_squared();
                if squared < best_squared {
                    best_squared = squared;
                    best = Some(ClosestPoint {
                        point: point.to_array(),
                        triangle,
                        distance: squared.sqrt(),
                        barycentric,
                    });
                }
            }
        }
        best
    }
}

/// Möller–Trumbore: `(t, u, v)` with the hit at `a + u·(b − a) + v·(c − a)`, or `None` when
/// the ray misses, runs parallel to the plane or the hit is behind the origin.
pub fn moller_trumbore(
    origin: DVec3,
    direction: DVec3,
    a: DVec3,
    b: DVec3,
    c: DVec3,
) -> Option<(f64, f64, f64)> {
    let edge1 = b - a;
    let edge2 = c - a;
    let p = direction.cross(edge2);
    let det = edge1.dot(p);
    // Relative to the edge lengths, so the test does not depend on the mesh's units.
    if det.abs() <= 1e-14 * edge1.length() * edge2.length() * direction.length() {
        return None;
    }
    let inverse = 1.0 / det;
    let s = origin - a;
    let u = s.dot(p) * inverse;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let q = s.cross(edge1);
    let v = direction.dot(q) * inverse;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    let t = edge2.dot(q) * inverse;
    (t >= 0.0).then_some((t, u, v))
}

/// The point of triangle `abc` closest to `p` by Voronoi regions (Ericson §5.1.5), with its
/// barycentric weights.
pub fn closest_on_triangle(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> (DVec3, [f64; 3]) {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return (a, [1.0, 0.0, 0.0]);
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return (b, [0.0, 1.0, 0.0]);
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return (a + ab * v, [1.0 - v, v, 0.0]);
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return (c, [0.0, 0.0, 1.0]);
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return (a + ac * w, [1.0 - w, 0.0, w]);
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (b + (c - b) * w, [0.0, 1.0 - w, w]);
    }
    let denominator = 1.0 / (va + vb + vc);
    let v = vb * denominator;
    let w = vc * denominator;
    (a + ab * v + ac * w, [1.0 - v - w, v, w])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recon::shapes::uv_sphere;
    use rand::{Rng, SeedableRng};

    #[test]
    fn ray_hits_match_brute_force_on_a_sphere() {
        let mesh = uv_sphere(50.0, 40, 60);
        let bvh = Bvh::build(&mesh);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..300 {
            let origin = [
                rng.random_range(-80.0..80.0),
                rng.random_range(-80.0..80.0),
                -200.0,
            ];
            let direction = [
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.3..0.3),
                1.0,
            ];
            let fast = bvh.intersect_ray(&mesh, origin, direction);
            let brute = (0..mesh.triangles.len() as u32)
                .filter_map(|t| {
                    let [a, b, c] = corners(&mesh, t);
                    moller_trumbore(
                        DVec3::from_array(origin),
                        DVec3::from_array(direction),
                        a,
                        b,
                        c,
                    )
                    .map(|(t_hit, _, _)| (t_hit, t))
                })
                .min_by(|x, y| x.0.total_cmp(&y.0));
            assert_eq!(fast.map(|h| (h.t, h.triangle)), brute);
            if let Some(hit) = fast {
                // On the sphere up to its chord error: 50·(1 − cos(π/40)) < 0.16 mm.
                let r = DVec3::from_array(hit.point).length();
                assert!((r - 50.0).abs() < 0.16, "{r}");
            }
        }
    }

    #[test]
    fn closest_points_match_brute_force() {
        let mesh = uv_sphere(30.0, 16, 24);
        let bvh = Bvh::build(&mesh);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for _ in 0..300 {
            let q = [(); 3].map(|_| rng.random_range(-60.0..60.0));
            let fast = bvh.closest_point(&mesh, q).unwrap();
            let brute = (0..mesh.triangles.len() as u32)
                .map(|t| {
                    let [a, b, c] = corners(&mesh, t);
                    (closest_on_triangle(DVec3::from_array(q), a, b, c).0 - DVec3::from_array(q))
                        .length()
                })
                .fold(f64::INFINITY, f64::min);
            assert!(
                (fast.distance - brute).abs() < 1e-12,
                "{} vs {brute}",
                fast.distance
            );
        }
    }

    #[test]
    fn closest_point_on_a_triangle_by_hand() {
        let (a, b, c) = (DVec3::ZERO, DVec3::X * 2.0, DVec3::Y * 2.0);
        // Above the interior: the foot of the perpendicular.
        let (p, w) = closest_on_triangle(DVec3::new(0.5, 0.5, 3.0), a, b, c);
        assert_eq!(p, DVec3::new(0.5, 0.5, 0.0));
        assert_eq!(w, [0.5, 0.25, 0.25]);
        // Beyond the hypotenuse: its midpoint.
        let (p, _) = closest_on_triangle(DVec3::new(2.0, 2.0, 0.0), a, b, c);
        assert_eq!(p, DVec3::new(1.0, 1.0, 0.0));
        // Behind a corner.
        let (p, w) = closest_on_triangle(DVec3::new(-1.0, -1.0, 1.0), a, b, c);
        assert_eq!((p, w), (a, [1.0, 0.0, 0.0]));
    }

    #[test]
    fn a_ray_parallel_to_a_face_or_pointing_away_misses() {
        let mesh = uv_sphere(10.0, 8, 8);
        let bvh = Bvh::build(&mesh);
        assert!(bvh
            .intersect_ray(&mesh, [0.0, 0.0, -50.0], [0.0, 0.0, -1.0])
            .is_none());
        assert!(bvh
            .intersect_ray(&mesh, [0.0, 0.0, -50.0], [0.0, 0.0, 0.0])
            .is_none());
        let hit = bvh
            .intersect_ray(&mesh, [0.0, 0.0, -50.0], [0.0, 0.0, 1.0])
            .unwrap();
        assert!((hit.t - 40.0).abs() < 1e-9, "{}", hit.t);
    }
}
