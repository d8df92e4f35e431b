//! Piecewise affine warp of a landmarked region onto a reference shape (thesis 4.3.2: "we first
//! compute a piecewise affine transform between the landmarks segmenting the oral cavity on each
//! image … and the same landmarks on the mean shape"; the AAM texture warp of thesis 3.2.1).
//!
//! The reference shape is triangulated once; each triangle of the reference and the same
//! triangle of the image's landmarks define one affine map, evaluated through barycentric
//! coordinates: a reference point q = α·a + β·b + γ·c maps to α·a′ + β·b′ + γ·c′. Pixel values
//! are read at the mapped (generally non-integer) position by bilinear interpolation.
//!
//! Triangulation. The oral cavity is the inside of a closed contour (the `mouth_opening` region
//! of the scheme, listed in contour order), a simple polygon that need not be convex (the lower
//! contour follows the tongue). A Delaunay triangulation of its points covers their convex hull,
//! which for a concave contour would pull lip pixels into the texture. We therefore triangulate
//! the polygon itself: ear clipping (Meisters' two-ears theorem guarantees an ear exists) gives
//! a triangulation covering exactly the polygon, and Lawson edge flips on its interior diagonals
//! then make it the constrained Delaunay triangulation, which avoids the slivers ear clipping
//! leaves (a sliver makes the affine map of its triangle badly conditioned).

use image::GrayImage;
use nalgebra::Point2;

/// Why a triangulation or warp failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WarpError {
    #[error("a polygon needs at least 3 vertices, got {count}")]
    TooFewVertices { count: usize },
    #[error("the polygon has no area (its vertices are collinear or coincide)")]
    Degenerate,
    #[error("the polygon is not simple (its contour crosses itself), no ear found with {remaining} vertices left")]
    NotSimple { remaining: usize },
    #[error("triangle {triangle} refers to vertex {vertex}, the shape has {count} points")]
    VertexIndex {
        triangle: usize,
        vertex: usize,
        count: usize,
    },
    #[error("the region maps to ({x:.1}, {y:.1}), outside the {width}×{height} image")]
    OutsideImage {
        x: f64,
        y: f64,
        width: u32,
        height: u32,
    },
    #[error("the sampling grid refers to triangle {triangle}, the triangulation has {count}")]
    TriangleIndex { triangle: usize, count: usize },
    #[error("the reference and target shapes have {reference} and {target} points")]
    ShapeMismatch { reference: usize, target: usize },
}

/// Twice the signed area of triangle abc (positive when counter-clockwise in a y-up frame).
fn orient(a: &Point2<f64>, b: &Point2<f64>, c: &Point2<f64>) -> f64 {
    (b.x - a.x) * (c.y - a.y) - (b.y - a.y) * (c.x - a.x)
}

/// Twice the signed area of a polygon (shoelace).
fn signed_area2(polygon: &[Point2<f64>]) -> f64 {
    (0..polygon.len())
        .map(|i| {
            let (a, b) = (polygon[i], polygon[(i + 1) % polygon.len()]);
            a.x * b.y - b.x * a.y
        })
        .sum()
}

/// Barycentric coordinates (α, β, γ) of `p` in triangle abc, `None` for a degenerate triangle.
pub fn barycentric(
    p: &Point2<f64>,
    a: &Point2<f64>,
    b: &Point2<f64>,
    c: &Point2<f64>,
) -> Option<[f64; 3]> {
    let area = orient(a, b, c);
    if area.abs() <= f64::EPSILON * (b - a).norm_squared().max((c - a).norm_squared()) {
        return None;
    }
    let beta = orient(a, p, c) / area;
    let gamma = orient(a, b, p) / area;
    Some([1.0 - beta - gamma, beta, gamma])
}

/// Whether `d` lies strictly inside the circumcircle of the counter-clockwise triangle abc.
fn in_circumcircle(a: &Point2<f64>, b: &Point2<f64>, c: &Point2<f64>, d: &Point2<f64>) -> bool {
    let (ax, ay) = (a.x - d.x, a.y - d.y);
    let (bx, by) = (b.x - d.x, b.y - d.y);
    let (cx, cy) = (c.x - d.x, c.y - d.y);
    let det = (ax * ax + ay * ay) * (bx * cy - cx * by) - (bx * bx + by * by) * (ax * cy - cx * ay)
        + (cx * cx + cy * cy) * (ax * by - bx * ay);
    let scale = (ax * ax + ay * ay + bx * bx + by * by + cx * cx + cy * cy).powi(2);
    det > 1e-12 * scale
}

