//! Chessboard inner-corner detection on a grey image.
//!
//! An inner corner of a chessboard is an X-junction: a saddle point of the intensity, where the
//! Hessian determinant of the smoothed image is strongly negative (Lucchese & Mancera 2002;
//! the response Ixy² − Ixx·Iyy is rotation invariant). The detector
//! 1. takes the local maxima of that response above a fraction of the image's strongest;
//! 2. refines each with [`corner_subpix`] and keeps those whose surrounding circle shows the
//!    X-junction's signature: exactly four alternations of dark and bright, each arc at least
//!    22.5° wide. The four transitions are the directions of the four edges leaving the corner,
//!    which (lines stay lines under perspective) point at the four neighbouring corners;
//! 3. grows a grid from a seed corner: each missing node is predicted by linear extrapolation
//!    along a row or column (or by the parallelogram of three known nodes) and takes the nearest
//!    candidate within 30 % of the local spacing;
//! 4. accepts only a complete `cols × rows` grid whose squares alternate dark and bright; a
//!    partial grid (occlusion, the board leaving the image), a larger one or a colour mismatch
//!    is reported as "board not found" — never corners it is not sure of;
//! 5. orders the corners row by row so that the board frame is right-handed with the camera
//!    looking at the printed side, the first corner having a dark square at its outer diagonal
//!    (unambiguous when cols + rows is odd, which stereo calibration relies on: both cameras then
//!    number the physical corners alike); remaining ties go to the corner nearest the image's
//!    top-left.

use nalgebra::{Point2, Vector2};

use super::subpix::{corner_subpix, SubpixOptions};
use super::{Board, CalibrationError, GreyImage};

/// Detector settings.
#[derive(Debug, Clone, Copy)]
pub struct DetectOptions {
    /// Gaussian σ (pixels) of the smoothing before the Hessian.
    pub sigma: f64,
    /// Candidates must have a saddle response above this fraction of the strongest.
    pub relative_threshold: f64,
    /// Minimum dark/bright difference (grey levels) on the circle around a corner.
    pub min_contrast: f64,
    pub subpix: SubpixOptions,
}

impl Default for DetectOptions {
    fn default() -> Self {
        DetectOptions {
            sigma: 1.5,
            relative_threshold: 0.08,
            min_contrast: 20.0,
            subpix: SubpixOptions::default(),
        }
    }
}

#[derive(Debug, Clone)]
struct Candidate {
    p: Point2<f64>,
    /// Unit directions of the four edges, in circular order (0 and 2 on one line).
    edges: [Vector2<f64>; 4],
}

/// Finds the `board`'s inner corners, refined to sub-pixel, row by row.
pub fn find_chessboard_corners(
    img: &GreyImage,
    board: &Board,
    opts: &DetectOptions,
) -> Result<Vec<Point2<f64>>, CalibrationError> {
    if img.width < 16 || img.height < 16 {
        return Err(CalibrationError::BoardNotFound(format!(
            "image of {}×{} pixels is too small",
            img.width, img.height
        )));
    }
    let smooth = img.gaussian_blur(opts.sigma);
    let candidates = candidates(img, &smooth, opts);
    if candidates.len() < board.corner_count() {
        return Err(CalibrationError::BoardNotFound(format!(
            "{} X-junction(s) found, {} inner corners expected",
            candidates.len(),
            board.corner_count()
        )));
    }
    let mut best_failure = String::from("no seed corner with neighbours on both axes");
    // The strongest responses are the most reliable seeds; a few attempts suffice.
    for seed in 0..candidates.len().min(8) {
        match grow_grid(&candidates, seed) {
            None => continue,
            Some(grid) => match accept_grid(&grid, &candidates, &smooth, board) {
                Ok(points) => return Ok(points),
                Err(why) => best_failure = why,
            },
        }
    }
    Err(CalibrationError::BoardNotFound(best_failure))
}

