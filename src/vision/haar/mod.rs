//! Viola-Jones face detection (thesis 1.2.1) on OpenCV's Haar cascades.
//!
//! The three elements of thesis 1.2.1 are here: Haar-like features computed in constant time from
//! integral images ([`integral`], eq. 1.1 and figure 1.3), boosted weak classifiers (eq. 1.2,
//! generalised to the small trees of OpenCV's cascades) and the attentional cascade whose early
//! stages reject most windows ([`cascade`]). The multi-scale scan reproduces OpenCV 4's
//! `CascadeClassifier::detectMultiScale` so that the same cascade file gives the same boxes
//! (issue 4 asks for IoU ≥ 0.9 with OpenCV on every face it finds):
//!
//! * scales `1, f, f², …` (f = `scale_factor`) while the window fits the image, filtered by
//!   `min_size`/`max_size` (or, if none survives, the one closest to `min_size`);
//! * at each scale the image is down-sampled to `round(size / scale)` with OpenCV's bit-exact
//!   bilinear resize and the fixed-size cascade window slides over it in steps of 2 pixels
//!   (1 pixel once the scale reaches 2), skipping the next position after a window that fails
//!   the very first stage;
//! * every window is variance-normalised exactly as OpenCV's `HaarEvaluator::setWindow`: the
//!   sum and sum of squares over the window shrunk by one pixel on each side give
//!   `1 / sqrt(area · Σx² − (Σx)²)`, and windows whose standard deviation is below 10 grey
//!   levels (`area · factor ≥ 0.1`) are skipped;
//! * hits are grouped by [`group`] (OpenCV's `groupRectangles`, eps 0.2, `min_neighbors`) and
//!   clipped to the image.
//!
//! With AVX2, stump and two-split cascades (all the stock face cascades) evaluate eight
//! neighbouring windows per vector instruction ([`lanes`]), with the same decisions as the
//! one-window evaluation below: at 640×480 with `min_size` 80 the frontal scan takes about 10 ms
//! of one core instead of 26 ms (`airway-booth bench vision`).
//!
//! The one-sided profile cascade is also run on the mirrored image for the other side of the face
//! ([`Mirroring`]).

pub mod cascade;
mod group;
mod integral;
mod lanes;
pub(crate) mod resize;

use std::path::Path;
use std::sync::Mutex;

use image::GrayImage;

pub use cascade::{CascadeError, HaarCascade};

use super::detect::{check_image, sort_best_first, DetectError, FaceBox, FaceDetector};
use group::group_rectangles;
use integral::IntegralTables;
use lanes::{Batched, LevelScan};

/// Debian `opencv-data`'s tree-based frontal face cascade (Lienhart), the booth's frontal
/// Viola-Jones detector.
pub const FRONTAL_CASCADE_PATH: &str =
    "/usr/share/opencv4/haarcascades/haarcascade_frontalface_alt2.xml";
/// Debian `opencv-data`'s profile face cascade (Bradley), for the profile camera.
pub const PROFILE_CASCADE_PATH: &str =
    "/usr/share/opencv4/haarcascades/haarcascade_profileface.xml";

/// OpenCV's `GROUP_EPS` in `detectMultiScale`.
const GROUP_EPS: f64 = 0.2;
/// Images are limited so that 32-bit integral sums cannot overflow: 255 · pixels < 2³¹.
const MAX_PIXELS: u64 = (i32::MAX as u64) / 255;
/// Smallest accepted pyramid step. OpenCV accepts anything above 1, but a factor this close to 1
/// already means hundreds of pyramid levels; smaller ones would make the work unbounded.
const MIN_SCALE_FACTOR: f64 = 1.01;

/// Parameters of the multi-scale scan, with OpenCV's `detectMultiScale` meaning and defaults.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HaarParams {
    /// Ratio between successive window sizes (OpenCV `scaleFactor`, default 1.1).
    pub scale_factor: f64,
    /// A grouped face needs more than this many raw hits (OpenCV `minNeighbors`, default 3);
    /// 0 returns the raw hits ungrouped.
    pub min_neighbors: u32,
    /// Smallest face (width, height) in pixels; (0, 0) means the cascade window.
    pub min_size: (u32, u32),
    /// Largest face (width, height) in pixels; `None` means the image size.
    pub max_size: Option<(u32, u32)>,
}

impl Default for HaarParams {
    fn default() -> Self {
        Self {
            scale_factor: 1.1,
            min_neighbors: 3,
            min_size: (0, 0),
            max_size: None,
        }
    }
}

/// Which way(s) round the cascade is applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mirroring {
    /// The image as captured (OpenCV's profile cascade finds faces turned to the image's left).
    AsTrained,
    /// The horizontally mirrored image, boxes mapped back: faces turned the other way.
    Mirrored,
    /// Both passes, boxes merged (overlapping boxes keep the better-supported one).
    BothSides,
}