/// Constrained Delaunay triangulation of a simple polygon given by its vertices in contour
/// order (either orientation): ear clipping, then Lawson flips of the interior diagonals. The
/// triangles index `polygon` and are counter-clockwise in a y-up frame.
pub fn polygon_triangulation(polygon: &[Point2<f64>]) -> Result<Vec<[usize; 3]>, WarpError> {
    let n = polygon.len();
    if n < 3 {
        return Err(WarpError::TooFewVertices { count: n });
    }
    let area2 = signed_area2(polygon);
    let extent = polygon
        .iter()
        .map(|p| (p - polygon[0]).norm_squared())
        .fold(0.0, f64::max);
    if !area2.is_finite() || area2.abs() <= 1e-12 * extent {
        return Err(WarpError::Degenerate);
    }
    let mut remaining: Vec<usize> = if area2 > 0.0 {
        (0..n).collect()
    } else {
        (0..n).rev().collect()
    };
    let mut triangles = Vec::with_capacity(n - 2);
    while remaining.len() > 3 {
        let m = remaining.len();
        let ear = (0..m).find(|&k| {
            let (ia, ib, ic) = (
                remaining[(k + m - 1) % m],
                remaining[k],
                remaining[(k + 1) % m],
            );
            let (a, b, c) = (&polygon[ia], &polygon[ib], &polygon[ic]);
            if orient(a, b, c) <= 0.0 {
                return false;
            }
            // No other remaining vertex may lie inside or on the candidate ear.
            remaining.iter().all(|&j| {
                if j == ia || j == ib || j == ic {
                    return true;
                }
                let p = &polygon[j];
                !(orient(a, b, p) >= 0.0 && orient(b, c, p) >= 0.0 && orient(c, a, p) >= 0.0)
            })
        });
        let k = ear.ok_or(WarpError::NotSimple { remaining: m })?;
        triangles.push([
            remaining[(k + m - 1) % m],
            remaining[k],
            remaining[(k + 1) % m],
        ]);
        remaining.remove(k);
    }
    if orient(
        &polygon[remaining[0]],
        &polygon[remaining[1]],
        &polygon[remaining[2]],
    ) <= 0.0
    {
        return Err(WarpError::NotSimple { remaining: 3 });
    }
    triangles.push([remaining[0], remaining[1], remaining[2]]);
    lawson_flips(polygon, &mut triangles);
    Ok(triangles)
}

/// Flips interior diagonals that violate the empty-circumcircle property until none does. A
/// diagonal shared by two triangles forming a convex quadrilateral is replaced by the other
/// diagonal; boundary edges are never touched, so the polygon stays covered exactly. Each flip
/// strictly improves the triangulation (Lawson 1977), so the loop terminates; the cap only
/// guards against rounding cycles.
fn lawson_flips(points: &[Point2<f64>], triangles: &mut [[usize; 3]]) {
    let n = points.len();
    let is_boundary = |a: usize, b: usize| (a + 1) % n == b || (b + 1) % n == a;
    let max_flips = 10 * triangles.len() * triangles.len() + 10;
    let mut flips = 0;
    'restart: loop {
        for t in 0..triangles.len() {
            for e in 0..3 {
                let (a, b) = (triangles[t][e], triangles[t][(e + 1) % 3]);
                if is_boundary(a, b) {
                    continue;
                }
                let c = triangles[t][(e + 2) % 3];
                // The neighbour across a→b has that edge as b→a.
                let Some((u, d)) = triangles.iter().enumerate().find_map(|(u, tri)| {
                    (0..3).find_map(|f| {
                        (u != t && tri[f] == b && tri[(f + 1) % 3] == a)
                            .then_some((u, tri[(f + 2) % 3]))
                    })
                }) else {
                    continue;
                };
                let (pa, pb, pc, pd) = (&points[a], &points[b], &points[c], &points[d]);
                let convex = orient(pc, pa, pd) > 0.0 && orient(pd, pb, pc) > 0.0;
                if convex && in_circumcircle(pa, pb, pc, pd) && flips < max_flips {
                    triangles[t] = [c, a, d];
                    triangles[u] = [d, b, c];
                    flips += 1;
                    continue 'restart;
                }
            }
        }
        return;
    }
}

/// Grey value at a non-integer position by bilinear interpolation of the four surrounding pixel
/// centres (pixel centres at integer coordinates), or `None` outside `[0, w−1] × [0, h−1]`.
pub fn bilinear_sample(image: &GrayImage, x: f64, y: f64) -> Option<f64> {
    let (w, h) = image.dimensions();
    if !(x >= 0.0 && y >= 0.0 && x <= f64::from(w) - 1.0 && y <= f64::from(h) - 1.0) {
        return None;
    }
    let (x0, y0) = (x.floor() as u32, y.floor() as u32);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - f64::from(x0), y - f64::from(y0));
    let at = |x: u32, y: u32| f64::from(image.get_pixel(x, y).0[0]);
    let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
    let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
    Some(top * (1.0 - fy) + bottom * fy)
}

