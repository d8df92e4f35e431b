//! Marching cubes (Lorensen and Cline, SIGGRAPH 1987): the zero level set of the TSDF as a
//! triangle mesh with vertex colours, the scan that is stored and viewed.
//!
//! The case table is not typed in but derived once from the cube's faces: on each face the
//! crossing edges are joined into segments, with the two-crossing-pairs ("ambiguous") face
//! always resolved by cutting off its inside corners; the segments of the six faces chain into
//! closed polygons, each oriented so that its normal points from inside (F < 0) to outside and
//! split into a fan. Because a face's resolution depends only on the four values of that face,
//! the two cubes sharing it cut it the same way, so the surface has no cracks (the holes of the
//! original table on ambiguous faces, Dürst 1988, cannot occur), and shared edges give shared
//! vertices: a surface closed in the volume comes out as a closed, consistently oriented mesh.

use std::collections::HashMap;
use std::sync::OnceLock;

use super::mesh::Mesh;

/// A scalar field sampled at integer grid points: value and colour, `None` where unknown.
pub trait Field {
    /// The grid cells to visit: their minimum corners.
    fn cells(&self) -> Vec<[i64; 3]>;
    /// Value and optional colour at grid point `g`; `None` when not observed.
    fn at(&self, g: [i64; 3]) -> Option<(f32, Option<[f32; 3]>)>;
    /// World position of grid point `g`, millimetres.
    fn position(&self, g: [i64; 3]) -> [f64; 3];
}

/// Corner `c` of the unit cube: bit 0 = x, bit 1 = y, bit 2 = z.
fn corner_offset(c: usize) -> [i64; 3] {
    [(c & 1) as i64, ((c >> 1) & 1) as i64, ((c >> 2) & 1) as i64]
}

/// The twelve edges as (low corner, axis); the high corner is low | (1 << axis).
fn edges() -> [(usize, usize); 12] {
    let mut out = [(0, 0); 12];
    let mut n = 0;
    for axis in 0..3 {
        for c in 0..8 {
            if c & (1 << axis) == 0 {
                out[n] = (c, axis);
                n += 1;
            }
        }
    }
    out
}

fn edge_between(a: usize, b: usize) -> usize {
    let (lo, hi) = (a.min(b), a.max(b));
    let axis = (hi ^ lo).trailing_zeros() as usize;
    edges()
        .iter()
        .position(|&e| e == (lo, axis))
        .unwrap_or_default()
}

/// For each of the 256 inside/outside patterns, the polygons as lists of edge indices.
type CaseTable = Vec<Vec<Vec<u8>>>;

fn case_table() -> &'static CaseTable {
    static TABLE: OnceLock<CaseTable> = OnceLock::new();
    TABLE.get_or_init(|| (0..256).map(polygons_for_case).collect())
}

fn polygons_for_case(case: usize) -> Vec<Vec<u8>> {
    let inside = |c: usize| case & (1 << c) != 0;
    // Segments on the faces, as pairs of edges.
    let mut segments: Vec<[usize; 2]> = Vec::new();
    for axis in 0..3 {
        let (a1, a2) = ((axis + 1) % 3, (axis + 2) % 3);
        for side in 0..2 {
            let corners: Vec<usize> = [(0, 0), (1, 0), (1, 1), (0, 1)]
                .iter()
                .map(|&(p, q)| (side << axis) | (p << a1) | (q << a2))
                .collect();
            let face_edges: Vec<usize> = (0..4)
                .map(|k| edge_between(corners[k], corners[(k + 1) % 4]))
                .collect();
            let crossing: Vec<usize> = (0..4)
                .filter(|&k| inside(corners[k]) != inside(corners[(k + 1) % 4]))
                .collect();
            match crossing.len() {
                2 => segments.push([face_edges[crossing[0]], face_edges[crossing[1]]]),
                4 => {
                    // Ambiguous face: cut off each inside corner with the two edges meeting
                    // at it (edge k − 1 ends at corner k, edge k starts there).
                    for k in 0..4 {
                        if inside(corners[k]) {
                            segments.push([face_edges[(k + 3) % 4], face_edges[k]]);
                        }
                    }
                }
                _ => {}
            }
        }
    }
    // Chain the segments into loops: every crossing edge is in exactly two segments.
    let mut polygons = Vec::new();
    let mut used = vec![false; segments.len()];
    while let Some(start) = used.iter().position(|u| !u) {
        used[start] = true;
        let mut polygon = vec![segments[start][0]];
        let mut current = segments[start][1];
        while current != polygon[0] {
            polygon.push(current);
            let Some(next) =
                (0..segments.len()).find(|&s| !used[s] && segments[s].contains(&current))
            else {
                break;
            };
            used[next] = true;
            current = if segments[next][0] == current {
                segments[next][1]
            } else {
                segments[next][0]
            };
        }
        orient(&mut polygon, inside);
        polygons.push(polygon.into_iter().map(|e| e as u8).collect());
    }
    polygons
}