/// Saddle-response maxima, refined and verified as X-junctions, strongest first.
fn candidates(img: &GreyImage, smooth: &GreyImage, opts: &DetectOptions) -> Vec<Candidate> {
    let (w, h) = (smooth.width, smooth.height);
    let mut resp = vec![0.0f64; w * h];
    let mut max_resp = 0.0f64;
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let c = f64::from(smooth.at(x, y));
            let ixx = f64::from(smooth.at(x + 1, y)) - 2.0 * c + f64::from(smooth.at(x - 1, y));
            let iyy = f64::from(smooth.at(x, y + 1)) - 2.0 * c + f64::from(smooth.at(x, y - 1));
            let ixy = (f64::from(smooth.at(x + 1, y + 1))
                - f64::from(smooth.at(x + 1, y - 1))
                - f64::from(smooth.at(x - 1, y + 1))
                + f64::from(smooth.at(x - 1, y - 1)))
                / 4.0;
            let r = ixy * ixy - ixx * iyy;
            if r > 0.0 {
                resp[y * w + x] = r;
                max_resp = max_resp.max(r);
            }
        }
    }
    if max_resp <= 0.0 {
        return Vec::new();
    }
    let threshold = opts.relative_threshold * max_resp;
    let nms = 4isize;
    let border = 4usize;
    let mut maxima = Vec::new();
    for y in border..h.saturating_sub(border) {
        for x in border..w.saturating_sub(border) {
            let r = resp[y * w + x];
            if r < threshold {
                continue;
            }
            let mut is_max = true;
            'win: for dy in -nms..=nms {
                for dx in -nms..=nms {
                    if dx == 0 && dy == 0 {
                        continue;
                    }
                    let (xx, yy) = (x as isize + dx, y as isize + dy);
                    if xx < 0 || yy < 0 || xx >= w as isize || yy >= h as isize {
                        continue;
                    }
                    let o = resp[yy as usize * w + xx as usize];
                    // Ties broken by position so that a plateau yields one maximum.
                    if o > r || (o == r && (dy, dx) < (0, 0)) {
                        is_max = false;
                        break 'win;
                    }
                }
            }
            if is_max {
                maxima.push((Point2::new(x as f64, y as f64), r));
            }
        }
    }
    maxima.sort_by(|a, b| b.1.total_cmp(&a.1));
    maxima.truncate(4000);
    let mut pts: Vec<Point2<f64>> = maxima.iter().map(|m| m.0).collect();
    corner_subpix(img, &mut pts, &opts.subpix);
    let mut out: Vec<Candidate> = Vec::new();
    for p in pts {
        if out.iter().any(|c| (c.p - p).norm() < 2.0) {
            continue;
        }
        if let Some(edges) = x_junction_edges(smooth, &p, opts.min_contrast) {
            out.push(Candidate { p, edges });
        }
    }
    out
}

/// The four edge directions around `p` if the circle around it alternates dark/bright exactly
/// four times with arcs of at least 22.5°, at one of a few radii.
fn x_junction_edges(
    img: &GreyImage,
    p: &Point2<f64>,
    min_contrast: f64,
) -> Option<[Vector2<f64>; 4]> {
    const N: usize = 64;
    'radius: for radius in [4.0, 2.5, 6.5] {
        let vals: Vec<f64> = (0..N)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / N as f64;
                img.bilinear(p.x + radius * a.cos(), p.y + radius * a.sin())
            })
            .collect();
        let (lo, hi) = vals
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), &v| (l.min(v), h.max(v)));
        if hi - lo < min_contrast {
            continue;
        }
        let mid = (lo + hi) / 2.0;
        let bright: Vec<bool> = vals.iter().map(|&v| v > mid).collect();
        let transitions: Vec<usize> = (0..N)
            .filter(|&k| bright[k] != bright[(k + 1) % N])
            .collect();
        if transitions.len() != 4 {
            continue;
        }
        for k in 0..4 {
            let run = (transitions[(k + 1) % 4] + N - transitions[k]) % N;
            if run < N / 16 {
                continue 'radius;
            }
        }
        let mut edges = [Vector2::zeros(); 4];
        for (e, &t) in edges.iter_mut().zip(&transitions) {
            // The crossing lies between samples t and t+1: interpolate where mid is crossed.
            let (a, b) = (vals[t], vals[(t + 1) % N]);
            let frac = if (b - a).abs() > 1e-9 {
                ((mid - a) / (b - a)).clamp(0.0, 1.0)
            } else {
                0.5
            };
            let ang = std::f64::consts::TAU * (t as f64 + frac) / N as f64;
            *e = Vector2::new(ang.cos(), ang.sin());
        }
        return Some(edges);
    }
    None
}

/// Grid nodes `(i, j) → candidate index` grown from one seed.
type Grid = std::collections::HashMap<(i32, i32), usize>;

fn grow_grid(cands: &[Candidate], seed: usize) -> Option<Grid> {
    let s = &cands[seed];
    let mut grid = Grid::new();
    let mut used = vec![false; cands.len()];
    grid.insert((0, 0), seed);
    used[seed] = true;
    let steps = [(1, 0), (0, 1), (-1, 0), (0, -1)];
    let mut found_axis = [false, false];
    for (k, dir) in s.edges.iter().enumerate() {
        let mut best: Option<(usize, f64)> = None;
        for (ci, c) in cands.iter().enumerate() {
            if used[ci] {
                continue;
            }
            let d = c.p - s.p;
            let dist = d.norm();
            if dist < 3.0 {
                continue;
            }
            if d.dot(dir) / dist < (15f64).to_radians().cos() {
                continue;
            }
            if best.is_none_or(|(_, bd)| dist < bd) {
                best = Some((ci, dist));
            }
        }
        if let Some((ci, _)) = best {
            grid.insert(steps[k], ci);
            used[ci] = true;
            found_axis[k % 2] = true;
        }
    }
    if !(found_axis[0] && found_axis[1]) {
        return None;
    }
    loop {
        let mut added = false;
        let known: Vec<((i32, i32), usize)> = grid.iter().map(|(k, v)| (*k, *v)).collect();
        for ((i, j), _) in known {
            for (di, dj) in steps {
                let target = (i + di, j + dj);
                if grid.contains_key(&target) {
                    continue;
                }
                let p = |key: (i32, i32)| grid.get(&key).map(|&c| cands[c].p);
                let here = p((i, j))?;
                // Row/column extrapolation, else the parallelogram with a perpendicular pair.
                let step = if let Some(back) = p((i - di, j - dj)) {
                    Some(here - back)
                } else {
                    [(dj, di), (-dj, -di)].iter().find_map(|&(ei, ej)| {
                        let side = p((i + ei, j + ej))?;
                        let diag = p((i + ei + di, j + ej + dj))?;
                        Some(diag - side)
                    })
                };
                let Some(step) = step else { continue };
                let predicted = here + step;
                let tol = 0.3 * step.norm();
                let mut best: Option<(usize, f64)> = None;
                for (ci, c) in cands.iter().enumerate() {
                    let dist = (c.p - predicted).norm();
                    if !used[ci] && dist < tol && best.is_none_or(|(_, bd)| dist < bd) {
                        best = Some((ci, dist));
                    }
                }
                if let Some((ci, _)) = best {
                    grid.insert(target, ci);
                    used[ci] = true;
                    added = true;
                }
            }
        }
        if !added || grid.len() > 64 * 64 {
            break;
        }
    }
    Some(grid)
}