/// The piecewise affine map from a reference shape to a target shape over a shared
/// triangulation.
#[derive(Debug, Clone, Copy)]
pub struct PiecewiseAffineWarp<'a> {
    pub triangles: &'a [[usize; 3]],
    pub reference: &'a [Point2<f64>],
    pub target: &'a [Point2<f64>],
}

impl<'a> PiecewiseAffineWarp<'a> {
    /// Checks that the shapes correspond and the triangles index them.
    pub fn new(
        triangles: &'a [[usize; 3]],
        reference: &'a [Point2<f64>],
        target: &'a [Point2<f64>],
    ) -> Result<Self, WarpError> {
        if reference.len() != target.len() {
            return Err(WarpError::ShapeMismatch {
                reference: reference.len(),
                target: target.len(),
            });
        }
        for (triangle, vertices) in triangles.iter().enumerate() {
            if let Some(&vertex) = vertices.iter().find(|&&v| v >= reference.len()) {
                return Err(WarpError::VertexIndex {
                    triangle,
                    vertex,
                    count: reference.len(),
                });
            }
        }
        Ok(PiecewiseAffineWarp {
            triangles,
            reference,
            target,
        })
    }

    /// The triangle containing reference point `q` and its barycentric coordinates there
    /// (points on a shared edge go to the first triangle listed).
    pub fn locate(&self, q: &Point2<f64>) -> Option<(usize, [f64; 3])> {
        const EDGE_TOLERANCE: f64 = 1e-12;
        self.triangles
            .iter()
            .enumerate()
            .find_map(|(t, &[a, b, c])| {
                let weights = barycentric(
                    q,
                    &self.reference[a],
                    &self.reference[b],
                    &self.reference[c],
                )?;
                weights
                    .iter()
                    .all(|&w| w >= -EDGE_TOLERANCE)
                    .then_some((t, weights))
            })
    }

    /// The target position α·a′ + β·b′ + γ·c′ of a point given by its triangle and barycentric
    /// coordinates, `None` for a triangle index out of range.
    pub fn map_barycentric(&self, triangle: usize, weights: &[f64; 3]) -> Option<Point2<f64>> {
        // `new` checked that every triangle's vertices index both shapes.
        let [a, b, c] = *self.triangles.get(triangle)?;
        let (a, b, c) = (&self.target[a], &self.target[b], &self.target[c]);
        Some(Point2::new(
            weights[0] * a.x + weights[1] * b.x + weights[2] * c.x,
            weights[0] * a.y + weights[1] * b.y + weights[2] * c.y,
        ))
    }

    /// The target position of reference point `q`, `None` outside the triangulated region.
    pub fn map(&self, q: &Point2<f64>) -> Option<Point2<f64>> {
        self.locate(q)
            .and_then(|(triangle, weights)| self.map_barycentric(triangle, &weights))
    }
}

/// The reference frame a region is warped into: the pixel centres of a `width`×`height` grid
/// that fall inside the triangulated reference shape, with their triangle and barycentric
/// coordinates precomputed (they depend on the reference shape only).
#[derive(Debug, Clone, PartialEq)]
pub struct SamplingGrid {
    pub width: u32,
    pub height: u32,
    /// (x, y, triangle, weights) of every pixel inside the region, row by row.
    pub pixels: Vec<(u32, u32, usize, [f64; 3])>,
}

impl SamplingGrid {
    /// The pixels of a `width`×`height` grid inside the triangulated `reference` shape.
    pub fn new(
        triangles: &[[usize; 3]],
        reference: &[Point2<f64>],
        width: u32,
        height: u32,
    ) -> Result<SamplingGrid, WarpError> {
        let warp = PiecewiseAffineWarp::new(triangles, reference, reference)?;
        let mut pixels = Vec::new();
        for y in 0..height {
            for x in 0..width {
                if let Some((t, weights)) = warp.locate(&Point2::new(f64::from(x), f64::from(y))) {
                    pixels.push((x, y, t, weights));
                }
            }
        }
        Ok(SamplingGrid {
            width,
            height,
            pixels,
        })
    }

