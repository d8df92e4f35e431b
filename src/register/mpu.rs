//! The implicit surface of a scan by multilevel partition of unity (MPU; Ohtake, Belyaev,
//! Alexa, Turk and Seidel, SIGGRAPH 2003; thesis 6.2.2, eqs. 6.3–6.6): the signed distance
//! 𝔡 of eq. (6.2) that the data term (6.15) evaluates at every template vertex, with no
//! correspondence search.
//!
//! - An octree over the bounding cube of the scan's vertices. Each cell, with centre cᵢ and
//!   main diagonal d, fits a local approximant Qᵢ to the points in the ball of radius
//!   Rᵢ = α d (α = 0.75, Ohtake's value).
//! - The approximant is the bivariate quadratic polynomial only (the thesis drops the general
//!   quadric, 6.2.2): in a frame with origin at the weighted centroid and axis w the weighted
//!   mean normal, h = A u² + B uv + C v² + D u + E v + F by weighted least squares, and
//!   Qᵢ(x) = h(x) − poly(u(x), v(x)), positive on the side the normals point to (outside).
//! - The cell is subdivided while the Taubin max-norm error (6.6)
//!   ε = max |Q(pᵢ)| / |∇Q(pᵢ)| over the ball exceeds ε₀, or while the ball's normals point to
//!   both sides of w (the polynomial cannot hold two sheets).
//! - The N_min rule of the thesis: a ball with fewer than N_min points is grown (×1.25 per
//!   step) until it holds N_min and the cell becomes a leaf, whatever its error. A child whose
//!   initial ball holds no point at all is dropped (there is no surface to approximate there).
//! - Blending (6.3, 6.4) with the quadratic B-spline weights of (6.5),
//!   wᵢ(x) = b(3|x − cᵢ| / (2Rᵢ) + 3/2), supported on |x − cᵢ| < Rᵢ.
//!
//! Away from every leaf's support 𝔡 is undefined and [`MpuSurface::distance`] says so.

use glam::DVec3;
use nalgebra::{Matrix6, Vector6};

use super::error::RegisterError;
use crate::recon::mesh::Mesh;

/// Settings of the MPU construction.
#[derive(Debug, Clone, Copy)]
pub struct MpuSettings {
    /// Rᵢ = α dᵢ.
    pub alpha: f64,
    /// ε₀ of the subdivision test, mm.
    pub max_error: f64,
    /// N_min of the thesis.
    pub min_points: usize,
    /// Deepest octree level.
    pub max_depth: u32,
}

impl Default for MpuSettings {
    fn default() -> Self {
        MpuSettings {
            alpha: 0.75,
            max_error: 0.1,
            min_points: 15,
            max_depth: 9,
        }
    }
}

/// One leaf: its support ball and the bivariate quadratic Qᵢ in its local frame.
#[derive(Debug, Clone)]
struct Leaf {
    centre: DVec3,
    radius: f64,
    origin: DVec3,
    e1: DVec3,
    e2: DVec3,
    w: DVec3,
    /// A, B, C, D, E, F of h = A u² + B uv + C v² + D u + E v + F.
    coefficients: [f64; 6],
}

impl Leaf {
    /// Qᵢ(x) and ∇Qᵢ(x).
    fn eval(&self, x: DVec3) -> (f64, DVec3) {
        let r = x - self.origin;
        let (u, v, h) = (r.dot(self.e1), r.dot(self.e2), r.dot(self.w));
        let [a, b, c, d, e, f] = self.coefficients;
        let poly = a * u * u + b * u * v + c * v * v + d * u + e * v + f;
        let pu = 2.0 * a * u + b * v + d;
        let pv = b * u + 2.0 * c * v + e;
        (h - poly, self.w - self.e1 * pu - self.e2 * pv)
    }
}

/// Octree node for evaluation: the leaves below it and how far their supports reach.
#[derive(Debug, Clone)]
struct Node {
    centre: DVec3,
    reach: f64,
    children: Vec<usize>,
    leaf: Option<usize>,
}

/// The MPU implicit surface of a point set with normals.
#[derive(Debug, Clone)]
pub struct MpuSurface {
    leaves: Vec<Leaf>,
    nodes: Vec<Node>,
}

/// The quadratic B-spline b(t) on [0, 3] and its derivative.
fn bspline(t: f64) -> (f64, f64) {
    if !(0.0..3.0).contains(&t) {
        (0.0, 0.0)
    } else if t < 1.0 {
        (0.5 * t * t, t)
    } else if t < 2.0 {
        (0.5 * (-2.0 * t * t + 6.0 * t - 3.0), -2.0 * t + 3.0)
    } else {
        (0.5 * (3.0 - t).powi(2), t - 3.0)
    }
}

