//! The sliding-window scan of one pyramid level, eight neighbouring windows at a time (AVX2).
//!
//! A window's cascade evaluation (thesis 1.2.1: rectangle sums from the integral image, eq. 1.1,
//! boosted weak classifiers, eq. 1.2, rejecting stages) reads every table entry at a fixed offset
//! from the window's top-left corner. Eight windows side by side on one scan row therefore read
//! eight consecutive entries (every second one at OpenCV's 2-pixel step) for each corner of each
//! rectangle: one 256-bit load serves eight windows, and each arithmetic step of the one-window
//! evaluation becomes one vector instruction. The decisions stay those of the one-window
//! evaluation ([`super::HaarDetector::classify_window`]), operation for operation: the same `f32`
//! feature arithmetic in the same order, the same `f64` variance normalisation and stage sums,
//! no fused multiply-add. A batch runs a stage while any of its windows is still alive; windows
//! that already failed are computed along and ignored.
//!
//! OpenCV's scan skips the position after a window rejected by the first stage. That decision
//! needs the first stage's result of the window before, so every batch evaluates the first
//! stage on all eight positions, then replays the skip rule from left to right to find the
//! windows OpenCV examines; only those go on to the later stages. The same windows are examined
//! and the same hits reported, in the same order, as by the one-window scan
//! (`batched_scan_matches_the_one_window_scan` in [`super`] checks it window by window).
//!
//! Only stumps and two-split trees ([`super::Weak::Stumps`], [`super::Weak::Pairs`]: every stock
//! face cascade) are batched; general trees branch per window and use the one-window scan, as
//! do CPUs without AVX2 (checked at run time).

use super::integral::TAIL_PADDING;
use super::{FeatureOffsets, FlatStage, PixelRect, SplitPair, Stump, Weak};

/// Windows evaluated together: one 256-bit register of `i32` or `f32`.
const LANES: usize = 8;

// A batch reads `LANES · step` entries from its first window's position (step ≤ 2); at the end
// of the last scan row that reaches past the level into the tables' tail padding.
const _: () = assert!(LANES * 2 <= TAIL_PADDING + 1);

/// Bit `i` set: lane `i`.
type Mask = u32;

/// Everything the scan of one pyramid level reads.
pub(super) struct LevelScan<'a> {
    pub sums: &'a [i32],
    pub squares: &'a [u32],
    pub stride: usize,
    pub offsets: &'a [FeatureOffsets],
    pub stages: &'a [FlatStage],
    pub window: (usize, usize),
    /// Window positions per row (`x < work.0`) and rows (`y < work.1`) of this level.
    pub work: (usize, usize),
    /// OpenCV's scan step at this level: 2 pixels below scale 2, 1 pixel from scale 2.
    pub step: usize,
    /// Pyramid scale, to map a window position back to the frame.
    pub scale: f32,
    /// The window's size in the frame at this scale.
    pub box_size: (i32, i32),
}

#[derive(Clone, Copy)]
enum BatchedWeak<'a> {
    Stumps(&'a [Stump]),
    Pairs(&'a [SplitPair]),
}

/// The batched scan of a cascade; only built when the CPU supports AVX2.
pub(super) struct Batched<'a> {
    weak: BatchedWeak<'a>,
}