/// Checks completeness, size and colours of a grown grid and orders its corners.
fn accept_grid(
    grid: &Grid,
    cands: &[Candidate],
    smooth: &GreyImage,
    board: &Board,
) -> Result<Vec<Point2<f64>>, String> {
    let imin = grid.keys().map(|k| k.0).min().unwrap_or(0);
    let imax = grid.keys().map(|k| k.0).max().unwrap_or(0);
    let jmin = grid.keys().map(|k| k.1).min().unwrap_or(0);
    let jmax = grid.keys().map(|k| k.1).max().unwrap_or(0);
    let ni = (imax - imin + 1) as usize;
    let nj = (jmax - jmin + 1) as usize;
    let size_ok = (ni == board.cols && nj == board.rows) || (ni == board.rows && nj == board.cols);
    if !size_ok || grid.len() != ni * nj {
        return Err(format!(
            "found {} corner(s) spanning a {ni}×{nj} grid, a complete {}×{} board expected",
            grid.len(),
            board.cols,
            board.rows
        ));
    }
    let at = |i: usize, j: usize| cands[grid[&(imin + i as i32, jmin + j as i32)]].p;
    // Squares between corners alternate dark and bright.
    let (mut even, mut odd) = (Vec::new(), Vec::new());
    for i in 0..ni - 1 {
        for j in 0..nj - 1 {
            let c = Point2::from(
                (at(i, j).coords
                    + at(i + 1, j).coords
                    + at(i, j + 1).coords
                    + at(i + 1, j + 1).coords)
                    / 4.0,
            );
            let v = smooth.bilinear(c.x, c.y);
            if (i + j) % 2 == 0 {
                even.push(v)
            } else {
                odd.push(v)
            }
        }
    }
    let minmax = |v: &[f64]| {
        v.iter()
            .fold((f64::MAX, f64::MIN), |(l, h), &x| (l.min(x), h.max(x)))
    };
    let (emin, emax) = minmax(&even);
    let (omin, omax) = minmax(&odd);
    let separated = if odd.is_empty() {
        true
    } else {
        emin > omax || omin > emax
    };
    if !separated {
        return Err("the squares between the corners do not alternate dark and bright".into());
    }
    let dark_level = if odd.is_empty() {
        emin
    } else {
        (emin.min(omin) + emax.max(omax)) / 2.0
    };
    // Orientation: (transpose, flip columns, flip rows); keep the proper ones.
    let mut best: Option<((bool, f64), Vec<Point2<f64>>)> = None;
    for transpose in [false, true] {
        let (nc, nr) = if transpose { (nj, ni) } else { (ni, nj) };
        if nc != board.cols || nr != board.rows {
            continue;
        }
        for flip_c in [false, true] {
            for flip_r in [false, true] {
                let pt = |r: usize, c: usize| {
                    let c = if flip_c { nc - 1 - c } else { c };
                    let r = if flip_r { nr - 1 - r } else { r };
                    if transpose {
                        at(r, c)
                    } else {
                        at(c, r)
                    }
                };
                let x = pt(0, 1) - pt(0, 0);
                let y = pt(1, 0) - pt(0, 0);
                if x.x * y.y - x.y * y.x <= 0.0 {
                    continue;
                }
                let outer = pt(0, 0) - 0.5 * x - 0.5 * y;
                let dark = smooth.bilinear(outer.x, outer.y) < dark_level;
                let p0 = pt(0, 0);
                let key = (!dark, p0.x + p0.y);
                if best
                    .as_ref()
                    .is_none_or(|(k, _)| key.0 < k.0 || (key.0 == k.0 && key.1 < k.1))
                {
                    let pts = (0..nr)
                        .flat_map(|r| (0..nc).map(move |c| (r, c)))
                        .map(|(r, c)| pt(r, c))
                        .collect();
                    best = Some((key, pts));
                }
            }
        }
    }
    best.map(|(_, p)| p)
        .ok_or_else(|| "no orientation of the grid fits the board".into())
}
