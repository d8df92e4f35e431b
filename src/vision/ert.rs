//! Ensemble of regression trees (Kazemi & Sullivan, "One millisecond face alignment with an
//! ensemble of regression trees", CVPR 2014): the 68-point face landmarker, compatible with
//! dlib's `shape_predictor` models.
//!
//! This is the cascaded shape regression of thesis Algorithm 1 (section 1.3.3): starting from a
//! mean shape `s_0` placed in the face box, each cascade level `t` computes shape-indexed
//! features `φ_t = Φ_t(I, s_{t-1})` and adds the regressor output `Δs = R_t(φ_t)`. In an ERT the
//! features are grey levels of pixels positioned relative to the current shape, and `R_t` is a
//! sum of regression trees whose splits compare two such pixels (pixel-difference features, as in
//! the LBF method of the same section) and whose leaves hold a full shape increment.
//!
//! Everything follows dlib's `shape_predictor.h` so that results match dlib to the pixel:
//! - shapes live in the unit square of the face box: the box's top-left corner maps to (0, 0)
//!   and its bottom-right corner (dlib's inclusive `right`, `bottom`) to (1, 1);
//! - each feature pixel is stored as an anchor landmark and an offset from it in the mean shape;
//!   at fit time the offset is carried into the current shape by the least-squares similarity
//!   transform (Umeyama) from the mean shape to the current shape, computed in `f64` and used
//!   in `f32`;
//! - pixel positions are rounded half up (`floor(x + 0.5)`, dlib's `point` conversion) and read
//!   from a grey image, 0 outside it; colour images are converted with dlib's own formula
//!   `(r + g + b) / 3` in integers ([`dlib_gray`]);
//! - a split goes left when `pixel(idx1) − pixel(idx2) > threshold`;
//! - leaf increments are added in `f32` in tree order.
//!
//! The fitted shape is kept sub-pixel ([`FittedShape::points`]); [`FittedShape::rounded`] gives
//! dlib's integer parts.

use std::path::{Path, PathBuf};

use image::{GrayImage, RgbImage};
use sha2::{Digest, Sha256};

use super::detect::DlibRect;
use super::dlib_format::{DlibFormatError, DlibReader, DlibWriter};
use super::ert_leaves::LeafTable;

/// Where Debian's `libdlib-data` installs dlib's 68-point iBUG model (research licence: it is
/// loaded from here, never shipped with the application).
pub const DEFAULT_DLIB_MODEL_PATH: &str = "/usr/share/dlib/shape_predictor_68_face_landmarks.dat";

/// Sanity limits for model files. dlib's public models use 5–194 parts, 10–15 cascades,
/// 500 trees of depth 4–5 and 400–800 feature pixels per cascade; the limits are far above.
const MAX_PARTS: usize = 4096;
const MAX_CASCADES: usize = 256;
const MAX_TREES_PER_CASCADE: usize = 100_000;
const MAX_TREE_DEPTH: u32 = 16;
/// Feature pixels per cascade; indices of at most 16 bits keep the split table small.
const MAX_FEATURE_PIXELS: usize = 1 << 16;
/// Largest model file accepted (dlib's 68-point model is 99.7 MB).
const MAX_MODEL_FILE_BYTES: u64 = 2 << 30;

/// Magic bytes that open a model in this application's native format.
const NATIVE_MAGIC: &[u8; 8] = b"AWB-ERT\0";
/// Version of the native format written by [`ShapePredictor::to_native_bytes`].
const NATIVE_VERSION: u32 = 1;
const MAX_NATIVE_HEADER_BYTES: u32 = 1 << 20;

/// A model that cannot be decoded: wrong type, truncated, or inconsistent.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelFormatError {
    #[error("dlib serialization: {0}")]
    Dlib(#[from] DlibFormatError),
    #[error("unsupported dlib shape_predictor version {0} (dlib writes version 1)")]
    DlibVersion(i32),
    #[error("invalid model: {0}")]
    Invalid(String),
    #[error("native model: {0}")]
    Native(String),
    #[error("{0} trailing bytes after the model")]
    TrailingBytes(usize),
}

/// A model file that cannot be used, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("cannot read shape-predictor model {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("shape-predictor model {path} is {size} bytes, more than the {max} accepted")]
    TooLarge { path: PathBuf, size: u64, max: u64 },
    #[error("shape-predictor model {path}: {source}")]
    Format {
        path: PathBuf,
        source: ModelFormatError,
    },
}

/// One split node as stored in model files: go left when
/// `pixel(idx1) − pixel(idx2) > threshold`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Split {
    idx1: u32,
    idx2: u32,
    threshold: f32,
}

/// The same split packed for fitting (6 bytes instead of 12, so a depth-4 tree's splits span
/// two cache lines): 16-bit pixel indices and an integer threshold. Pixel differences are
/// integers in [−255, 255], so `d > t` is the same as `d > floor(t)`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct FitSplit {
    idx1: u16,
    idx2: u16,
    threshold_floor: i16,
}

/// `floor(t)` clamped to ±1024: beyond ±255 every pixel difference falls on the same side.
fn threshold_floor(threshold: f32) -> i16 {
    threshold.floor().clamp(-1024.0, 1024.0) as i16
}

/// One level of the cascade (one `R_t` of Algorithm 1): its feature pixels and its forest.
///
/// Trees are complete binary trees of `depth` split levels stored flat: splits of tree `k` are
/// `splits[k·(2^depth−1) ..]` in dlib's heap order (children of node `i` are `2i+1`, `2i+2`),
/// and its leaves are `leaves[k·2^depth·2n ..]`, each leaf a shape increment of `2n` floats.
#[derive(Debug, Clone, PartialEq)]
struct Cascade {
    anchor_idx: Vec<u32>,
    deltas: Vec<[f32; 2]>,
    depth: u32,
    num_trees: usize,
    splits: Vec<Split>,
    fit_splits: Vec<FitSplit>,
    leaves: LeafTable,
}

/// A forest as decoded, before its cascade's feature pixels are known.
struct Forest {
    depth: u32,
    num_trees: usize,
    splits: Vec<Split>,
    leaves: Vec<f32>,
}

impl Cascade {
    /// Checks that every split reads one of the cascade's feature pixels and packs the splits.
    fn new(
        index: usize,
        anchor_idx: Vec<u32>,
        deltas: Vec<[f32; 2]>,
        forest: Forest,
    ) -> Result<Self, ModelFormatError> {
        let num_pixels = anchor_idx.len();
        let fit_splits = forest
            .splits
            .iter()
            .map(|s| match (u16::try_from(s.idx1), u16::try_from(s.idx2)) {
                (Ok(idx1), Ok(idx2))
                    if usize::from(idx1) < num_pixels && usize::from(idx2) < num_pixels =>
                {
                    Ok(FitSplit {
                        idx1,
                        idx2,
                        threshold_floor: threshold_floor(s.threshold),
                    })
                }
                _ => Err(invalid(format!(
                    "cascade {index}: split reads feature pixel {} of only {num_pixels}",
                    s.idx1.max(s.idx2)
                ))),
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            anchor_idx,
            deltas,
            depth: forest.depth,
            num_trees: forest.num_trees,
            splits: forest.splits,
            fit_splits,
            leaves: LeafTable::new(forest.leaves),
        })
    }