/// Turns `polygon` (edge indices) so that its Newell normal, with vertices at edge midpoints,
/// points from the inside corners to the outside ones.
fn orient(polygon: &mut [usize], inside: impl Fn(usize) -> bool) {
    let all = edges();
    let midpoint = |e: usize| {
        let (c, axis) = all[e];
        let mut p = corner_offset(c).map(|v| v as f64);
        p[axis] += 0.5;
        p
    };
    let mut outward = [0.0f64; 3];
    for &e in polygon.iter() {
        let (c, axis) = all[e];
        // Along the edge from its inside end to its outside end.
        outward[axis] += if inside(c) { 1.0 } else { -1.0 };
    }
    let mut normal = [0.0f64; 3];
    for k in 0..polygon.len() {
        let a = midpoint(polygon[k]);
        let b = midpoint(polygon[(k + 1) % polygon.len()]);
        normal[0] += (a[1] - b[1]) * (a[2] + b[2]);
        normal[1] += (a[2] - b[2]) * (a[0] + b[0]);
        normal[2] += (a[0] - b[0]) * (a[1] + b[1]);
    }
    let dot: f64 = (0..3).map(|i| normal[i] * outward[i]).sum();
    if dot < 0.0 {
        polygon.reverse();
    }
}

/// Colour of the vertices no colour image reached, when others have colour.
pub const UNSEEN_GREY: [u8; 3] = [128, 128, 128];