/// The weight wᵢ(x) of eq. (6.5) and its gradient.
fn weight(x: DVec3, centre: DVec3, radius: f64) -> (f64, DVec3) {
    let r = x - centre;
    let dist = r.length();
    let (b, db) = bspline(1.5 * dist / radius + 1.5);
    let grad = if dist > 0.0 {
        r * (db * 1.5 / (radius * dist))
    } else {
        DVec3::ZERO
    };
    (b, grad)
}

/// A uniform grid over the points for ball queries.
struct PointGrid {
    origin: DVec3,
    cell: f64,
    dims: [usize; 3],
    start: Vec<u32>,
    items: Vec<u32>,
}

impl PointGrid {
    fn new(points: &[DVec3], origin: DVec3, size: f64) -> PointGrid {
        let per_axis = ((points.len() as f64 / 4.0).cbrt().ceil() as usize).clamp(1, 128);
        let cell = size / per_axis as f64;
        let dims = [per_axis; 3];
        let index = |p: DVec3| -> usize {
            let q = ((p - origin) / cell).floor();
            let c = |v: f64, d: usize| (v.max(0.0) as usize).min(d - 1);
            c(q.x, dims[0]) + dims[0] * (c(q.y, dims[1]) + dims[1] * c(q.z, dims[2]))
        };
        let mut counts = vec![0u32; dims[0] * dims[1] * dims[2] + 1];
        for p in points {
            counts[index(*p) + 1] += 1;
        }
        for i in 1..counts.len() {
            counts[i] += counts[i - 1];
        }
        let mut fill = counts.clone();
        let mut items = vec![0u32; points.len()];
        for (i, p) in points.iter().enumerate() {
            let c = index(*p);
            items[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
        PointGrid {
            origin,
            cell,
            dims,
            start: counts,
            items,
        }
    }

    fn within(&self, points: &[DVec3], centre: DVec3, radius: f64, out: &mut Vec<u32>) {
        out.clear();
        let lo = ((centre - radius - self.origin) / self.cell).floor();
        let hi = ((centre + radius - self.origin) / self.cell).floor();
        let range = |l: f64, h: f64, d: usize| {
            let l = l.max(0.0) as usize;
            let h = (h.max(-1.0) + 1.0).min(d as f64) as usize;
            l.min(d)..h
        };
        let r2 = radius * radius;
        for z in range(lo.z, hi.z, self.dims[2]) {
            for y in range(lo.y, hi.y, self.dims[1]) {
                for x in range(lo.x, hi.x, self.dims[0]) {
                    let c = x + self.dims[0] * (y + self.dims[1] * z);
                    for &i in &self.items[self.start[c] as usize..self.start[c + 1] as usize] {
                        if (points[i as usize] - centre).length_squared() < r2 {
                            out.push(i);
                        }
                    }
                }
            }
        }
    }
}

/// Area-weighted vertex normals of a mesh (the normals the local fits use).
pub fn vertex_normals(mesh: &Mesh) -> Vec<DVec3> {
    let mut normals = vec![DVec3::ZERO; mesh.positions.len()];
    for t in &mesh.triangles {
        let p = |k: usize| DVec3::from_array(mesh.positions[t[k] as usize]);
        let n = (p(1) - p(0)).cross(p(2) - p(0));
        for &v in t {
            normals[v as usize] += n;
        }
    }
    normals.iter().map(|n| n.normalize_or_zero()).collect()
}

struct Builder<'a> {
    points: &'a [DVec3],
    normals: &'a [DVec3],
    grid: PointGrid,
    settings: MpuSettings,
    leaves: Vec<Leaf>,
    nodes: Vec<Node>,
    scratch: Vec<u32>,
}

impl Builder<'_> {
    /// Weighted least-squares fit of the bivariate quadratic to the points `ball` around
    /// `centre` (weights of eq. 6.5), its Taubin error (6.6) and whether the normals agree.
    fn fit(&self, centre: DVec3, radius: f64, ball: &[u32]) -> Option<(Leaf, f64, bool)> {
        let mut wsum = 0.0;
        let (mut origin, mut normal) = (DVec3::ZERO, DVec3::ZERO);
        for &i in ball {
            let (w, _) = weight(self.points[i as usize], centre, radius);
            let w = w.max(1e-6);
            wsum += w;
            origin += self.points[i as usize] * w;
            normal += self.normals[i as usize] * w;
        }
        let w = normal.try_normalize()?;
        origin /= wsum;
        let e1 = w.any_orthonormal_vector();
        let e2 = w.cross(e1);
        let mut ata = Matrix6::<f64>::zeros();
        let mut atb = Vector6::<f64>::zeros();
        for &i in ball {
            let p = self.points[i as usize];
            let (wt, _) = weight(p, centre, radius);
            let wt = wt.max(1e-6);
            let r = p - origin;
            let (u, v, h) = (r.dot(e1), r.dot(e2), r.dot(w));
            let row = Vector6::new(u * u, u * v, v * v, u, v, 1.0);
            ata += row * row.transpose() * wt;
            atb += row * (h * wt);
        }
        // A tiny ridge keeps flat or nearly collinear balls solvable (their quadratic terms
        // are then simply undetermined and go to zero).
        let scale = ata.trace().max(f64::MIN_POSITIVE);
        for k in 0..6 {
            ata[(k, k)] += 1e-12 * scale;
        }
        let x = ata.cholesky()?.solve(&atb);
        let leaf = Leaf {
            centre,
            radius,
            origin,
            e1,
            e2,
            w,
            coefficients: [x[0], x[1], x[2], x[3], x[4], x[5]],
        };
        let mut error = 0.0f64;
        let mut one_sheet = true;
        for &i in ball {
            let (q, g) = leaf.eval(self.points[i as usize]);
            error = error.max(q.abs() / g.length().max(1e-12));
            one_sheet &= self.normals[i as usize].dot(w) > 0.0;
        }
        Some((leaf, error, one_sheet))
    }