/// A cascade's classifiers in the flat layout the scan evaluates.
enum Weak {
    /// All weak classifiers single splits: OpenCV's stump path (`predictOrderedStump`), which
    /// takes the first leaf below the threshold and the second otherwise.
    Stumps(Vec<Stump>),
    /// All weak classifiers two-split trees whose root leads to the second split on one side
    /// and to a leaf on the other (every tree of `haarcascade_frontalface_alt2.xml`).
    Pairs(Vec<SplitPair>),
    Trees {
        nodes: Vec<FlatNode>,
        trees: Vec<FlatTree>,
        leaves: Vec<f32>,
    },
}

/// A two-split tree evaluated without branching: both features are computed and the leaf is
/// selected, which gives OpenCV's result (features have no side effects) while avoiding the
/// unpredictable "descend or stop" branch of the general tree walk.
struct SplitPair {
    root_feature: usize,
    root_threshold: f32,
    /// Whether the root's "below threshold" side leads to the second split.
    second_on_below: bool,
    /// The leaf the root's other side leads to.
    root_leaf: f32,
    second_feature: usize,
    second_threshold: f32,
    second_below: f32,
    second_above: f32,
}

impl SplitPair {
    /// The pair form of `tree`, when it has that shape.
    fn from_tree(tree: &cascade::WeakTree) -> Option<Self> {
        let [root, second] = tree.nodes.as_slice() else {
            return None;
        };
        let leaf = |child: i32| (child <= 0).then(|| tree.leaves[child.unsigned_abs() as usize]);
        let (second_on_below, root_leaf) = match (root.left, root.right) {
            (1, other) => (true, leaf(other)?),
            (other, 1) => (false, leaf(other)?),
            _ => return None,
        };
        Some(Self {
            root_feature: root.feature,
            root_threshold: root.threshold,
            second_on_below,
            root_leaf,
            second_feature: second.feature,
            second_threshold: second.threshold,
            second_below: leaf(second.left)?,
            second_above: leaf(second.right)?,
        })
    }
}

struct Stump {
    feature: usize,
    threshold: f32,
    below: f32,
    above: f32,
}

struct FlatNode {
    feature: usize,
    threshold: f32,
    left: i32,
    right: i32,
}

struct FlatTree {
    first_node: usize,
    first_leaf: usize,
}

struct FlatStage {
    threshold: f32,
    first: usize,
    count: usize,
}

/// A feature's table offsets relative to the window's top-left entry, for one table stride.
#[derive(Clone, Copy, Default)]
struct FeatureOffsets {
    /// `u32` halves the table (≈ 125 kB for alt2's 2 094 features) so it stays in cache;
    /// offsets are below 2³² because images are limited to [`MAX_PIXELS`].
    corners: [[u32; 4]; 3],
    weights: [f32; 3],
}

/// Reusable per-detector buffers (pyramid level, integral tables, feature offsets).
struct Scratch {
    level: Vec<u8>,
    row_buffers: [Vec<u32>; 2],
    tables: IntegralTables,
    offsets: Vec<FeatureOffsets>,
    /// Table stride and rows the offsets were computed for (the tilted table's position
    /// depends on both).
    offsets_shape: (usize, usize),
    mirrored: Vec<u8>,
    hits: Vec<PixelRect>,
}

/// Viola-Jones detector on one OpenCV cascade.
pub struct HaarDetector {
    cascade: HaarCascade,
    stages: Vec<FlatStage>,
    weak: Weak,
    tilted: bool,
    params: HaarParams,
    mirroring: Mirroring,
    scratch: Mutex<Scratch>,
}