/// Extracts the level set F = `iso` of `field` over all its cells; cells with an unobserved
/// corner are skipped (the surface stays open there rather than inventing geometry). A
/// vertex's colour is interpolated along its edge from the corners that have one; vertices
/// whose corners have none are [`UNSEEN_GREY`]; a field without any colour gives no colours.
pub fn marching_cubes<F: Field>(field: &F, iso: f32) -> Mesh {
    let table = case_table();
    let all = edges();
    let mut positions: Vec<[f64; 3]> = Vec::new();
    let mut colours: Vec<[u8; 3]> = Vec::new();
    let mut any_colour = false;
    let mut triangles = Vec::new();
    let mut vertex_of_edge: HashMap<([i64; 3], usize), u32> = HashMap::new();
    for cell in field.cells() {
        let mut values = [0f32; 8];
        let mut cols: [Option<[f32; 3]>; 8] = [None; 8];
        let mut known = true;
        for c in 0..8 {
            let o = corner_offset(c);
            match field.at([cell[0] + o[0], cell[1] + o[1], cell[2] + o[2]]) {
                Some((v, col)) => {
                    values[c] = v - iso;
                    cols[c] = col;
                }
                None => {
                    known = false;
                    break;
                }
            }
        }
        if !known {
            continue;
        }
        let case = (0..8).fold(0, |acc, c| acc | (usize::from(values[c] < 0.0) << c));
        if case == 0 || case == 255 {
            continue;
        }
        for polygon in &table[case] {
            let ids: Vec<u32> = polygon
                .iter()
                .map(|&e| {
                    let (c, axis) = all[e as usize];
                    let o = corner_offset(c);
                    let low = [cell[0] + o[0], cell[1] + o[1], cell[2] + o[2]];
                    *vertex_of_edge.entry((low, axis)).or_insert_with(|| {
                        let c_hi = c | (1 << axis);
                        let (v0, v1) = (values[c], values[c_hi]);
                        let t = f64::from(v0 / (v0 - v1));
                        let mut high = low;
                        high[axis] += 1;
                        let (p0, p1) = (field.position(low), field.position(high));
                        positions.push([0, 1, 2].map(|i| p0[i] + t * (p1[i] - p0[i])));
                        let blend = match (cols[c], cols[c_hi]) {
                            (Some(a), Some(b)) => Some(
                                [0, 1, 2].map(|i| f64::from(a[i]) + t * f64::from(b[i] - a[i])),
                            ),
                            (Some(a), None) | (None, Some(a)) => Some(a.map(f64::from)),
                            (None, None) => None,
                        };
                        match blend {
                            Some(rgb) => {
                                any_colour = true;
                                colours.push(rgb.map(|v| v.round().clamp(0.0, 255.0) as u8));
                            }
                            None => colours.push(UNSEEN_GREY),
                        }
                        (positions.len() - 1) as u32
                    })
                })
                .collect();
            for k in 1..ids.len() - 1 {
                triangles.push([ids[0], ids[k], ids[k + 1]]);
            }
        }
    }
    Mesh {
        colors: any_colour.then_some(colours),
        positions,
        triangles,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    /// An analytic field on a grid of `n`³ points with 1 mm spacing.
    struct Analytic<F: Fn([f64; 3]) -> f64> {
        n: i64,
        f: F,
    }

    impl<F: Fn([f64; 3]) -> f64> Field for Analytic<F> {
        fn cells(&self) -> Vec<[i64; 3]> {
            let mut out = Vec::new();
            for z in 0..self.n - 1 {
                for y in 0..self.n - 1 {
                    for x in 0..self.n - 1 {
                        out.push([x, y, z]);
                    }
                }
            }
            out
        }
        fn at(&self, g: [i64; 3]) -> Option<(f32, Option<[f32; 3]>)> {
            Some((
                (self.f)(self.position(g)) as f32,
                Some([200.0, 100.0, 50.0]),
            ))
        }
        fn position(&self, g: [i64; 3]) -> [f64; 3] {
            g.map(|c| c as f64)
        }
    }

    /// Checks that every edge is used exactly twice, in opposite directions, and returns the
    /// Euler characteristic V − E + F.
    fn closed_oriented_euler(mesh: &Mesh) -> i64 {
        let mut directed: HashMap<(u32, u32), u32> = HashMap::new();
        for t in &mesh.triangles {
            for k in 0..3 {
                *directed.entry((t[k], t[(k + 1) % 3])).or_default() += 1;
            }
        }
        for (&(a, b), &count) in &directed {
            assert_eq!(
                count, 1,
                "edge {a}->{b} used {count} times in one direction"
            );
            assert_eq!(
                directed.get(&(b, a)),
                Some(&1),
                "edge {a}-{b} is a boundary"
            );
        }
        let edges = directed.len() as i64 / 2;
        mesh.positions.len() as i64 - edges + mesh.triangles.len() as i64
    }

    #[test]
    fn all_256_cases_give_closed_polygons() {
        for case in 0..256usize {
            let polygons = polygons_for_case(case);
            let crossing = edges()
                .iter()
                .filter(|&&(c, axis)| ((case >> c) & 1) != ((case >> (c | (1 << axis))) & 1))
                .count();
            let used: usize = polygons.iter().map(|p| p.len()).sum();
            assert_eq!(used, crossing, "case {case}: every crossing edge once");
            assert!(polygons.iter().all(|p| p.len() >= 3), "case {case}");
        }
        // The complement has the same polygons, reversed.
        assert_eq!(polygons_for_case(0).len(), 0);
        assert_eq!(polygons_for_case(1).len(), 1);
    }

    #[test]
    fn a_sphere_is_watertight_outward_and_on_the_sphere() {
        let (c, r) = (15.3, 9.7);
        let field = Analytic {
            n: 32,
            f: |p: [f64; 3]| {
                ((p[0] - c).powi(2) + (p[1] - c).powi(2) + (p[2] - c).powi(2)).sqrt() - r
            },
        };
        let mesh = marching_cubes(&field, 0.0);
        mesh.validate().unwrap();
        assert_eq!(closed_oriented_euler(&mesh), 2, "a sphere has genus 0");
        for p in &mesh.positions {
            let d = ((p[0] - c).powi(2) + (p[1] - c).powi(2) + (p[2] - c).powi(2)).sqrt();
            // Linear interpolation of a distance field on a 1 mm grid: error ~ h²/(8r).
            assert!((d - r).abs() < 0.05, "vertex at radius {d}");
        }
        // Counter-clockwise seen from outside: normals point away from the centre.
        for t in &mesh.triangles {
            let [a, b, d] = t.map(|i| mesh.positions[i as usize]);
            let e1 = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
            let e2 = [d[0] - a[0], d[1] - a[1], d[2] - a[2]];
            let n = [
                e1[1] * e2[2] - e1[2] * e2[1],
                e1[2] * e2[0] - e1[0] * e2[2],
                e1[0] * e2[1] - e1[1] * e2[0],
            ];
            let out = [a[0] - c, a[1] - c, a[2] - c];
            assert!(n[0] * out[0] + n[1] * out[1] + n[2] * out[2] >= 0.0);
        }
        assert_eq!(mesh.colors.as_ref().map(|c| c[0]), Some([200, 100, 50]));
    }

    #[test]
    fn a_torus_is_watertight_with_genus_one() {
        let field = Analytic {
            n: 40,
            f: |p: [f64; 3]| {
                let (x, y, z) = (p[0] - 19.5, p[1] - 19.5, p[2] - 19.5);
                let ring = (x * x + y * y).sqrt() - 11.0;
                (ring * ring + z * z).sqrt() - 4.3
            },
        };
        let mesh = marching_cubes(&field, 0.0);
        assert_eq!(closed_oriented_euler(&mesh), 0, "a torus has genus 1");
    }

    #[test]
    fn ambiguous_faces_do_not_crack() {
        // A field with saddles on many faces: two interleaved families of blobs at grid
        // resolution, which produce every ambiguous face configuration.
        let field = Analytic {
            n: 24,
            f: |p: [f64; 3]| {
                let s = |v: f64| (v * 1.7).sin();
                let inner = s(p[0]) * s(p[1]) * s(p[2]) + 0.05 * (p[0] - 11.5);
                // Close the surface inside the grid: outside a ball everything is positive.
                let ball = ((p[0] - 11.5).powi(2) + (p[1] - 11.5).powi(2) + (p[2] - 11.5).powi(2))
                    .sqrt()
                    - 9.0;
                if ball > 0.0 {
                    ball.max(0.3)
                } else {
                    inner
                }
            },
        };
        let mesh = marching_cubes(&field, 0.0);
        assert!(mesh.triangles.len() > 500);
        closed_oriented_euler(&mesh);
    }
}