    /// Builds the subtree of the cell (centre, edge length) and returns its node index.
    fn cell(&mut self, centre: DVec3, edge: f64, depth: u32) -> Option<usize> {
        let diagonal = edge * 3f64.sqrt();
        let mut radius = self.settings.alpha * diagonal;
        let mut ball = std::mem::take(&mut self.scratch);
        self.grid.within(self.points, centre, radius, &mut ball);
        if ball.is_empty() && depth > 0 {
            self.scratch = ball;
            return None;
        }
        let mut grown = false;
        while ball.len() < self.settings.min_points {
            radius *= 1.25;
            grown = true;
            self.grid.within(self.points, centre, radius, &mut ball);
        }
        let fitted = self.fit(centre, radius, &ball);
        self.scratch = ball;
        let node = self.nodes.len();
        self.nodes.push(Node {
            centre,
            reach: 0.0,
            children: Vec::new(),
            leaf: None,
        });
        let subdivide = depth < self.settings.max_depth
            && !grown
            && match &fitted {
                Some((_, error, one_sheet)) => *error > self.settings.max_error || !one_sheet,
                None => true,
            };
        if subdivide {
            let mut reach = 0.0f64;
            for k in 0..8 {
                let offset = DVec3::new(
                    if k & 1 == 0 { -0.25 } else { 0.25 },
                    if k & 2 == 0 { -0.25 } else { 0.25 },
                    if k & 4 == 0 { -0.25 } else { 0.25 },
                ) * edge;
                if let Some(child) = self.cell(centre + offset, edge / 2.0, depth + 1) {
                    reach = reach.max(
                        (self.nodes[child].centre - centre).length() + self.nodes[child].reach,
                    );
                    self.nodes[node].children.push(child);
                }
            }
            self.nodes[node].reach = reach;
        } else if let Some((leaf, _, _)) = fitted {
            self.nodes[node].leaf = Some(self.leaves.len());
            self.nodes[node].reach = radius;
            self.leaves.push(leaf);
        }
        Some(node)
    }
}

/// The signed distance 𝔡(x) and its gradient.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImplicitValue {
    pub distance: f64,
    pub gradient: DVec3,
}

impl MpuSurface {
    /// The MPU surface of a scan's vertices with its area-weighted vertex normals.
    pub fn from_mesh(mesh: &Mesh, settings: MpuSettings) -> Result<MpuSurface, RegisterError> {
        mesh.validate()?;
        let normals = vertex_normals(mesh);
        let (points, normals): (Vec<DVec3>, Vec<DVec3>) = mesh
            .positions
            .iter()
            .zip(normals)
            .filter(|(_, n)| *n != DVec3::ZERO)
            .map(|(p, n)| (DVec3::from_array(*p), n))
            .unzip();
        MpuSurface::new(&points, &normals, settings)
    }