impl HaarDetector {
    /// A detector on `cascade`; rejects parameters OpenCV would reject or that make the scan
    /// unbounded.
    pub fn new(
        cascade: HaarCascade,
        params: HaarParams,
        mirroring: Mirroring,
    ) -> Result<Self, DetectError> {
        if !(params.scale_factor.is_finite() && params.scale_factor >= MIN_SCALE_FACTOR) {
            return Err(DetectError::InvalidParameter {
                name: "scale_factor",
                reason: format!(
                    "{} must be a finite number ≥ {MIN_SCALE_FACTOR}",
                    params.scale_factor
                ),
            });
        }
        let mut stages = Vec::with_capacity(cascade.stages.len());
        let stump_based = cascade.is_stump_based();
        let mut stumps = Vec::new();
        let (mut nodes, mut trees, mut leaves) = (Vec::new(), Vec::new(), Vec::new());
        for stage in &cascade.stages {
            let first = if stump_based {
                stumps.len()
            } else {
                trees.len()
            };
            for tree in &stage.trees {
                if stump_based {
                    let node = &tree.nodes[0];
                    stumps.push(Stump {
                        feature: node.feature,
                        threshold: node.threshold,
                        below: tree.leaves[0],
                        above: tree.leaves[1],
                    });
                } else {
                    trees.push(FlatTree {
                        first_node: nodes.len(),
                        first_leaf: leaves.len(),
                    });
                    nodes.extend(tree.nodes.iter().map(|n| FlatNode {
                        feature: n.feature,
                        threshold: n.threshold,
                        left: n.left,
                        right: n.right,
                    }));
                    leaves.extend_from_slice(&tree.leaves);
                }
            }
            stages.push(FlatStage {
                threshold: stage.threshold,
                first,
                count: stage.trees.len(),
            });
        }
        let pairs: Option<Vec<SplitPair>> = (!stump_based)
            .then(|| {
                cascade
                    .stages
                    .iter()
                    .flat_map(|s| &s.trees)
                    .map(SplitPair::from_tree)
                    .collect()
            })
            .flatten();
        let weak = if stump_based {
            Weak::Stumps(stumps)
        } else if let Some(pairs) = pairs {
            Weak::Pairs(pairs)
        } else {
            Weak::Trees {
                nodes,
                trees,
                leaves,
            }
        };
        let tilted = cascade.has_tilted_features();
        Ok(Self {
            cascade,
            stages,
            weak,
            tilted,
            params,
            mirroring,
            scratch: Mutex::new(Scratch {
                level: Vec::new(),
                row_buffers: [Vec::new(), Vec::new()],
                tables: IntegralTables::new(),
                offsets: Vec::new(),
                offsets_shape: (0, 0),
                mirrored: Vec::new(),
                hits: Vec::new(),
            }),
        })
    }

    /// The frontal detector on Debian's `haarcascade_frontalface_alt2.xml`.
    pub fn frontal(params: HaarParams) -> Result<Self, HaarLoadError> {
        let cascade = HaarCascade::load(Path::new(FRONTAL_CASCADE_PATH))?;
        Ok(Self::new(cascade, params, Mirroring::AsTrained)?)
    }

    /// The profile detector on Debian's `haarcascade_profileface.xml`, on the given side(s).
    pub fn profile(params: HaarParams, mirroring: Mirroring) -> Result<Self, HaarLoadError> {
        let cascade = HaarCascade::load(Path::new(PROFILE_CASCADE_PATH))?;
        Ok(Self::new(cascade, params, mirroring)?)
    }

    pub fn cascade(&self) -> &HaarCascade {
        &self.cascade
    }

    pub fn params(&self) -> &HaarParams {
        &self.params
    }

    /// Whether windows are evaluated in AVX2 batches of eight ([`lanes`]): stump and two-split
    /// cascades on a CPU with AVX2. Otherwise one window at a time (the same boxes, slower).
    pub fn uses_batched_scan(&self) -> bool {
        Batched::new(&self.weak).is_some()
    }

    /// OpenCV's `detectMultiScale2` on a row-major image: grouped boxes with neighbour counts,
    /// clipped to the image, in grouping order.
    fn detect_multiscale(
        &self,
        pixels: &[u8],
        width: usize,
        height: usize,
        scratch: &mut Scratch,
    ) -> Vec<(PixelRect, u32)> {
        self.scan_pyramid(pixels, width, height, scratch, Batching::WhenSupported);
        group_rectangles(&scratch.hits, self.params.min_neighbors, GROUP_EPS)
            .into_iter()
            .filter_map(|(r, n)| clip(r, width as i32, height as i32).map(|r| (r, n)))
            .collect()
    }