    fn splits_per_tree(&self) -> usize {
        (1usize << self.depth) - 1
    }

    fn leaves_per_tree(&self) -> usize {
        1usize << self.depth
    }
}

/// A trained ensemble-of-regression-trees shape predictor.
#[derive(Debug, Clone, PartialEq)]
pub struct ShapePredictor {
    /// Mean shape in unit-box coordinates, `[x0, y0, x1, y1, …]`.
    initial_shape: Vec<f32>,
    cascades: Vec<Cascade>,
    description: String,
}

/// Working buffers for [`ShapePredictor::fit_with`], reused across faces and frames so the
/// live pipeline does not allocate per fit.
#[derive(Debug, Default, Clone)]
pub struct FitScratch {
    shape: Vec<f32>,
    pixels: Vec<i16>,
    leaf_offsets: Vec<usize>,
}

impl FitScratch {
    /// Standard deviation of the grey levels sampled by the last cascade of the last fit
    /// (0 before any fit). Near 0 means the box covers a flat region (no face texture), so the
    /// fit carries no information: the live pipeline uses it to notice a lost face.
    pub fn sampled_contrast(&self) -> f64 {
        if self.pixels.is_empty() {
            return 0.0;
        }
        let n = self.pixels.len() as f64;
        let mean = self.pixels.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        let var = self
            .pixels
            .iter()
            .map(|&v| (f64::from(v) - mean).powi(2))
            .sum::<f64>()
            / n;
        var.sqrt()
    }
}

/// A fitted shape in image pixels.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FittedShape {
    /// The box the fit started from.
    pub rect: DlibRect,
    /// Sub-pixel landmark positions `[x, y]`, in model part order.
    pub points: Vec<[f64; 2]>,
}

impl FittedShape {
    /// dlib's integer parts: each coordinate rounded half up (`floor(v + 0.5)`), as dlib's
    /// `point` conversion does.
    pub fn rounded(&self) -> Vec<[i64; 2]> {
        self.points
            .iter()
            .map(|p| [round_half_up(p[0]), round_half_up(p[1])])
            .collect()
    }
}

/// dlib's conversion of a real coordinate to an integer pixel (`dlib/geometry/vector.h`).
/// Saturates for values outside `i64` (NaN gives 0) instead of overflowing.
fn round_half_up(v: f64) -> i64 {
    (v + 0.5).floor() as i64
}

/// dlib's grey level of an RGB pixel, `(r + g + b) / 3` with integer division
/// (`dlib/pixel.h`, `assign` grey ← rgb). dlib's `shape_predictor` on an RGB image samples
/// exactly these values, so converting once and fitting on grey gives dlib's result.
pub fn dlib_gray(rgb: &RgbImage) -> GrayImage {
    let mut gray = GrayImage::new(rgb.width(), rgb.height());
    for (g, p) in gray.iter_mut().zip(rgb.as_raw().chunks_exact(3)) {
        *g = ((u16::from(p[0]) + u16::from(p[1]) + u16::from(p[2])) / 3) as u8;
    }
    gray
}

/// Leaves whose lines are requested ahead of their addition in [`add_leaves`]: about 70 cache
/// lines in flight, what one core's L2 can track, so the misses of successive trees overlap.
const PREFETCH_TREES: usize = 8;

/// `shape += leaf` for every leaf offset, in order — dlib's `current_shape += tree(...)`.
///
/// Each coordinate receives exactly dlib's additions in dlib's order, so the result is
/// bit-identical. The leaves (2n floats each, 544 bytes for 68 points) are scattered over a
/// model much larger than the caches, and which ones a fit needs is known only once every
/// tree of the cascade is traversed: the cost is waiting for memory, not adding. So the leaf
/// [`PREFETCH_TREES`] trees ahead is requested while the current one is added, and each leaf is
/// read front to back, which the hardware prefetcher follows. The table itself sits on huge
/// pages ([`LeafTable`]), so these requests are not held up by page walks.
fn add_leaves(shape: &mut [f32], leaves: &[f32], offsets: &[usize]) {
    let n = shape.len();
    for &ahead in offsets.iter().take(PREFETCH_TREES) {
        prefetch(&leaves[ahead..ahead + n]);
    }
    for (i, &offset) in offsets.iter().enumerate() {
        if let Some(&ahead) = offsets.get(i + PREFETCH_TREES) {
            prefetch(&leaves[ahead..ahead + n]);
        }
        for (s, l) in shape.iter_mut().zip(&leaves[offset..offset + n]) {
            *s += *l;
        }
    }
}