    /// The MPU surface of oriented points.
    pub fn new(
        points: &[DVec3],
        normals: &[DVec3],
        settings: MpuSettings,
    ) -> Result<MpuSurface, RegisterError> {
        if points.len() < settings.min_points.max(6) || points.len() != normals.len() {
            return Err(RegisterError::Input {
                what: "implicit surface".into(),
                reason: format!(
                    "{} oriented points, at least N_min = {} needed",
                    points.len(),
                    settings.min_points.max(6)
                ),
            });
        }
        let (lo, hi) = points.iter().fold(
            (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
            |(lo, hi), p| (lo.min(*p), hi.max(*p)),
        );
        let edge = (hi - lo).max_element().max(1e-9) * 1.05;
        let centre = (lo + hi) / 2.0;
        let origin = centre - DVec3::splat(edge / 2.0);
        let mut builder = Builder {
            points,
            normals,
            grid: PointGrid::new(points, origin, edge),
            settings,
            leaves: Vec::new(),
            nodes: Vec::new(),
            scratch: Vec::new(),
        };
        builder.cell(centre, edge, 0);
        if builder.leaves.is_empty() {
            return Err(RegisterError::Input {
                what: "implicit surface".into(),
                reason: "no local fit succeeded (all normals zero?)".into(),
            });
        }
        Ok(MpuSurface {
            leaves: builder.leaves,
            nodes: builder.nodes,
        })
    }

    pub fn leaf_count(&self) -> usize {
        self.leaves.len()
    }

    /// 𝔡(x) = Σ φᵢ(x) Qᵢ(x) (eqs. 6.3, 6.4) and its gradient, or `None` outside every support.
    pub fn distance(&self, x: DVec3) -> Option<ImplicitValue> {
        let (mut sw, mut swq) = (0.0, 0.0);
        let (mut sgw, mut sg) = (DVec3::ZERO, DVec3::ZERO);
        let mut stack = vec![0usize];
        while let Some(n) = stack.pop() {
            let node = &self.nodes[n];
            if (x - node.centre).length() >= node.reach {
                continue;
            }
            if let Some(l) = node.leaf {
                let leaf = &self.leaves[l];
                let (w, gw) = weight(x, leaf.centre, leaf.radius);
                if w > 0.0 {
                    let (q, gq) = leaf.eval(x);
                    sw += w;
                    swq += w * q;
                    sgw += gw;
                    sg += gw * q + gq * w;
                }
            }
            stack.extend_from_slice(&node.children);
        }
        if sw <= 1e-12 {
            return None;
        }
        let distance = swq / sw;
        // ∇(Σwq / Σw) = (Σ(∇w q + w ∇q) − 𝔡 Σ∇w) / Σw.
        Some(ImplicitValue {
            distance,
            gradient: (sg - sgw * distance) / sw,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::register::harmonics::tests::icosphere;

    /// On and near a sphere of radius r the MPU value is the signed distance r' − r within
    /// 1 % of r (the tolerance), and its gradient points radially.
    #[test]
    fn sphere_distance_within_one_percent_of_the_radius() {
        let r = 60.0;
        let mesh = icosphere(r, 4);
        let mpu = MpuSurface::from_mesh(&mesh, MpuSettings::default()).unwrap();
        assert!(mpu.leaf_count() > 8);
        let mut worst = 0.0f64;
        for k in 0..400 {
            // Directions on a Fibonacci sphere, radii r − 5 … r + 5 mm.
            let z = 1.0 - 2.0 * (k as f64 + 0.5) / 400.0;
            let phi = k as f64 * 2.399_963_229_728_653;
            let dir = DVec3::new(
                (1.0 - z * z).sqrt() * phi.cos(),
                (1.0 - z * z).sqrt() * phi.sin(),
                z,
            );
            let rho = r + 5.0 * ((k % 11) as f64 / 5.0 - 1.0);
            let v = mpu.distance(dir * rho).expect("inside the supports");
            worst = worst.max((v.distance - (rho - r)).abs());
            assert!(
                v.gradient.normalize().dot(dir) > 0.99,
                "gradient {:?} at {dir:?}",
                v.gradient
            );
        }
        assert!(worst < 0.01 * r, "worst distance error {worst} mm");
        assert!(mpu.distance(DVec3::splat(10.0 * r)).is_none());
    }

    /// The analytic gradient of the blend matches central differences.
    #[test]
    fn gradient_matches_finite_differences() {
        let mesh = icosphere(40.0, 3);
        let mpu = MpuSurface::from_mesh(&mesh, MpuSettings::default()).unwrap();
        let x = DVec3::new(12.0, -20.0, 31.0);
        let v = mpu.distance(x).unwrap();
        let h = 1e-5;
        for axis in [DVec3::X, DVec3::Y, DVec3::Z] {
            let fd = (mpu.distance(x + axis * h).unwrap().distance
                - mpu.distance(x - axis * h).unwrap().distance)
                / (2.0 * h);
            assert!(
                (fd - v.gradient.dot(axis)).abs() < 1e-5,
                "{fd} vs {}",
                v.gradient.dot(axis)
            );
        }
    }

    #[test]
    fn too_few_points_is_an_error() {
        let p = vec![DVec3::ZERO; 3];
        assert!(matches!(
            MpuSurface::new(&p, &p, MpuSettings::default()),
            Err(RegisterError::Input { .. })
        ));
    }
}