    /// The raw hits of every pyramid level into `scratch.hits`, in OpenCV's scan order.
    fn scan_pyramid(
        &self,
        pixels: &[u8],
        width: usize,
        height: usize,
        scratch: &mut Scratch,
        batching: Batching,
    ) {
        scratch.hits.clear();
        let (win_w, win_h) = (self.cascade.window_width, self.cascade.window_height);
        if width < win_w || height < win_h {
            return;
        }
        let scales = pyramid_scales(&self.params, width, height, win_w, win_h);
        let Some(&first_scale) = scales.first() else {
            return;
        };
        // Every level is stored with the first (largest) level's stride and row count, so one
        // set of feature offsets serves the whole pyramid.
        let stride = (width as f32 / first_scale).round_ties_even() as usize + 1;
        let rows = (height as f32 / first_scale).round_ties_even() as usize + 1;
        if scratch.offsets_shape != (stride, rows)
            || scratch.offsets.len() != self.cascade.features.len()
        {
            scratch.offsets = self.feature_offsets(stride, integral::plane_len(stride, rows));
            scratch.offsets_shape = (stride, rows);
        }
        let Scratch {
            level,
            row_buffers,
            tables,
            offsets,
            hits,
            ..
        } = scratch;
        let batched = match batching {
            Batching::WhenSupported => Batched::new(&self.weak),
            #[cfg(test)]
            Batching::Never => None,
        };
        for &scale in &scales {
            let level_w = (width as f32 / scale).round_ties_even() as usize;
            let level_h = (height as f32 / scale).round_ties_even() as usize;
            if level_w == 0 || level_h == 0 {
                continue;
            }
            resize::resize_linear_exact(
                pixels,
                width,
                height,
                level,
                level_w,
                level_h,
                row_buffers,
            );
            tables.compute(level, level_w, level_h, stride, rows, self.tilted);
            let step = if scale >= 2.0 { 1 } else { 2 };
            let work_w = (level_w + 1).saturating_sub(win_w);
            let work_h = (level_h + 1).saturating_sub(win_h);
            let box_w = (win_w as f32 * scale).round_ties_even() as i32;
            let box_h = (win_h as f32 * scale).round_ties_even() as i32;
            if let Some(batched) = &batched {
                batched.run(
                    &LevelScan {
                        sums: &tables.sums,
                        squares: &tables.squares,
                        stride,
                        offsets,
                        stages: &self.stages,
                        window: (win_w, win_h),
                        work: (work_w, work_h),
                        step,
                        scale,
                        box_size: (box_w, box_h),
                    },
                    hits,
                );
                continue;
            }
            // General trees (or no AVX2): one window at a time.
            for y in (0..work_h).step_by(step) {
                let mut x = 0;
                while x < work_w {
                    let outcome = self.classify_window(tables, offsets, y * stride + x);
                    match outcome {
                        WindowOutcome::Face => hits.push(PixelRect {
                            x: (x as f32 * scale).round_ties_even() as i32,
                            y: (y as f32 * scale).round_ties_even() as i32,
                            width: box_w,
                            height: box_h,
                        }),
                        // OpenCV skips the next position after a first-stage rejection.
                        WindowOutcome::RejectedAtFirstStage => x += step,
                        WindowOutcome::Flat | WindowOutcome::RejectedLater => {}
                    }
                    x += step;
                }
            }
        }
    }

    /// Offsets of every feature's rectangle corners for tables of the given stride;
    /// `tilted_offset` is where the tilted table starts in the sums buffer.
    fn feature_offsets(&self, stride: usize, tilted_offset: usize) -> Vec<FeatureOffsets> {
        self.cascade
            .features
            .iter()
            .map(|feature| {
                let mut out = FeatureOffsets::default();
                for (slot, rect) in feature.rects.iter().enumerate() {
                    // Validated non-negative and inside the window at load time.
                    let (x, y, w, h) = (
                        rect.x as usize,
                        rect.y as usize,
                        rect.width as usize,
                        rect.height as usize,
                    );
                    out.weights[slot] = rect.weight;
                    out.corners[slot] = if feature.tilted {
                        [
                            tilted_offset + x + stride * y,
                            tilted_offset + x - h + stride * (y + h),
                            tilted_offset + x + w + stride * (y + w),
                            tilted_offset + x + w - h + stride * (y + w + h),
                        ]
                    } else {
                        [
                            x + stride * y,
                            x + w + stride * y,
                            x + stride * (y + h),
                            x + w + stride * (y + h),
                        ]
                    }
                    .map(|offset| offset as u32);
                }
                out
            })
            .collect()
    }

    /// Variance normalisation and the cascade on the window whose top-left table entry is `at`.
    fn classify_window(
        &self,
        tables: &IntegralTables,
        offsets: &[FeatureOffsets],
        at: usize,
    ) -> WindowOutcome {
        let stride = tables.stride;
        let (win_w, win_h) = (self.cascade.window_width, self.cascade.window_height);
        // OpenCV's normrect: the window shrunk by one pixel on every side.
        let norm = [
            stride + 1,
            stride + win_w - 1,
            stride * (win_h - 1) + 1,
            stride * (win_h - 1) + win_w - 1,
        ];
        let sums = &tables.sums;
        let squares = &tables.squares;
        let sq = |k: usize| squares[at.wrapping_add(norm[k])];
        let window_sum = corner_sum(sums, at, norm.map(|o| o as u32));
        let window_squares = sq(0)
            .wrapping_sub(sq(1))
            .wrapping_sub(sq(2))
            .wrapping_add(sq(3));
        let area = ((win_w - 2) * (win_h - 2)) as f64;
        let spread =
            area * f64::from(window_squares) - f64::from(window_sum) * f64::from(window_sum);
        if spread <= 0.0 {
            return WindowOutcome::Flat;
        }
        let norm_factor = (1.0 / spread.sqrt()) as f32;
        if area * f64::from(norm_factor) >= 0.1 {
            return WindowOutcome::Flat;
        }
        let passed = match &self.weak {
            Weak::Stumps(stumps) => self.run_stumps(stumps, offsets, sums, at, norm_factor),
            Weak::Pairs(pairs) => self.run_pairs(pairs, offsets, sums, at, norm_factor),
            Weak::Trees {
                nodes,
                trees,
                leaves,
            } => self.run_trees(nodes, trees, leaves, offsets, sums, at, norm_factor),
        };
        match passed {
            None => WindowOutcome::Face,
            Some(0) => WindowOutcome::RejectedAtFirstStage,
            Some(_) => WindowOutcome::RejectedLater,
        }
    }