/// Asks for every cache line of `values` without waiting for them.
#[inline]
fn prefetch(values: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        const LINE: usize = 64;
        let start = values.as_ptr().cast::<i8>();
        let bytes = std::mem::size_of_val(values);
        let mut at = 0;
        while at < bytes {
            // SAFETY: a prefetch is a hint that never faults and reads nothing into the
            // program's state; the address is inside `values`.
            unsafe { _mm_prefetch::<_MM_HINT_T0>(start.add(at)) };
            at += LINE;
        }
        // The last line when `values` does not start on a line boundary.
        if bytes > 0 {
            // SAFETY: as above, the last byte of `values`.
            unsafe { _mm_prefetch::<_MM_HINT_T0>(start.add(bytes - 1)) };
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = values;
}

/// The unit-box → image transform of dlib's `unnormalizing_tform`: (0,0) ↦ top-left corner,
/// (1,1) ↦ bottom-right corner. dlib obtains it from three corner correspondences by least
/// squares; the exact solution is this axis-aligned scale and offset.
#[derive(Debug, Clone, Copy)]
struct UnitBoxToImage {
    scale_x: f64,
    scale_y: f64,
    left: f64,
    top: f64,
}

impl UnitBoxToImage {
    fn new(rect: DlibRect) -> Self {
        Self {
            scale_x: (rect.right - rect.left) as f64,
            scale_y: (rect.bottom - rect.top) as f64,
            left: rect.left as f64,
            top: rect.top as f64,
        }
    }

    fn apply(&self, x: f32, y: f32) -> [f64; 2] {
        [
            self.scale_x * f64::from(x) + self.left,
            self.scale_y * f64::from(y) + self.top,
        ]
    }
}

/// Least-squares similarity `[a −b; b a]` taking shape `from` to shape `to` (the linear part
/// only: the offsets it carries are relative to an anchor, so translation cancels). Same
/// minimiser as dlib's Umeyama-based `find_similarity_transform`, computed in `f64` and rounded
/// to `f32` as dlib does. Returns the identity for a degenerate `from`.
pub(super) fn similarity_linear_part(from: &[f32], to: &[f32]) -> [f32; 4] {
    let n = (from.len() / 2) as f64;
    let (mut mfx, mut mfy, mut mtx, mut mty) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for (f, t) in from.chunks_exact(2).zip(to.chunks_exact(2)) {
        mfx += f64::from(f[0]);
        mfy += f64::from(f[1]);
        mtx += f64::from(t[0]);
        mty += f64::from(t[1]);
    }
    mfx /= n;
    mfy /= n;
    mtx /= n;
    mty /= n;
    let (mut sigma_from, mut dot, mut cross) = (0.0f64, 0.0f64, 0.0f64);
    for (f, t) in from.chunks_exact(2).zip(to.chunks_exact(2)) {
        let (px, py) = (f64::from(f[0]) - mfx, f64::from(f[1]) - mfy);
        let (qx, qy) = (f64::from(t[0]) - mtx, f64::from(t[1]) - mty);
        sigma_from += px * px + py * py;
        dot += px * qx + py * qy;
        cross += px * qy - py * qx;
    }
    if sigma_from == 0.0 {
        return [1.0, 0.0, 0.0, 1.0];
    }
    let a = (dot / sigma_from) as f32;
    let b = (cross / sigma_from) as f32;
    [a, -b, b, a]
}

impl ShapePredictor {
    /// Number of landmarks the model predicts (68 for dlib's iBUG model).
    pub fn num_parts(&self) -> usize {
        self.initial_shape.len() / 2
    }

    pub fn num_cascades(&self) -> usize {
        self.cascades.len()
    }

    /// Total number of regression trees over all cascades.
    pub fn num_trees(&self) -> usize {
        self.cascades.iter().map(|c| c.num_trees).sum()
    }

    /// Free-text provenance (e.g. the file a model was converted from, or training settings).
    pub fn description(&self) -> &str {
        &self.description
    }

    pub fn set_description(&mut self, description: impl Into<String>) {
        self.description = description.into();
    }

    /// The mean shape, in unit-box coordinates.
    pub fn initial_shape(&self) -> Vec<[f32; 2]> {
        self.initial_shape
            .chunks_exact(2)
            .map(|p| [p[0], p[1]])
            .collect()
    }

    /// Loads a model file, in dlib's `.dat` format or in the native format (recognised by its
    /// magic bytes).
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        let io_error = |source| ModelError::Io {
            path: path.to_path_buf(),
            source,
        };
        let size = std::fs::metadata(path).map_err(io_error)?.len();
        if size > MAX_MODEL_FILE_BYTES {
            return Err(ModelError::TooLarge {
                path: path.to_path_buf(),
                size,
                max: MAX_MODEL_FILE_BYTES,
            });
        }
        let bytes = std::fs::read(path).map_err(io_error)?;
        let parsed = if bytes.starts_with(NATIVE_MAGIC) {
            Self::from_native_bytes(&bytes)
        } else {
            Self::from_dlib_bytes(&bytes).map(|mut model| {
                model.description = format!("dlib shape_predictor {}", path.display());
                model
            })
        };
        parsed.map_err(|source| ModelError::Format {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Writes the model in the native format.
    pub fn save_native(&self, path: &Path) -> Result<(), ModelError> {
        std::fs::write(path, self.to_native_bytes()).map_err(|source| ModelError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Decodes dlib's serialization of `shape_predictor` (version 1): initial shape
    /// (`matrix<float,0,1>`), forests (`vector<vector<regression_tree>>`, each tree a vector of
    /// splits `{idx1, idx2, thresh}` and a vector of leaf `matrix<float,0,1>`), then per cascade
    /// the anchor indices (`vector<vector<unsigned long>>`) and deltas
    /// (`vector<vector<vector<float,2>>>`).
    pub fn from_dlib_bytes(bytes: &[u8]) -> Result<Self, ModelFormatError> {
        let mut r = DlibReader::new(bytes);
        let version = r.read_i32("shape_predictor version")?;
        if version != 1 {
            return Err(ModelFormatError::DlibVersion(version));
        }
        let initial_shape = read_column_vector(&mut r, "initial shape", 2 * MAX_PARTS)?;
        if initial_shape.is_empty() || initial_shape.len() % 2 != 0 {
            return Err(invalid(format!(
                "initial shape has {} values; expected a positive even number",
                initial_shape.len()
            )));
        }
        check_finite(&initial_shape, "initial shape")?;
        let shape_len = initial_shape.len();

        // A split is at least 8 bytes (two 2-byte integers, a 4-byte float); a tree at least
        // 2 bytes (two lengths); a leaf at least 4 bytes (two matrix dimensions).
        let num_cascades = r.read_len("number of cascades", 2, MAX_CASCADES)?;
        let mut forests = Vec::with_capacity(num_cascades);
        for c in 0..num_cascades {
            let num_trees = r.read_len("number of trees", 2, MAX_TREES_PER_CASCADE)?;
            let mut depth = None;
            let mut splits = Vec::new();
            let mut leaves = Vec::new();
            for t in 0..num_trees {
                let num_splits = r.read_len("number of splits", 8, (1 << MAX_TREE_DEPTH) - 1)?;
                let tree_depth = (num_splits + 1).trailing_zeros();
                if (num_splits + 1).count_ones() != 1 {
                    return Err(invalid(format!(
                        "cascade {c} tree {t}: {num_splits} splits do not form a complete tree"
                    )));
                }
                match depth {
                    None => {
                        depth = Some(tree_depth);
                        let capacity = num_trees.saturating_mul(num_splits);
                        splits.reserve(capacity.min(r.remaining() / 8));
                    }
                    Some(d) if d != tree_depth => {
                        return Err(invalid(format!(
                            "cascade {c} tree {t} has depth {tree_depth}, others depth {d}; \
                             trees of mixed depth are not supported"
                        )))
                    }
                    Some(_) => {}
                }
                for _ in 0..num_splits {
                    let idx1 = r.read_u64("split idx1")?;
                    let idx2 = r.read_u64("split idx2")?;
                    let threshold = r.read_f32("split threshold")?;
                    if !threshold.is_finite() {
                        return Err(invalid(format!(
                            "cascade {c} tree {t}: split threshold {threshold} is not finite"
                        )));
                    }
                    let (Ok(idx1), Ok(idx2)) = (u32::try_from(idx1), u32::try_from(idx2)) else {
                        return Err(invalid(format!(
                            "cascade {c} tree {t}: split pixel index {} out of range",
                            idx1.max(idx2)
                        )));
                    };
                    splits.push(Split {
                        idx1,
                        idx2,
                        threshold,
                    });
                }
                let num_leaves = r.read_len("number of leaves", 4, 1 << MAX_TREE_DEPTH)?;
                if num_leaves != num_splits + 1 {
                    return Err(invalid(format!(
                        "cascade {c} tree {t}: {num_leaves} leaves for {num_splits} splits \
                         (a complete tree has one more leaf than splits)"
                    )));
                }
                if leaves.is_empty() {
                    let capacity = num_trees
                        .saturating_mul(num_leaves)
                        .saturating_mul(shape_len);
                    leaves.reserve(capacity.min(r.remaining() / 4));
                }
                for _ in 0..num_leaves {
                    let start = leaves.len();
                    read_column_vector_into(&mut r, "leaf value", shape_len, &mut leaves)?;
                    if leaves.len() - start != shape_len {
                        return Err(invalid(format!(
                            "cascade {c} tree {t}: leaf has {} values, the shape has {shape_len}",
                            leaves.len() - start
                        )));
                    }
                    check_finite(&leaves[start..], "leaf value")?;
                }
            }
            forests.push(Forest {
                depth: depth.unwrap_or(0),
                num_trees,
                splits,
                leaves,
            });
        }

        let num_anchor_sets = r.read_len("number of anchor index sets", 1, MAX_CASCADES)?;
        if num_anchor_sets != num_cascades {
            return Err(invalid(format!(
                "{num_anchor_sets} anchor index sets for {num_cascades} cascades"
            )));
        }
        let num_parts = shape_len / 2;
        let mut anchor_sets = Vec::with_capacity(num_cascades);
        for c in 0..num_cascades {
            let n = r.read_len("number of anchor indices", 2, MAX_FEATURE_PIXELS)?;
            let mut anchors = Vec::with_capacity(n);
            for _ in 0..n {
                let anchor = r.read_u64("anchor index")?;
                match u32::try_from(anchor) {
                    Ok(a) if (a as usize) < num_parts => anchors.push(a),
                    _ => {
                        return Err(invalid(format!(
                            "cascade {c}: anchor index {anchor} is not one of the {num_parts} parts"
                        )))
                    }
                }
            }
            anchor_sets.push(anchors);
        }
        let num_delta_sets = r.read_len("number of delta sets", 1, MAX_CASCADES)?;
        if num_delta_sets != num_cascades {
            return Err(invalid(format!(
                "{num_delta_sets} delta sets for {num_cascades} cascades"
            )));
        }
        let mut cascades = Vec::with_capacity(num_cascades);
        for (c, (anchors, forest)) in anchor_sets.into_iter().zip(forests).enumerate() {
            // A delta is two floats of at least 4 bytes each.
            let n = r.read_len("number of deltas", 8, MAX_FEATURE_PIXELS)?;
            if n != anchors.len() {
                return Err(invalid(format!(
                    "cascade {c}: {n} deltas for {} anchor indices",
                    anchors.len()
                )));
            }
            let mut deltas = Vec::with_capacity(n);
            for _ in 0..n {
                let dx = r.read_f32("delta x")?;
                let dy = r.read_f32("delta y")?;
                if !(dx.is_finite() && dy.is_finite()) {
                    return Err(invalid(format!(
                        "cascade {c}: delta ({dx}, {dy}) is not finite"
                    )));
                }
                deltas.push([dx, dy]);
            }
            cascades.push(Cascade::new(c, anchors, deltas, forest)?);
        }
        if r.remaining() != 0 {
            return Err(ModelFormatError::TrailingBytes(r.remaining()));
        }
        Ok(Self {
            initial_shape,
            cascades,
            description: String::new(),
        })
    }

    /// Encodes the model in dlib's serialization, readable by dlib's `deserialize` and by
    /// [`ShapePredictor::from_dlib_bytes`], so models trained here can be used by dlib tools.
    pub fn to_dlib_bytes(&self) -> Vec<u8> {
        let mut w = DlibWriter::new();
        w.write_i32(1);
        write_column_vector(&mut w, &self.initial_shape);
        w.write_len(self.cascades.len());
        let shape_len = self.initial_shape.len();
        for cascade in &self.cascades {
            w.write_len(cascade.num_trees);
            let (spt, lpt) = (cascade.splits_per_tree(), cascade.leaves_per_tree());
            for t in 0..cascade.num_trees {
                w.write_len(spt);
                for s in &cascade.splits[t * spt..(t + 1) * spt] {
                    w.write_u64(u64::from(s.idx1));
                    w.write_u64(u64::from(s.idx2));
                    w.write_f32(s.threshold);
                }
                w.write_len(lpt);
                let tree_leaves = &cascade.leaves[t * lpt * shape_len..(t + 1) * lpt * shape_len];
                for leaf in tree_leaves.chunks_exact(shape_len) {
                    write_column_vector(&mut w, leaf);
                }
            }
        }
        w.write_len(self.cascades.len());
        for cascade in &self.cascades {
            w.write_len(cascade.anchor_idx.len());
            for &a in &cascade.anchor_idx {
                w.write_u64(u64::from(a));
            }
        }
        w.write_len(self.cascades.len());
        for cascade in &self.cascades {
            w.write_len(cascade.deltas.len());
            for d in &cascade.deltas {
                w.write_f32(d[0]);
                w.write_f32(d[1]);
            }
        }
        w.into_bytes()
    }

    /// The least-squares similarity (scale·rotation `[a −b; b a]` and translation) taking the
    /// mean shape (unit-box coordinates) onto a fitted shape in the image, or `None` when the
    /// shape has another number of parts or is degenerate.
    fn mean_shape_alignment(&self, shape: &FittedShape) -> Option<SimilarityFit> {
        if shape.points.len() != self.num_parts() || shape.points.is_empty() {
            return None;
        }
        let n = shape.points.len() as f64;
        let mean = self.initial_shape();
        let (mut mx, mut my, mut px, mut py) = (0.0, 0.0, 0.0, 0.0);
        for (m, p) in mean.iter().zip(&shape.points) {
            mx += f64::from(m[0]);
            my += f64::from(m[1]);
            px += p[0];
            py += p[1];
        }
        let (mx, my, px, py) = (mx / n, my / n, px / n, py / n);
        let (mut sigma, mut dot, mut cross, mut spread) = (0.0, 0.0, 0.0, 0.0);
        for (m, p) in mean.iter().zip(&shape.points) {
            let (ux, uy) = (f64::from(m[0]) - mx, f64::from(m[1]) - my);
            let (vx, vy) = (p[0] - px, p[1] - py);
            sigma += ux * ux + uy * uy;
            dot += ux * vx + uy * vy;
            cross += ux * vy - uy * vx;
            spread += vx * vx + vy * vy;
        }
        if sigma <= 0.0 || spread <= 0.0 || !(dot.is_finite() && cross.is_finite()) {
            return None;
        }
        let (a, b) = (dot / sigma, cross / sigma);
        // Residual of the least-squares fit: Σ|v|² − (dot² + cross²)/σ.
        let residual = (spread - (dot * dot + cross * cross) / sigma).max(0.0);
        Some(SimilarityFit {
            a,
            b,
            tx: px - (a * mx - b * my),
            ty: py - (b * mx + a * my),
            relative_residual: (residual / spread).sqrt(),
        })
    }

    /// The face box a fit on the next frame should start from (tracking, thesis 4.3.1): the
    /// unit box placed by the similarity that aligns the mean shape with `shape`, so it relates
    /// to the face as the detector boxes the model was trained on did. Rotation is dropped:
    /// dlib boxes are axis-aligned. `None` for a degenerate shape.
    pub fn tracking_rect(&self, shape: &FittedShape) -> Option<DlibRect> {
        let fit = self.mean_shape_alignment(shape)?;
        let scale = fit.a.hypot(fit.b);
        let cx = fit.a * 0.5 - fit.b * 0.5 + fit.tx;
        let cy = fit.b * 0.5 + fit.a * 0.5 + fit.ty;
        let half = scale / 2.0;
        let rect = DlibRect {
            left: round_half_up(cx - half),
            top: round_half_up(cy - half),
            right: round_half_up(cx + half),
            bottom: round_half_up(cy + half),
        };
        (rect.right > rect.left && rect.bottom > rect.top).then_some(rect)
    }

    /// How far a fitted shape is from a similarity transform of the mean shape: the RMS
    /// residual of that alignment divided by the RMS spread of the shape (0 = the mean face,
    /// scale-free). Fits that drift off a face collapse or distort the shape, so the live
    /// pipeline re-detects when this grows. `None` for a degenerate shape.
    pub fn shape_residual(&self, shape: &FittedShape) -> Option<f64> {
        self.mean_shape_alignment(shape)
            .map(|f| f.relative_residual)
    }

    /// Fits the shape in `rect` of a grey image (use [`dlib_gray`] for colour frames).
    pub fn fit(&self, image: &GrayImage, rect: DlibRect) -> FittedShape {
        self.fit_with(image, rect, &mut FitScratch::default())
    }

    /// [`ShapePredictor::fit`] with caller-owned buffers (no allocation once they have grown).
    ///
    /// Thesis Algorithm 1 with dlib's ERT regressors: per cascade, sample the feature pixels
    /// relative to the current shape, find every tree's leaf (trees of a cascade read the same
    /// features), then add the leaves' increments in tree order.
    pub fn fit_with(
        &self,
        image: &GrayImage,
        rect: DlibRect,
        scratch: &mut FitScratch,
    ) -> FittedShape {
        let to_image = UnitBoxToImage::new(rect);
        let shape_len = self.initial_shape.len();
        scratch.shape.clear();
        scratch.shape.extend_from_slice(&self.initial_shape);
        let (width, height) = image.dimensions();
        let raw = image.as_raw();
        for cascade in &self.cascades {
            let [m00, m01, m10, m11] = similarity_linear_part(&self.initial_shape, &scratch.shape);
            scratch.pixels.clear();
            for (&anchor, delta) in cascade.anchor_idx.iter().zip(&cascade.deltas) {
                let a = anchor as usize * 2;
                let x = m00 * delta[0] + m01 * delta[1] + scratch.shape[a];
                let y = m10 * delta[0] + m11 * delta[1] + scratch.shape[a + 1];
                let [ix, iy] = to_image.apply(x, y);
                let (px, py) = (round_half_up(ix), round_half_up(iy));
                let value = if px >= 0 && py >= 0 && px < i64::from(width) && py < i64::from(height)
                {
                    i16::from(raw[py as usize * width as usize + px as usize])
                } else {
                    0
                };
                scratch.pixels.push(value);
            }

            let spt = cascade.splits_per_tree();
            let leaf_block = cascade.leaves_per_tree() * shape_len;
            scratch.leaf_offsets.clear();
            for (t, tree) in cascade.fit_splits.chunks_exact(spt.max(1)).enumerate() {
                let mut node = 0usize;
                while node < spt {
                    let s = &tree[node];
                    let diff = i32::from(scratch.pixels[s.idx1 as usize])
                        - i32::from(scratch.pixels[s.idx2 as usize]);
                    // Left child when the difference exceeds the threshold, computed without a
                    // branch: which way a tree goes is data, and a mispredicted branch per level
                    // of 500 trees costs more than the comparison.
                    node = 2 * node + 2 - usize::from(diff > i32::from(s.threshold_floor));
                }
                scratch
                    .leaf_offsets
                    .push(t * leaf_block + (node - spt) * shape_len);
            }
            if spt == 0 {
                scratch
                    .leaf_offsets
                    .extend((0..cascade.num_trees).map(|t| t * leaf_block));
            }
            add_leaves(&mut scratch.shape, &cascade.leaves, &scratch.leaf_offsets);
        }
        let points = scratch
            .shape
            .chunks_exact(2)
            .map(|p| to_image.apply(p[0], p[1]))
            .collect();
        FittedShape { rect, points }
    }

    /// Encodes the model in the native format:
    ///
    /// ```text
    /// magic "AWB-ERT\0" | u32 version | u32 header length | header (JSON) | payload
    /// ```
    ///
    /// The JSON header (serde) holds the dimensions, the description and the SHA-256 of the
    /// payload; the payload is little-endian: initial shape (f32 × 2n), then per cascade the
    /// anchor indices (u32), deltas (f32 × 2), splits (u32, u32, f32) and leaves (f32). All
    /// integers are little-endian.
    pub fn to_native_bytes(&self) -> Vec<u8> {
        let mut payload = Vec::new();
        for v in &self.initial_shape {
            payload.extend_from_slice(&v.to_le_bytes());
        }
        for cascade in &self.cascades {
            for a in &cascade.anchor_idx {
                payload.extend_from_slice(&a.to_le_bytes());
            }
            for d in cascade.deltas.iter().flatten() {
                payload.extend_from_slice(&d.to_le_bytes());
            }
            for s in &cascade.splits {
                payload.extend_from_slice(&s.idx1.to_le_bytes());
                payload.extend_from_slice(&s.idx2.to_le_bytes());
                payload.extend_from_slice(&s.threshold.to_le_bytes());
            }
            for v in cascade.leaves.iter() {
                payload.extend_from_slice(&v.to_le_bytes());
            }
        }
        let header = NativeHeader {
            num_parts: self.num_parts(),
            cascades: self
                .cascades
                .iter()
                .map(|c| NativeCascadeHeader {
                    feature_pixels: c.anchor_idx.len(),
                    trees: c.num_trees,
                    tree_depth: c.depth,
                })
                .collect(),
            description: self.description.clone(),
            payload_bytes: payload.len() as u64,
            payload_sha256: hex(&Sha256::digest(&payload)),
        };
        // Serialising a struct of numbers and strings to JSON cannot fail.
        let header_json = serde_json::to_vec(&header).unwrap_or_default();
        let mut out = Vec::with_capacity(16 + header_json.len() + payload.len());
        out.extend_from_slice(NATIVE_MAGIC);
        out.extend_from_slice(&NATIVE_VERSION.to_le_bytes());
        out.extend_from_slice(&(header_json.len() as u32).to_le_bytes());
        out.extend_from_slice(&header_json);
        out.extend_from_slice(&payload);
        out
    }

    /// Decodes the native format written by [`ShapePredictor::to_native_bytes`]; every size is
    /// checked against the header and the payload length before anything is allocated, and the
    /// payload against its SHA-256.
    pub fn from_native_bytes(bytes: &[u8]) -> Result<Self, ModelFormatError> {
        let native = |m: String| ModelFormatError::Native(m);
        let rest = bytes
            .strip_prefix(NATIVE_MAGIC.as_slice())
            .ok_or_else(|| native("missing magic bytes \"AWB-ERT\\0\"".into()))?;
        let (version, rest) = take_u32(rest).ok_or_else(|| native("truncated version".into()))?;
        if version != NATIVE_VERSION {
            return Err(native(format!(
                "format version {version} is not supported (this build reads {NATIVE_VERSION})"
            )));
        }
        let (header_len, rest) =
            take_u32(rest).ok_or_else(|| native("truncated header length".into()))?;
        if header_len > MAX_NATIVE_HEADER_BYTES || header_len as usize > rest.len() {
            return Err(native(format!(
                "header length {header_len} exceeds the file or the {MAX_NATIVE_HEADER_BYTES}-byte limit"
            )));
        }
        let (header_json, payload) = rest.split_at(header_len as usize);
        let header: NativeHeader =
            serde_json::from_slice(header_json).map_err(|e| native(format!("header JSON: {e}")))?;
        if header.num_parts == 0 || header.num_parts > MAX_PARTS {
            return Err(native(format!(
                "header field num_parts = {} is outside 1..={MAX_PARTS}",
                header.num_parts
            )));
        }
        if header.cascades.len() > MAX_CASCADES {
            return Err(native(format!(
                "header field cascades lists {} cascades, more than {MAX_CASCADES}",
                header.cascades.len()
            )));
        }
        let shape_len = 2 * header.num_parts;
        let mut expected: u64 = 4 * shape_len as u64;
        for (c, ch) in header.cascades.iter().enumerate() {
            if ch.tree_depth > MAX_TREE_DEPTH
                || ch.trees > MAX_TREES_PER_CASCADE
                || ch.feature_pixels > MAX_FEATURE_PIXELS
            {
                return Err(native(format!(
                    "header cascade {c}: trees = {}, tree_depth = {}, feature_pixels = {} \
                     exceed the limits",
                    ch.trees, ch.tree_depth, ch.feature_pixels
                )));
            }
            let splits = ch.trees as u64 * ((1u64 << ch.tree_depth) - 1);
            let leaves = ch.trees as u64 * (1u64 << ch.tree_depth) * shape_len as u64;
            expected += 12 * ch.feature_pixels as u64 + 12 * splits + 4 * leaves;
        }
        if header.payload_bytes != payload.len() as u64 || expected != payload.len() as u64 {
            return Err(native(format!(
                "payload is {} bytes; header field payload_bytes says {} and the dimensions \
                 imply {expected}",
                payload.len(),
                header.payload_bytes
            )));
        }
        let digest = hex(&Sha256::digest(payload));
        if digest != header.payload_sha256 {
            return Err(native(format!(
                "payload SHA-256 {digest} does not match header field payload_sha256 {}",
                header.payload_sha256
            )));
        }
        let mut p = PayloadReader { bytes: payload };
        let initial_shape = p.f32s(shape_len);
        check_finite(&initial_shape, "initial shape")?;
        let mut cascades = Vec::with_capacity(header.cascades.len());
        for (c, ch) in header.cascades.iter().enumerate() {
            let anchor_idx = p.u32s(ch.feature_pixels);
            if let Some(bad) = anchor_idx.iter().find(|&&a| a as usize >= header.num_parts) {
                return Err(invalid(format!(
                    "cascade {c}: anchor index {bad} is not one of the {} parts",
                    header.num_parts
                )));
            }
            let deltas: Vec<[f32; 2]> = p
                .f32s(2 * ch.feature_pixels)
                .chunks_exact(2)
                .map(|d| [d[0], d[1]])
                .collect();
            let num_splits = ch.trees * ((1usize << ch.tree_depth) - 1);
            let mut splits = Vec::with_capacity(num_splits);
            for _ in 0..num_splits {
                let idx = p.u32s(2);
                let threshold = p.f32s(1)[0];
                if !threshold.is_finite() {
                    return Err(invalid(format!("cascade {c}: split threshold {threshold}")));
                }
                splits.push(Split {
                    idx1: idx[0],
                    idx2: idx[1],
                    threshold,
                });
            }
            let leaves = p.f32s(ch.trees * (1usize << ch.tree_depth) * shape_len);
            check_finite(&leaves, "leaf value")?;
            let flat: Vec<f32> = deltas.iter().flatten().copied().collect();
            check_finite(&flat, "delta")?;
            let forest = Forest {
                depth: ch.tree_depth,
                num_trees: ch.trees,
                splits,
                leaves,
            };
            cascades.push(Cascade::new(c, anchor_idx, deltas, forest)?);
        }
        Ok(Self {
            initial_shape,
            cascades,
            description: header.description,
        })
    }
}

/// Image ≈ [a −b; b a]·mean + t, with the relative residual of that least-squares fit.
struct SimilarityFit {
    a: f64,
    b: f64,
    tx: f64,
    ty: f64,
    relative_residual: f64,
}

#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct NativeHeader {
    num_parts: usize,
    cascades: Vec<NativeCascadeHeader>,
    description: String,
    payload_bytes: u64,
    payload_sha256: String,
}

#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct NativeCascadeHeader {
    feature_pixels: usize,
    trees: usize,
    tree_depth: u32,
}

/// Sequential reader over a native payload whose total length was checked against the header,
/// so every read is in bounds.
struct PayloadReader<'a> {
    bytes: &'a [u8],
}

impl PayloadReader<'_> {
    fn take(&mut self, n: usize) -> &[u8] {
        let (head, tail) = self.bytes.split_at(n.min(self.bytes.len()));
        self.bytes = tail;
        head
    }

    fn f32s(&mut self, n: usize) -> Vec<f32> {
        self.take(4 * n)
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    }

    fn u32s(&mut self, n: usize) -> Vec<u32> {
        self.take(4 * n)
            .chunks_exact(4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    }
}

fn take_u32(bytes: &[u8]) -> Option<(u32, &[u8])> {
    let (head, tail) = bytes.split_first_chunk::<4>()?;
    Some((u32::from_le_bytes(*head), tail))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn invalid(message: String) -> ModelFormatError {
    ModelFormatError::Invalid(message)
}

fn check_finite(values: &[f32], what: &str) -> Result<(), ModelFormatError> {
    match values.iter().find(|v| !v.is_finite()) {
        Some(v) => Err(invalid(format!("{what} {v} is not finite"))),
        None => Ok(()),
    }
}

/// Reads a `matrix<float,0,1>` (column vector) of at most `max_len` values.
fn read_column_vector(
    r: &mut DlibReader<'_>,
    what: &'static str,
    max_len: usize,
) -> Result<Vec<f32>, ModelFormatError> {
    let mut values = Vec::new();
    read_column_vector_into(r, what, max_len, &mut values)?;
    Ok(values)
}

/// Appends a `matrix<float,0,1>` of at most `max_len` values to `out`. dlib stores the
/// dimensions negated (newer format) or positive (older format); a column vector must have
/// exactly one column, as dlib's fixed-size deserializer requires.
fn read_column_vector_into(
    r: &mut DlibReader<'_>,
    what: &'static str,
    max_len: usize,
    out: &mut Vec<f32>,
) -> Result<(), ModelFormatError> {
    let offset = r.offset();
    let rows = r.read_i64(what)?;
    let cols = r.read_i64(what)?;
    let (rows, cols) = if rows <= 0 && cols <= 0 {
        (rows.unsigned_abs(), cols.unsigned_abs())
    } else if rows >= 0 && cols >= 0 {
        (rows as u64, cols as u64)
    } else {
        return Err(invalid(format!(
            "{what} at byte {offset}: matrix dimensions {rows}×{cols} mix signs"
        )));
    };
    if cols != 1 {
        return Err(invalid(format!(
            "{what} at byte {offset}: matrix has {cols} columns; a column vector has 1"
        )));
    }
    // Each float takes at least 4 bytes (two integers of at least 2 bytes).
    let max = max_len.min(r.remaining() / 4) as u64;
    if rows > max {
        return Err(DlibFormatError::LengthTooLarge {
            what,
            offset,
            len: rows,
            max,
            remaining: r.remaining(),
        }
        .into());
    }
    out.reserve(rows as usize);
    for _ in 0..rows {
        out.push(r.read_f32(what)?);
    }
    Ok(())
}

fn write_column_vector(w: &mut DlibWriter, values: &[f32]) {
    w.write_i64(-(values.len() as i64));
    w.write_i64(-1);
    for &v in values {
        w.write_f32(v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn rect(left: i64, top: i64, right: i64, bottom: i64) -> DlibRect {
        DlibRect {
            left,
            top,
            right,
            bottom,
        }
    }

    /// A small but complete model: 3 parts, 2 cascades of 3 depth-2 trees over 4 pixels.
    fn small_model() -> ShapePredictor {
        let initial_shape = vec![0.2, 0.3, 0.8, 0.3, 0.5, 0.75];
        let cascades = (0..2u32)
            .map(|c| {
                let forest = Forest {
                    depth: 2,
                    num_trees: 3,
                    splits: (0..9u32)
                        .map(|i| Split {
                            idx1: i % 4,
                            idx2: (i + 1 + c) % 4,
                            threshold: i as f32 * 3.5 - 10.0,
                        })
                        .collect(),
                    leaves: (0..3 * 4 * 6)
                        .map(|i| ((i * 7 + c as usize) % 11) as f32 * 0.001 - 0.005)
                        .collect(),
                };
                let anchors = vec![0, 1, 2, c % 3];
                let deltas = vec![[0.01, -0.02], [0.0, 0.05], [-0.03, 0.0], [0.1, 0.1]];
                Cascade::new(c as usize, anchors, deltas, forest).unwrap()
            })
            .collect();
        ShapePredictor {
            initial_shape,
            cascades,
            description: "unit-test model".into(),
        }
    }

    #[test]
    fn without_cascades_the_mean_shape_maps_corner_to_corner() {
        let mut model = small_model();
        model.cascades.clear();
        let image = GrayImage::new(8, 8);
        let fit = model.fit(&image, rect(10, 20, 110, 70));
        let expected = [[30.0, 35.0], [90.0, 35.0], [60.0, 57.5]];
        for (p, e) in fit.points.iter().zip(expected) {
            assert!(
                (p[0] - e[0]).abs() < 1e-4 && (p[1] - e[1]).abs() < 1e-4,
                "{p:?} {e:?}"
            );
        }
        assert_eq!(fit.rounded(), vec![[30, 35], [90, 35], [60, 58]]);
    }

    /// Two parts on a horizontal line; one depth-1 tree compares the pixels under them and
    /// moves part 0 right by 0.1 box widths when the left pixel is brighter by more than 10.
    fn pixel_comparison_model() -> ShapePredictor {
        let mut leaves = vec![0.0f32; 2 * 4];
        leaves[0] = 0.1;
        ShapePredictor {
            initial_shape: vec![0.25, 0.5, 0.75, 0.5],
            cascades: vec![Cascade::new(
                0,
                vec![0, 1],
                vec![[0.0, 0.0], [0.0, 0.0]],
                Forest {
                    depth: 1,
                    num_trees: 1,
                    splits: vec![Split {
                        idx1: 0,
                        idx2: 1,
                        threshold: 10.0,
                    }],
                    leaves,
                },
            )
            .unwrap()],
            description: String::new(),
        }
    }

    #[test]
    fn a_split_compares_the_pixels_under_the_shape() {
        let model = pixel_comparison_model();
        let bright_left =
            GrayImage::from_fn(101, 101, |x, _| image::Luma([if x < 50 { 200 } else { 0 }]));
        let fit = model.fit(&bright_left, rect(0, 0, 100, 100));
        assert!((fit.points[0][0] - 35.0).abs() < 1e-4, "{:?}", fit.points);
        let uniform = GrayImage::from_pixel(101, 101, image::Luma([90]));
        let fit = model.fit(&uniform, rect(0, 0, 100, 100));
        assert!((fit.points[0][0] - 25.0).abs() < 1e-4, "{:?}", fit.points);
        // Pixels outside the image read as 0: with the box shifted left so part 0 falls
        // outside, the left pixel is 0 and not brighter than the right one.
        let fit = model.fit(&bright_left, rect(-60, 0, 40, 100));
        assert!((fit.points[0][0] - -35.0).abs() < 1e-4, "{:?}", fit.points);
    }

    #[test]
    fn split_threshold_on_integer_differences_matches_the_float_comparison() {
        for t in [
            -3.5f32, -3.0, -0.25, 0.0, 0.25, 2.0, 2.999, 254.5, 1e9, -1e9,
        ] {
            let floor = i32::from(threshold_floor(t));
            for d in -255i32..=255 {
                assert_eq!(d > floor, d as f32 > t, "d={d} t={t}");
            }
        }
    }

    #[test]
    fn prefetched_leaf_sums_are_bit_identical_to_sequential_sums() {
        let shape_len = 2 * 68;
        let leaves: Vec<f32> = (0..shape_len * 40)
            .map(|i| ((i * 7919) % 1000) as f32 * 1e-3 - 0.4999 + (i % 3) as f32 * 1e-7)
            .collect();
        let offsets: Vec<usize> = (0..40).rev().map(|t| t * shape_len).collect();
        let mut expected: Vec<f32> = (0..shape_len).map(|i| i as f32 * 0.01).collect();
        let mut summed = expected.clone();
        for &o in &offsets {
            for (s, l) in expected.iter_mut().zip(&leaves[o..o + shape_len]) {
                *s += *l;
            }
        }
        add_leaves(&mut summed, &leaves, &offsets);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&summed), bits(&expected));
    }

    #[test]
    fn grey_conversion_is_dlibs_integer_channel_mean() {
        let rgb =
            RgbImage::from_raw(4, 1, vec![255, 255, 254, 1, 1, 0, 10, 20, 31, 0, 0, 255]).unwrap();
        assert_eq!(dlib_gray(&rgb).as_raw(), &vec![254, 0, 20, 85]);
    }

    #[test]
    fn tracking_rect_of_a_mean_shape_fit_is_its_box() {
        let mut model = small_model();
        model.cascades.clear();
        let r = rect(40, 30, 140, 130);
        let fit = model.fit(&GrayImage::new(4, 4), r);
        assert_eq!(model.tracking_rect(&fit), Some(r));
        assert!(model.shape_residual(&fit).unwrap() < 1e-6);
        let mut distorted = fit.clone();
        distorted.points[2] = [90.0, 40.0];
        assert!(model.shape_residual(&distorted).unwrap() > 0.2);
    }

    #[test]
    fn dlib_and_native_encodings_round_trip() {
        let model = small_model();
        let from_dlib = ShapePredictor::from_dlib_bytes(&model.to_dlib_bytes()).unwrap();
        assert_eq!(from_dlib.initial_shape, model.initial_shape);
        assert_eq!(from_dlib.cascades, model.cascades);
        let native = model.to_native_bytes();
        assert!(native.starts_with(NATIVE_MAGIC));
        assert_eq!(ShapePredictor::from_native_bytes(&native).unwrap(), model);
    }

    #[test]
    fn save_and_load_native_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("model.awbert");
        let model = small_model();
        model.save_native(&path).unwrap();
        assert_eq!(ShapePredictor::load(&path).unwrap(), model);
    }

    #[test]
    fn every_truncation_is_an_error() {
        let model = small_model();
        for bytes in [model.to_dlib_bytes(), model.to_native_bytes()] {
            for len in 0..bytes.len() {
                assert!(
                    ShapePredictor::from_dlib_bytes(&bytes[..len]).is_err()
                        && ShapePredictor::from_native_bytes(&bytes[..len]).is_err(),
                    "prefix of {len} bytes accepted"
                );
            }
        }
    }

    #[test]
    fn wrong_file_types_are_rejected_with_the_path() {
        let dir = tempfile::tempdir().unwrap();
        for (name, bytes) in [
            ("empty.dat", Vec::new()),
            ("image.dat", b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR".to_vec()),
            ("model.json", br#"{"num_parts": 68}"#.to_vec()),
        ] {
            let path = dir.path().join(name);
            std::fs::write(&path, &bytes).unwrap();
            let err = ShapePredictor::load(&path).unwrap_err();
            assert!(matches!(err, ModelError::Format { .. }), "{err}");
            assert!(err.to_string().contains(name), "{err}");
        }
        let missing = dir.path().join("missing.dat");
        let err = ShapePredictor::load(&missing).unwrap_err();
        assert!(matches!(err, ModelError::Io { .. }) && err.to_string().contains("missing.dat"));
    }

    #[test]
    fn huge_declared_lengths_are_rejected_before_allocating() {
        let mut w = DlibWriter::new();
        w.write_i32(1);
        w.write_i64(-(1i64 << 40));
        w.write_i64(-1);
        let err = ShapePredictor::from_dlib_bytes(&w.into_bytes()).unwrap_err();
        assert!(matches!(
            err,
            ModelFormatError::Dlib(DlibFormatError::LengthTooLarge { .. })
        ));

        let mut w = DlibWriter::new();
        w.write_i32(1);
        write_column_vector(&mut w, &[0.1, 0.2]);
        w.write_len(1);
        w.write_len(usize::MAX);
        let err = ShapePredictor::from_dlib_bytes(&w.into_bytes()).unwrap_err();
        assert!(matches!(
            err,
            ModelFormatError::Dlib(DlibFormatError::LengthTooLarge { .. })
        ));

        let mut native = small_model().to_native_bytes();
        let header_start = 16;
        let header_len = u32::from_le_bytes(native[12..16].try_into().unwrap()) as usize;
        let header = String::from_utf8(native[header_start..header_start + header_len].to_vec())
            .unwrap()
            .replace("\"trees\":3", "\"trees\":9");
        native.splice(header_start..header_start + header_len, header.bytes());
        let err = ShapePredictor::from_native_bytes(&native).unwrap_err();
        assert!(err.to_string().contains("payload"), "{err}");
    }

    #[test]
    fn a_corrupted_native_payload_fails_its_checksum() {
        let mut native = small_model().to_native_bytes();
        let last = native.len() - 1;
        native[last] ^= 0x40;
        let err = ShapePredictor::from_native_bytes(&native).unwrap_err();
        assert!(err.to_string().contains("SHA-256"), "{err}");
    }

    /// Decoding arbitrary corruptions must return (Ok or Err), never panic; an accepted model
    /// must be usable. Each property runs `cases` inputs (reported in the integration notes).
    fn decode_and_use(bytes: &[u8]) {
        let image = GrayImage::from_fn(16, 16, |x, y| image::Luma([(x * 16 + y) as u8]));
        for model in [
            ShapePredictor::from_dlib_bytes(bytes),
            ShapePredictor::from_native_bytes(bytes),
        ]
        .into_iter()
        .flatten()
        {
            let fit = model.fit(&image, rect(2, 2, 13, 13));
            assert_eq!(fit.points.len(), model.num_parts());
        }
    }

    fn mutated(bytes: Vec<u8>) -> impl Strategy<Value = Vec<u8>> {
        let len = bytes.len();
        proptest::collection::vec((0..len, any::<u8>(), 0u8..4), 1..8).prop_map(move |edits| {
            let mut out = bytes.clone();
            for (pos, value, kind) in edits {
                let pos = pos.min(out.len().saturating_sub(1));
                match kind {
                    0 => out[pos] = value,
                    1 => out[pos] ^= 1 << (value % 8),
                    2 => out.insert(pos, value),
                    _ => {
                        out.remove(pos);
                    }
                }
                if out.is_empty() {
                    out.push(value);
                }
            }
            out
        })
    }

    /// The small model's native encoding with payload bytes overwritten and the checksum
    /// recomputed, so the corruption reaches the structural checks behind the SHA-256.
    fn resealed_native_with_payload_edits(edits: &[(usize, u8)]) -> Vec<u8> {
        let mut bytes = small_model().to_native_bytes();
        let header_len = u32::from_le_bytes([bytes[12], bytes[13], bytes[14], bytes[15]]) as usize;
        let payload_start = 16 + header_len;
        let old_digest = hex(&Sha256::digest(&bytes[payload_start..]));
        let payload_len = bytes.len() - payload_start;
        for &(pos, value) in edits {
            bytes[payload_start + pos % payload_len] = value;
        }
        let new_digest = hex(&Sha256::digest(&bytes[payload_start..]));
        let header = String::from_utf8(bytes[16..payload_start].to_vec())
            .unwrap()
            .replace(&old_digest, &new_digest);
        bytes.splice(16..payload_start, header.into_bytes());
        bytes
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

        #[test]
        fn mutated_dlib_models_never_panic(bytes in mutated(small_model().to_dlib_bytes())) {
            decode_and_use(&bytes);
        }

        #[test]
        fn mutated_native_models_never_panic(bytes in mutated(small_model().to_native_bytes())) {
            decode_and_use(&bytes);
        }

        #[test]
        fn mutated_native_payloads_with_valid_checksums_never_panic(
            edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6)
        ) {
            decode_and_use(&resealed_native_with_payload_edits(&edits));
        }

        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
            decode_and_use(&bytes);
        }
    }
}