impl<'a> Batched<'a> {
    /// `None` when the weak classifiers are general trees or the CPU lacks AVX2.
    pub fn new(weak: &'a Weak) -> Option<Self> {
        let weak = match weak {
            Weak::Stumps(stumps) => BatchedWeak::Stumps(stumps),
            Weak::Pairs(pairs) => BatchedWeak::Pairs(pairs),
            Weak::Trees { .. } => return None,
        };
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            return Some(Self { weak });
        }
        let _ = weak;
        None
    }

    /// Appends every face window of the level to `hits`, in OpenCV's scan order.
    pub fn run(&self, level: &LevelScan, hits: &mut Vec<PixelRect>) {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Batched` is only constructed after AVX2 support was detected, the one
        // requirement of the AVX2 functions (their memory reads are bounds-checked slices).
        unsafe {
            avx2::scan_level(self.weak, level, hits)
        };
        #[cfg(not(target_arch = "x86_64"))]
        let _ = (level, hits);
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    // Only `scan_level` is compiled for AVX2; the helpers are always inlined into it (a
    // `#[target_feature]` function cannot be `#[inline(always)]`), so their intrinsics compile to
    // single instructions.
    use super::{BatchedWeak, FeatureOffsets, FlatStage, LevelScan, Mask, PixelRect, LANES};

    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn scan_level(
        weak: BatchedWeak,
        level: &LevelScan,
        hits: &mut Vec<PixelRect>,
    ) {
        match level.step {
            1 => {
                for y in 0..level.work.1 {
                    scan_row::<1>(weak, level, y, hits);
                }
            }
            _ => {
                for y in (0..level.work.1).step_by(2) {
                    scan_row::<2>(weak, level, y, hits);
                }
            }
        }
    }

    /// One scan row: positions `0, STEP, 2·STEP, …` in batches of [`LANES`].
    #[inline(always)]
    unsafe fn scan_row<const STEP: usize>(
        weak: BatchedWeak,
        level: &LevelScan,
        y: usize,
        hits: &mut Vec<PixelRect>,
    ) {
        let work_w = level.work.0;
        let row_start = y * level.stride;
        // OpenCV's rule: the position after a first-stage rejection is not examined.
        let mut skip_next = false;
        let mut x = 0;
        while x < work_w {
            let at = row_start + x;
            let (norm, usable) = norm_factors::<STEP>(level, at);
            let rejected_first = if usable == 0 {
                0
            } else {
                stage_rejections::<STEP>(weak, level, &level.stages[0], at, norm)
            };
            let mut alive: Mask = 0;
            for lane in 0..LANES {
                if x + lane * STEP >= work_w {
                    break;
                }
                let bit = 1 << lane;
                if skip_next {
                    skip_next = false;
                } else if usable & bit == 0 {
                    // Too flat to normalise: examined, but not a first-stage rejection.
                } else if rejected_first & bit != 0 {
                    skip_next = true;
                } else {
                    alive |= bit;
                }
            }
            for stage in &level.stages[1..] {
                if alive == 0 {
                    break;
                }
                alive &= !stage_rejections::<STEP>(weak, level, stage, at, norm);
            }
            while alive != 0 {
                let lane = alive.trailing_zeros() as usize;
                alive &= alive - 1;
                let window_x = x + lane * STEP;
                hits.push(PixelRect {
                    x: (window_x as f32 * level.scale).round_ties_even() as i32,
                    y: (y as f32 * level.scale).round_ties_even() as i32,
                    width: level.box_size.0,
                    height: level.box_size.1,
                });
            }
            x += LANES * STEP;
        }
    }

    /// Entries `base, base + STEP, …, base + 7·STEP` of a table of 32-bit entries.
    #[inline(always)]
    unsafe fn load<const STEP: usize, T: Copy>(table: &[T], base: usize) -> __m256i {
        const { assert!(std::mem::size_of::<T>() == 4 && (STEP == 1 || STEP == 2)) };
        // Bounds-checked: the unaligned loads below read exactly this slice.
        let entries = &table[base..base + LANES * STEP];
        let first = entries.as_ptr().cast::<__m256i>();
        if STEP == 1 {
            _mm256_loadu_si256(first)
        } else {
            let low = _mm256_castsi256_ps(_mm256_loadu_si256(first));
            let high = _mm256_castsi256_ps(_mm256_loadu_si256(first.add(1)));
            // Even entries of each 128-bit half: [e0 e2 e8 e10 | e4 e6 e12 e14] …
            let evens = _mm256_castps_si256(_mm256_shuffle_ps::<0b10_00_10_00>(low, high));
            // … and the 64-bit pairs back in order: [e0 e2 e4 e6 e8 e10 e12 e14].
            _mm256_permute4x64_epi64::<0b11_01_10_00>(evens)
        }
    }

    /// Rectangle sums from four table corners (thesis figure 1.3), modulo 2³² as OpenCV's.
    #[inline(always)]
    unsafe fn rect_sums<const STEP: usize, T: Copy>(
        table: &[T],
        at: usize,
        corners: [usize; 4],
    ) -> __m256i {
        let a = load::<STEP, T>(table, at + corners[0]);
        let b = load::<STEP, T>(table, at + corners[1]);
        let c = load::<STEP, T>(table, at + corners[2]);
        let d = load::<STEP, T>(table, at + corners[3]);
        _mm256_add_epi32(_mm256_sub_epi32(_mm256_sub_epi32(a, b), c), d)
    }

    /// Four `u32` lanes as exact `f64`: biased to `i32`, converted, un-biased.
    #[inline(always)]
    unsafe fn u32_to_f64(values: __m128i) -> __m256d {
        let biased = _mm_xor_si128(values, _mm_set1_epi32(i32::MIN));
        _mm256_add_pd(_mm256_cvtepi32_pd(biased), _mm256_set1_pd(2_147_483_648.0))
    }

    /// OpenCV's `HaarEvaluator::setWindow` for the batch's windows (as
    /// [`super::super::HaarDetector::classify_window`]): the factor
    /// `1 / sqrt(area · Σx² − (Σx)²)` over the window shrunk by one pixel on each side, rounded
    /// to `f32`, and the lanes where it is usable (positive spread and `area · factor < 0.1`).
    #[inline(always)]
    unsafe fn norm_factors<const STEP: usize>(level: &LevelScan, at: usize) -> (__m256, Mask) {
        let (win_w, win_h) = level.window;
        let stride = level.stride;
        let corners = [
            stride + 1,
            stride + win_w - 1,
            stride * (win_h - 1) + 1,
            stride * (win_h - 1) + win_w - 1,
        ];
        let sums = rect_sums::<STEP, i32>(level.sums, at, corners);
        let squares = rect_sums::<STEP, u32>(level.squares, at, corners);
        let area = _mm256_set1_pd(((win_w - 2) * (win_h - 2)) as f64);
        let (low, low_usable) = norm_half(
            area,
            _mm256_castsi256_si128(sums),
            _mm256_castsi256_si128(squares),
        );
        let (high, high_usable) = norm_half(
            area,
            _mm256_extracti128_si256::<1>(sums),
            _mm256_extracti128_si256::<1>(squares),
        );
        (_mm256_set_m128(high, low), low_usable | high_usable << 4)
    }

    /// [`norm_factors`] for four lanes, in `f64`.
    #[inline(always)]
    unsafe fn norm_half(area: __m256d, sums: __m128i, squares: __m128i) -> (__m128, Mask) {
        let sums = _mm256_cvtepi32_pd(sums);
        let spread = _mm256_sub_pd(
            _mm256_mul_pd(area, u32_to_f64(squares)),
            _mm256_mul_pd(sums, sums),
        );
        let factor = _mm256_cvtpd_ps(_mm256_div_pd(_mm256_set1_pd(1.0), _mm256_sqrt_pd(spread)));
        let usable = _mm256_and_pd(
            _mm256_cmp_pd::<_CMP_GT_OQ>(spread, _mm256_setzero_pd()),
            _mm256_cmp_pd::<_CMP_LT_OQ>(
                _mm256_mul_pd(area, _mm256_cvtps_pd(factor)),
                _mm256_set1_pd(0.1),
            ),
        );
        (factor, _mm256_movemask_pd(usable) as Mask)
    }

    /// A feature's normalised value on every lane with OpenCV's `f32` operation order
    /// (`HaarEvaluator::OptFeature::calc`, then the product with the normalisation factor), as
    /// [`super::super::feature_value`] for one window.
    #[inline(always)]
    unsafe fn feature_values<const STEP: usize>(
        feature: &FeatureOffsets,
        sums: &[i32],
        at: usize,
        norm: __m256,
    ) -> __m256 {
        let [w0, w1, w2] = feature.weights;
        let mut value = _mm256_add_ps(
            _mm256_mul_ps(_mm256_set1_ps(w0), rect_value::<STEP>(feature, 0, sums, at)),
            _mm256_mul_ps(_mm256_set1_ps(w1), rect_value::<STEP>(feature, 1, sums, at)),
        );
        if w2 != 0.0 {
            value = _mm256_add_ps(
                value,
                _mm256_mul_ps(_mm256_set1_ps(w2), rect_value::<STEP>(feature, 2, sums, at)),
            );
        }
        _mm256_mul_ps(value, norm)
    }

    /// The sum of a feature's rectangle `k`, as `f32`.
    #[inline(always)]
    unsafe fn rect_value<const STEP: usize>(
        feature: &FeatureOffsets,
        k: usize,
        sums: &[i32],
        at: usize,
    ) -> __m256 {
        let corners = feature.corners[k].map(|offset| offset as usize);
        _mm256_cvtepi32_ps(rect_sums::<STEP, i32>(sums, at, corners))
    }

    /// Adds eight `f32` leaves to the `f64` stage sums of lanes 0–3 and 4–7.
    #[inline(always)]
    unsafe fn add_leaves(sums: &mut [__m256d; 2], leaves: __m256) {
        sums[0] = _mm256_add_pd(sums[0], _mm256_cvtps_pd(_mm256_castps256_ps128(leaves)));
        sums[1] = _mm256_add_pd(sums[1], _mm256_cvtps_pd(_mm256_extractf128_ps::<1>(leaves)));
    }

    /// The lanes `stage` rejects: OpenCV's stage sum (`f32` leaves accumulated in `f64`) below
    /// the stage threshold.
    #[inline(always)]
    unsafe fn stage_rejections<const STEP: usize>(
        weak: BatchedWeak,
        level: &LevelScan,
        stage: &FlatStage,
        at: usize,
        norm: __m256,
    ) -> Mask {
        let range = stage.first..stage.first + stage.count;
        let mut score = [_mm256_setzero_pd(); 2];
        let (offsets, sums) = (level.offsets, level.sums);
        match weak {
            BatchedWeak::Stumps(stumps) => {
                for stump in &stumps[range] {
                    let below = _mm256_cmp_ps::<_CMP_LT_OQ>(
                        feature_values::<STEP>(&offsets[stump.feature], sums, at, norm),
                        _mm256_set1_ps(stump.threshold),
                    );
                    add_leaves(
                        &mut score,
                        _mm256_blendv_ps(
                            _mm256_set1_ps(stump.above),
                            _mm256_set1_ps(stump.below),
                            below,
                        ),
                    );
                }
            }
            BatchedWeak::Pairs(pairs) => {
                for pair in &pairs[range] {
                    let root_below = _mm256_cmp_ps::<_CMP_LT_OQ>(
                        feature_values::<STEP>(&offsets[pair.root_feature], sums, at, norm),
                        _mm256_set1_ps(pair.root_threshold),
                    );
                    let second_below = _mm256_cmp_ps::<_CMP_LT_OQ>(
                        feature_values::<STEP>(&offsets[pair.second_feature], sums, at, norm),
                        _mm256_set1_ps(pair.second_threshold),
                    );
                    let second_leaf = _mm256_blendv_ps(
                        _mm256_set1_ps(pair.second_above),
                        _mm256_set1_ps(pair.second_below),
                        second_below,
                    );
                    // The one-window test `(root < threshold) == second_on_below`.
                    let flip =
                        _mm256_castsi256_ps(_mm256_set1_epi32(-i32::from(!pair.second_on_below)));
                    let via_second = _mm256_xor_ps(root_below, flip);
                    add_leaves(
                        &mut score,
                        _mm256_blendv_ps(_mm256_set1_ps(pair.root_leaf), second_leaf, via_second),
                    );
                }
            }
        }
        let threshold = _mm256_set1_pd(f64::from(stage.threshold));
        let low_rejected = _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_LT_OQ>(score[0], threshold));
        let high_rejected = _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_LT_OQ>(score[1], threshold));
        (low_rejected | high_rejected << 4) as Mask
    }
}