    /// OpenCV's `predictOrderedStump`: the index of the rejecting stage, `None` if all pass.
    #[inline]
    fn run_stumps(
        &self,
        stumps: &[Stump],
        offsets: &[FeatureOffsets],
        sums: &[i32],
        at: usize,
        norm_factor: f32,
    ) -> Option<usize> {
        for (index, stage) in self.stages.iter().enumerate() {
            // OpenCV accumulates the f32 leaf values in double precision.
            let mut score = 0.0f64;
            for stump in &stumps[stage.first..stage.first + stage.count] {
                let value = feature_value(&offsets[stump.feature], sums, at, norm_factor);
                score += f64::from(if value < stump.threshold {
                    stump.below
                } else {
                    stump.above
                });
            }
            if score < f64::from(stage.threshold) {
                return Some(index);
            }
        }
        None
    }

    /// [`Weak::Pairs`]: the index of the rejecting stage, `None` if all pass.
    #[inline]
    fn run_pairs(
        &self,
        pairs: &[SplitPair],
        offsets: &[FeatureOffsets],
        sums: &[i32],
        at: usize,
        norm_factor: f32,
    ) -> Option<usize> {
        for (index, stage) in self.stages.iter().enumerate() {
            let mut score = 0.0f64;
            for pair in &pairs[stage.first..stage.first + stage.count] {
                let root = feature_value(&offsets[pair.root_feature], sums, at, norm_factor);
                let second = feature_value(&offsets[pair.second_feature], sums, at, norm_factor);
                let second_leaf = if second < pair.second_threshold {
                    pair.second_below
                } else {
                    pair.second_above
                };
                let via_second = (root < pair.root_threshold) == pair.second_on_below;
                score += f64::from(if via_second {
                    second_leaf
                } else {
                    pair.root_leaf
                });
            }
            if score < f64::from(stage.threshold) {
                return Some(index);
            }
        }
        None
    }

    /// OpenCV's `predictOrdered`: the index of the rejecting stage, `None` if all pass.
    #[inline]
    #[allow(clippy::too_many_arguments)]
    fn run_trees(
        &self,
        nodes: &[FlatNode],
        trees: &[FlatTree],
        leaves: &[f32],
        offsets: &[FeatureOffsets],
        sums: &[i32],
        at: usize,
        norm_factor: f32,
    ) -> Option<usize> {
        for (index, stage) in self.stages.iter().enumerate() {
            let mut score = 0.0f64;
            for tree in &trees[stage.first..stage.first + stage.count] {
                let mut child = 0i32;
                loop {
                    let node = &nodes[tree.first_node + child as usize];
                    let value = feature_value(&offsets[node.feature], sums, at, norm_factor);
                    child = if value < node.threshold {
                        node.left
                    } else {
                        node.right
                    };
                    if child <= 0 {
                        break;
                    }
                }
                score += f64::from(leaves[tree.first_leaf + child.unsigned_abs() as usize]);
            }
            if score < f64::from(stage.threshold) {
                return Some(index);
            }
        }
        None
    }

    /// Runs the scan on `image` as configured by [`Mirroring`].
    pub fn detect_with_neighbors(
        &self,
        image: &GrayImage,
    ) -> Result<Vec<(PixelRect, u32)>, DetectError> {
        check_image(image, MAX_PIXELS)?;
        let (width, height) = (image.width() as usize, image.height() as usize);
        let mut guard = self
            .scratch
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        let scratch = &mut *guard;
        let mut found = Vec::new();
        if matches!(self.mirroring, Mirroring::AsTrained | Mirroring::BothSides) {
            found.extend(self.detect_multiscale(image.as_raw(), width, height, scratch));
        }
        if matches!(self.mirroring, Mirroring::Mirrored | Mirroring::BothSides) {
            let mut mirrored = std::mem::take(&mut scratch.mirrored);
            mirrored.clear();
            for row in image.as_raw().chunks_exact(width) {
                mirrored.extend(row.iter().rev());
            }
            let mirrored_hits = self.detect_multiscale(&mirrored, width, height, scratch);
            scratch.mirrored = mirrored;
            for (r, n) in mirrored_hits {
                let back = PixelRect {
                    x: width as i32 - r.x - r.width,
                    y: r.y,
                    width: r.width,
                    height: r.height,
                };
                let duplicate = found.iter_mut().find(|(f, _)| iou(f, &back) > 0.5);
                match duplicate {
                    Some(existing) if existing.1 >= n => {}
                    Some(existing) => *existing = (back, n),
                    None => found.push((back, n)),
                }
            }
        }
        Ok(found)
    }
}