    /// The grey values of `image` at the grid's pixels carried to the image by the warp from the
    /// reference shape to `target` (the image's landmarks of the same region), in grid order.
    pub fn warp_image(
        &self,
        triangles: &[[usize; 3]],
        reference: &[Point2<f64>],
        target: &[Point2<f64>],
        image: &GrayImage,
    ) -> Result<Vec<f64>, WarpError> {
        let warp = PiecewiseAffineWarp::new(triangles, reference, target)?;
        let (width, height) = image.dimensions();
        self.pixels
            .iter()
            .map(|&(_, _, triangle, weights)| {
                let p =
                    warp.map_barycentric(triangle, &weights)
                        .ok_or(WarpError::TriangleIndex {
                            triangle,
                            count: triangles.len(),
                        })?;
                bilinear_sample(image, p.x, p.y).ok_or(WarpError::OutsideImage {
                    x: p.x,
                    y: p.y,
                    width,
                    height,
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A concave 16-point mouth-like contour (the lower side pushed up in the middle, like a
    /// tongue), clockwise in image coordinates.
    fn concave_contour() -> Vec<Point2<f64>> {
        (0..16)
            .map(|k| {
                let t = std::f64::consts::TAU * k as f64 / 16.0;
                let (x, mut y) = (30.0 * t.cos(), 18.0 * t.sin());
                if y > 0.0 {
                    y *= 1.0 - 0.8 * t.cos().abs().mul_add(-1.0, 1.0);
                }
                Point2::new(40.0 + x, 30.0 + y)
            })
            .collect()
    }

    fn total_area(points: &[Point2<f64>], triangles: &[[usize; 3]]) -> f64 {
        triangles
            .iter()
            .map(|&[a, b, c]| orient(&points[a], &points[b], &points[c]) / 2.0)
            .sum()
    }

    #[test]
    fn triangulation_covers_the_polygon_exactly() {
        let polygon = concave_contour();
        let triangles = polygon_triangulation(&polygon).unwrap();
        assert_eq!(triangles.len(), polygon.len() - 2);
        assert!(triangles
            .iter()
            .all(|&[a, b, c]| orient(&polygon[a], &polygon[b], &polygon[c]) > 0.0));
        let area = signed_area2(&polygon).abs() / 2.0;
        assert!((total_area(&polygon, &triangles) - area).abs() < 1e-9 * area);
        // Constrained Delaunay: no interior diagonal is flippable any more.
        let mut flipped = triangles.clone();
        lawson_flips(&polygon, &mut flipped);
        assert_eq!(flipped, triangles);
        // A point in the concavity (outside the polygon, inside its hull) is in no triangle.
        let warp = PiecewiseAffineWarp::new(&triangles, &polygon, &polygon).unwrap();
        assert!(warp.locate(&Point2::new(40.0, 36.5)).is_none());
        assert!(warp.locate(&Point2::new(40.0, 20.0)).is_some());
    }

    #[test]
    fn flat_ellipse_triangulation_is_delaunay_after_the_flips() {
        // A convex polygon where ear clipping from vertex 1 produces a fan; the Delaunay
        // triangulation of points on an ellipse-like curve is different and has larger angles.
        let polygon: Vec<Point2<f64>> = (0..10)
            .map(|k| {
                let t = std::f64::consts::TAU * k as f64 / 10.0;
                Point2::new(50.0 * t.cos(), 10.0 * t.sin())
            })
            .collect();
        let triangles = polygon_triangulation(&polygon).unwrap();
        for &[a, b, c] in &triangles {
            for d in 0..polygon.len() {
                if d != a && d != b && d != c {
                    assert!(!in_circumcircle(
                        &polygon[a],
                        &polygon[b],
                        &polygon[c],
                        &polygon[d]
                    ));
                }
            }
        }
    }

    #[test]
    fn rejects_degenerate_and_self_intersecting_polygons() {
        let line: Vec<Point2<f64>> = (0..5)
            .map(|k| Point2::new(k as f64, 2.0 * k as f64))
            .collect();
        assert_eq!(polygon_triangulation(&line), Err(WarpError::Degenerate));
        assert_eq!(
            polygon_triangulation(&line[..2]),
            Err(WarpError::TooFewVertices { count: 2 })
        );
        let bow_tie = [
            Point2::new(0.0, 0.0),
            Point2::new(10.0, 10.0),
            Point2::new(10.0, 0.0),
            Point2::new(0.0, 10.0),
            Point2::new(-1.0, 5.0),
        ];
        assert!(polygon_triangulation(&bow_tie).is_err());
    }

    #[test]
    fn triangle_vertices_map_exactly() {
        let reference = concave_contour();
        let target: Vec<Point2<f64>> = reference
            .iter()
            .enumerate()
            .map(|(k, p)| {
                Point2::new(
                    3.1 * p.x + 0.4 * p.y + 17.0 + (k % 3) as f64,
                    2.7 * p.y - 5.0,
                )
            })
            .collect();
        let triangles = polygon_triangulation(&reference).unwrap();
        let warp = PiecewiseAffineWarp::new(&triangles, &reference, &target).unwrap();
        for (t, &[a, b, c]) in triangles.iter().enumerate() {
            for (slot, vertex) in [a, b, c].into_iter().enumerate() {
                let mut weights = [0.0; 3];
                weights[slot] = 1.0;
                let mapped = warp.map_barycentric(t, &weights).unwrap();
                assert!((mapped - target[vertex]).norm() < 1e-9);
                // Through point location as well, as the sampling does.
                let (located, bary) = warp.locate(&reference[vertex]).unwrap();
                let mapped = warp.map_barycentric(located, &bary).unwrap();
                assert!((mapped - target[vertex]).norm() < 1e-9, "vertex {vertex}");
            }
        }
    }

    #[test]
    fn warp_reproduces_an_affine_transformed_image_within_one_grey_level() {
        // A smooth reference pattern R(q) on the reference frame; the "photo" shows it through
        // an affine map A: I(A q) = R(q). Warping the photo back onto the reference shape must
        // give R at every region pixel, up to bilinear interpolation of a smooth pattern and
        // the 8-bit quantisation of I.
        let pattern = |q: &Point2<f64>| 128.0 + 60.0 * (q.x / 9.0).sin() + 50.0 * (q.y / 7.0).cos();
        let reference = concave_contour();
        let affine = |q: &Point2<f64>| {
            Point2::new(2.2 * q.x - 0.5 * q.y + 60.0, 0.4 * q.x + 1.9 * q.y + 30.0)
        };
        let inverse = |p: &Point2<f64>| {
            // Inverse of [[2.2, −0.5], [0.4, 1.9]] applied to p − t.
            let (x, y) = (p.x - 60.0, p.y - 30.0);
            let det = 2.2 * 1.9 + 0.5 * 0.4;
            Point2::new((1.9 * x + 0.5 * y) / det, (-0.4 * x + 2.2 * y) / det)
        };
        let target: Vec<Point2<f64>> = reference.iter().map(affine).collect();
        let photo = GrayImage::from_fn(320, 240, |x, y| {
            let q = inverse(&Point2::new(f64::from(x), f64::from(y)));
            image::Luma([pattern(&q).round().clamp(0.0, 255.0) as u8])
        });
        let triangles = polygon_triangulation(&reference).unwrap();
        let grid = SamplingGrid::new(&triangles, &reference, 80, 60).unwrap();
        assert!(
            grid.pixels.len() > 1000,
            "{} region pixels",
            grid.pixels.len()
        );
        let values = grid
            .warp_image(&triangles, &reference, &target, &photo)
            .unwrap();
        for (&(x, y, _, _), value) in grid.pixels.iter().zip(&values) {
            let expected = pattern(&Point2::new(f64::from(x), f64::from(y)));
            assert!(
                (value - expected).abs() <= 1.0,
                "({x}, {y}): {value} vs {expected}"
            );
        }
    }

    #[test]
    fn a_region_leaving_the_image_is_an_error() {
        let reference = concave_contour();
        let target: Vec<Point2<f64>> = reference
            .iter()
            .map(|p| Point2::new(p.x - 30.0, p.y))
            .collect();
        let triangles = polygon_triangulation(&reference).unwrap();
        let grid = SamplingGrid::new(&triangles, &reference, 80, 60).unwrap();
        let photo = GrayImage::new(100, 100);
        assert!(matches!(
            grid.warp_image(&triangles, &reference, &target, &photo),
            Err(WarpError::OutsideImage { .. })
        ));
        assert!(matches!(
            grid.warp_image(&triangles, &reference, &target[..4], &photo),
            Err(WarpError::ShapeMismatch { .. })
        ));
    }

    #[test]
    fn bilinear_sampling_interpolates_between_pixel_centres() {
        let image = GrayImage::from_fn(2, 2, |x, y| image::Luma([(100 * x + 50 * y) as u8]));
        assert_eq!(bilinear_sample(&image, 0.5, 0.5), Some(75.0));
        assert_eq!(bilinear_sample(&image, 1.0, 1.0), Some(150.0));
        assert_eq!(bilinear_sample(&image, 1.01, 0.0), None);
        assert_eq!(bilinear_sample(&image, f64::NAN, 0.0), None);
    }
}