impl FaceDetector for HaarDetector {
    /// Boxes with the number of grouped raw hits as score.
    fn detect(&self, image: &GrayImage) -> Result<Vec<FaceBox>, DetectError> {
        let mut boxes: Vec<FaceBox> = self
            .detect_with_neighbors(image)?
            .into_iter()
            .map(|(r, n)| {
                FaceBox::new(
                    r.x as f32,
                    r.y as f32,
                    r.width as f32,
                    r.height as f32,
                    n as f32,
                )
            })
            .collect();
        sort_best_first(&mut boxes);
        Ok(boxes)
    }
}

/// Failure to build a stock detector: the cascade file or the parameters.
#[derive(Debug, thiserror::Error)]
pub enum HaarLoadError {
    #[error(transparent)]
    Cascade(#[from] CascadeError),
    #[error(transparent)]
    Parameters(#[from] DetectError),
}

/// An integer pixel rectangle with OpenCV `cv::Rect` semantics: columns `x..x+width`, rows
/// `y..y+height`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct PixelRect {
    pub x: i32,
    pub y: i32,
    pub width: i32,
    pub height: i32,
}

fn iou(a: &PixelRect, b: &PixelRect) -> f64 {
    let ix = (a.x + a.width).min(b.x + b.width) - a.x.max(b.x);
    let iy = (a.y + a.height).min(b.y + b.height) - a.y.max(b.y);
    if ix <= 0 || iy <= 0 {
        return 0.0;
    }
    let inter = f64::from(ix) * f64::from(iy);
    inter
        / (f64::from(a.width) * f64::from(a.height) + f64::from(b.width) * f64::from(b.height)
            - inter)
}

/// Whether the scan may evaluate windows in AVX2 batches ([`lanes`]).
#[derive(Clone, Copy)]
enum Batching {
    WhenSupported,
    /// One window at a time, the reference the batched scan is tested against.
    #[cfg(test)]
    Never,
}

enum WindowOutcome {
    /// Too little contrast to normalise (OpenCV's `setWindow` refuses it).
    Flat,
    RejectedAtFirstStage,
    RejectedLater,
    Face,
}

/// OpenCV's scale list: every `f^k` whose rounded window fits the image, then those within
/// `[min_size, max_size]`; if none is, the one whose window is closest to `min_size`.
fn pyramid_scales(
    params: &HaarParams,
    width: usize,
    height: usize,
    win_w: usize,
    win_h: usize,
) -> Vec<f32> {
    let (max_w, max_h) = match params.max_size {
        Some((w, h)) if w > 0 && h > 0 => (w as i64, h as i64),
        _ => (width as i64, height as i64),
    };
    let (min_w, min_h) = (i64::from(params.min_size.0), i64::from(params.min_size.1));
    let mut all = Vec::new();
    let mut factor = 1.0f64;
    loop {
        let w = (win_w as f64 * factor).round_ties_even() as i64;
        let h = (win_h as f64 * factor).round_ties_even() as i64;
        if w > width as i64 || h > height as i64 {
            break;
        }
        all.push(factor as f32);
        factor *= params.scale_factor;
    }
    let window = |s: f32| {
        (
            (win_w as f32 * s).round_ties_even() as i64,
            (win_h as f32 * s).round_ties_even() as i64,
        )
    };
    let mut chosen = Vec::new();
    for &s in &all {
        let (w, h) = window(s);
        if w > max_w || h > max_h {
            break;
        }
        if w < min_w || h < min_h {
            continue;
        }
        chosen.push(s);
    }
    if chosen.is_empty() {
        let distance = |s: f32| {
            let (w, h) = window(s);
            ((min_w - w) * (min_w - w) + (min_h - h) * (min_h - h)) as f64
        };
        let mut best: Option<f32> = None;
        for &s in &all {
            if best.is_none_or(|b| distance(b) > distance(s)) {
                best = Some(s);
            }
        }
        chosen.extend(best);
    }
    chosen
}

/// Sum over a rectangle from its four table corners (thesis figure 1.3), relative to `at`.
/// Wrapping arithmetic: the tables hold sums modulo 2³², and an index can only be out of range
/// through a bug, which the slice bounds check still catches.
#[inline(always)]
fn corner_sum(sums: &[i32], at: usize, corners: [u32; 4]) -> i32 {
    let entry = |k: usize| sums[at.wrapping_add(corners[k] as usize)];
    entry(0)
        .wrapping_sub(entry(1))
        .wrapping_sub(entry(2))
        .wrapping_add(entry(3))
}

/// A feature's variance-normalised value, with OpenCV's operation order in f32:
/// `(w₀·s₀ + w₁·s₁ [+ w₂·s₂]) · norm_factor` (`HaarEvaluator::OptFeature::calc`).
#[inline(always)]
fn feature_value(f: &FeatureOffsets, sums: &[i32], at: usize, norm_factor: f32) -> f32 {
    let mut total = f.weights[0] * corner_sum(sums, at, f.corners[0]) as f32
        + f.weights[1] * corner_sum(sums, at, f.corners[1]) as f32;
    if f.weights[2] != 0.0 {
        total += f.weights[2] * corner_sum(sums, at, f.corners[2]) as f32;
    }
    total * norm_factor
}

/// Intersection with the image (OpenCV's `clipObjects`); `None` when nothing remains.
fn clip(r: PixelRect, width: i32, height: i32) -> Option<PixelRect> {
    let x0 = r.x.max(0);
    let y0 = r.y.max(0);
    let x1 = (r.x + r.width).min(width);
    let y1 = (r.y + r.height).min(height);
    (x1 > x0 && y1 > y0).then(|| PixelRect {
        x: x0,
        y: y0,
        width: x1 - x0,
        height: y1 - y0,
    })
}

/// Grey conversion as OpenCV's `cvtColor(..., COLOR_RGB2GRAY)` on 8-bit images: ITU-R BT.601
/// weights in 15-bit fixed point, `(9798·R + 19235·G + 3735·B + 2¹⁴) >> 15` (checked against
/// OpenCV 4.14 on 90 000 random pixels). Colour frames then
/// give the cascade exactly the pixels OpenCV's detector would see.
pub fn opencv_gray(rgb: &image::RgbImage) -> GrayImage {
    GrayImage::from_fn(rgb.width(), rgb.height(), |x, y| {
        let [r, g, b] = rgb.get_pixel(x, y).0.map(u32::from);
        image::Luma([((r * 9798 + g * 19235 + b * 3735 + (1 << 14)) >> 15) as u8])
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grey_conversion_matches_opencv_values() {
        // Reference values printed by cv2.cvtColor(..., COLOR_RGB2GRAY) (OpenCV 4.14).
        let pixels = [
            [255, 0, 0],
            [0, 255, 0],
            [0, 0, 255],
            [12, 200, 77],
            [255, 255, 255],
            [1, 2, 3],
            [128, 129, 127],
        ];
        let expected = [76u8, 150, 29, 130, 255, 2, 128];
        let rgb = image::RgbImage::from_fn(pixels.len() as u32, 1, |x, _| {
            image::Rgb(pixels[x as usize])
        });
        assert_eq!(opencv_gray(&rgb).into_raw(), expected);
    }

    #[test]
    fn scales_follow_opencv_rounding_and_size_limits() {
        let defaults = HaarParams::default();
        let scales = pyramid_scales(&defaults, 640, 480, 20, 20);
        // Windows round(20·1.1^k) up to 480 pixels: k = 0..=33 (20·1.1^33 ≈ 464, 1.1^34 ≈ 511).
        assert_eq!(scales.len(), 34);
        assert_eq!(scales[0], 1.0);
        let min80 = pyramid_scales(
            &HaarParams {
                min_size: (80, 80),
                ..defaults
            },
            640,
            480,
            20,
            20,
        );
        assert!((20.0 * min80[0]).round() >= 80.0 && (20.0 * min80[0] / 1.1).round() < 80.0);
        // No scale inside [min, max]: the one closest to min_size is used.
        // Windows near 96 pixels are round(20·1.1^16) = 92 and round(20·1.1^17) = 101.
        let exact = pyramid_scales(
            &HaarParams {
                min_size: (96, 96),
                max_size: Some((96, 96)),
                ..defaults
            },
            640,
            480,
            20,
            20,
        );
        assert_eq!(exact.len(), 1);
        assert_eq!((20.0 * exact[0]).round(), 92.0);
        assert!(pyramid_scales(&defaults, 19, 480, 20, 20).is_empty());
    }

    #[test]
    fn clipping_drops_boxes_outside_the_image() {
        let inside = PixelRect {
            x: -5,
            y: 10,
            width: 20,
            height: 20,
        };
        assert_eq!(
            clip(inside, 100, 100),
            Some(PixelRect {
                x: 0,
                y: 10,
                width: 15,
                height: 20
            })
        );
        assert_eq!(
            clip(
                PixelRect {
                    x: 100,
                    y: 0,
                    width: 5,
                    height: 5
                },
                100,
                100
            ),
            None
        );
    }

    /// The stock cascade `file` cut after its first `stages` stages: shallow cascades accept
    /// thousands of windows, so comparing their hits compares the window decisions of every
    /// stage mask and of the first-stage skip rule, not only the few final faces.
    fn truncated_stock_cascade(file: &str, stages: usize) -> HaarCascade {
        let path = Path::new("/usr/share/opencv4/haarcascades").join(file);
        let mut cascade = HaarCascade::load(&path)
            .unwrap_or_else(|e| panic!("{e} (install Debian's opencv-data)"));
        cascade.stages.truncate(stages);
        cascade
    }

    /// The committed astronaut portrait (512×512) and the 640×480 benchmark frame, plus a frame
    /// whose width is no multiple of the batch width at any level.
    fn scan_test_images() -> Vec<GrayImage> {
        let portrait = image::open(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("tests/data/vision/opencv_astronaut_gray.png"),
        )
        .expect("committed test image")
        .to_luma8();
        let odd = image::imageops::crop_imm(&portrait, 3, 5, 301, 257).to_image();
        let frame = crate::cli::detect::bench_frame().expect("benchmark frame");
        vec![portrait, frame, odd]
    }

    #[test]
    fn batched_scan_matches_the_one_window_scan() {
        if Batched::new(&Weak::Stumps(Vec::new())).is_none() {
            eprintln!("no AVX2 on this CPU: the batched scan is not used, nothing to compare");
            return;
        }
        let images = scan_test_images();
        // Two-split trees (alt2), stumps (profile), tilted stumps (cat face, extended set).
        let cases = [
            ("haarcascade_frontalface_alt2.xml", [1, 3, 20]),
            ("haarcascade_profileface.xml", [1, 4, 26]),
            ("haarcascade_frontalcatface_extended.xml", [1, 3, 20]),
        ];
        let mut compared_hits = 0;
        for (file, depths) in cases {
            for stages in depths {
                let cascade = truncated_stock_cascade(file, stages);
                let detector = HaarDetector::new(
                    cascade,
                    HaarParams {
                        min_neighbors: 0,
                        ..HaarParams::default()
                    },
                    Mirroring::AsTrained,
                )
                .expect("valid parameters");
                assert!(!matches!(detector.weak, Weak::Trees { .. }), "{file}");
                let mut scratch = detector.scratch.lock().expect("fresh lock");
                for image in &images {
                    let (w, h) = (image.width() as usize, image.height() as usize);
                    detector.scan_pyramid(image.as_raw(), w, h, &mut scratch, Batching::Never);
                    let one_window = scratch.hits.clone();
                    detector.scan_pyramid(
                        image.as_raw(),
                        w,
                        h,
                        &mut scratch,
                        Batching::WhenSupported,
                    );
                    assert!(
                        scratch.hits == one_window,
                        "{file}, {stages} stages, {w}×{h}: {} batched hits vs {} one-window",
                        scratch.hits.len(),
                        one_window.len()
                    );
                    compared_hits += one_window.len();
                }
            }
        }
        // One-stage cascades accept a large share of all windows.
        assert!(
            compared_hits > 100_000,
            "only {compared_hits} hits compared"
        );
    }

    #[test]
    fn too_small_a_scale_factor_is_refused() {
        // The parameter check does not depend on the cascade; use a minimal one.
        let tiny = r#"<opencv_storage><cascade><stageType>BOOST</stageType><featureType>HAAR</featureType>
            <height>4</height><width>4</width><featureParams><maxCatCount>0</maxCatCount></featureParams>
            <stages><_><stageThreshold>0</stageThreshold><weakClassifiers><_><internalNodes>0 -1 0 0.1</internalNodes>
            <leafValues>-1 1</leafValues></_></weakClassifiers></_></stages>
            <features><_><rects><_>0 0 4 2 -1.</_><_>0 2 4 2 1.</_></rects></_></features></cascade></opencv_storage>"#;
        let cascade = HaarCascade::from_xml(tiny, Path::new("tiny.xml")).expect("valid");
        let params = HaarParams {
            scale_factor: 1.0,
            ..HaarParams::default()
        };
        assert!(matches!(
            HaarDetector::new(cascade, params, Mirroring::AsTrained),
            Err(DetectError::InvalidParameter {
                name: "scale_factor",
                ..
            })
        ));
    }
}
