//! Bit-exact bilinear down-scaling, reproducing OpenCV's `INTER_LINEAR_EXACT`.
//!
//! OpenCV's `CascadeClassifier::detectMultiScale` builds its image pyramid with
//! `cv::resize(..., INTER_LINEAR_EXACT)` and scans the 20×20 cascade window over every level.
//! Matching OpenCV's boxes (issue 4: IoU ≥ 0.9 for every face OpenCV finds) therefore needs the
//! same pyramid pixels, so this module replicates that resize's fixed-point arithmetic:
//! per-axis source offsets from `scale·(d + 0.5) − 0.5` computed in double precision, linear
//! weights rounded to 8 fractional bits, a horizontal pass kept at 8 fractional bits and a
//! vertical pass rounded from 16 fractional bits; destination pixels whose source position falls
//! outside the image replicate the edge pixel.

/// Linear interpolation taps for one destination coordinate along one axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Tap {
    /// Copy source index (an edge pixel: the position lies before the first or after the last
    /// source sample).
    Edge(usize),
    /// Blend `index` and `index + 1` with weights `256 − w1` and `w1` (8 fractional bits).
    Blend { index: usize, w1: u32 },
}

/// Taps for every destination coordinate of an axis resized from `src_len` to `dst_len`.
fn axis_taps(src_len: usize, dst_len: usize) -> Vec<Tap> {
    // OpenCV derives the inverse scale from the sizes (`dsize / ssize`) and interpolationLinear
    // inverts it again in (soft) double precision; IEEE f64 gives the same correctly rounded
    // results.
    let inv_scale = dst_len as f64 / src_len as f64;
    let scale = 1.0 / inv_scale;
    (0..dst_len)
        .map(|d| {
            let position = scale * (d as f64 + 0.5) - 0.5;
            let floor = position.floor();
            if floor >= 0.0 && src_len > 1 {
                let index = floor as usize;
                if index < src_len - 1 {
                    let w1 = ((position - floor) * 256.0).round_ties_even() as u32;
                    Tap::Blend { index, w1 }
                } else {
                    Tap::Edge(src_len - 1)
                }
            } else {
                Tap::Edge(0)
            }
        })
        .collect()
}

/// Resizes the row-major 8-bit image `src` (`src_width`×`src_height`) into `dst`
/// (`dst_width`×`dst_height`, row-major, overwritten). `row_buffers` is scratch space.
///
/// All sizes must be non-zero and `src.len() == src_width * src_height`; the caller (the pyramid
/// builder in [`super`]) guarantees it.
pub(crate) fn resize_linear_exact(
    src: &[u8],
    src_width: usize,
    src_height: usize,
    dst: &mut Vec<u8>,
    dst_width: usize,
    dst_height: usize,
    row_buffers: &mut [Vec<u32>; 2],
) {
    dst.clear();
    if src_width == dst_width && src_height == dst_height {
        dst.extend_from_slice(src);
        return;
    }
    dst.resize(dst_width * dst_height, 0);
    let x_taps = axis_taps(src_width, dst_width);
    let y_taps = axis_taps(src_height, dst_height);

    let horizontal = |row: usize, out: &mut Vec<u32>| {
        let line = &src[row * src_width..(row + 1) * src_width];
        out.clear();
        out.extend(x_taps.iter().map(|tap| match *tap {
            Tap::Edge(i) => u32::from(line[i]) << 8,
            Tap::Blend { index, w1 } => {
                u32::from(line[index]) * (256 - w1) + u32::from(line[index + 1]) * w1
            }
        }));
    };

    // Cache the two most recent horizontally resized source rows, as OpenCV's ring buffer does.
    let mut cached_rows: [Option<usize>; 2] = [None, None];
    for (dy, tap) in y_taps.iter().enumerate() {
        let out_row = &mut dst[dy * dst_width..(dy + 1) * dst_width];
        match *tap {
            Tap::Edge(row) => {
                if cached_rows[0] != Some(row) {
                    horizontal(row, &mut row_buffers[0]);
                    cached_rows[0] = Some(row);
                }
                for (o, h) in out_row.iter_mut().zip(row_buffers[0].iter()) {
                    *o = ((h + 128) >> 8) as u8;
                }
            }
            Tap::Blend { index, w1 } => {
                if cached_rows[0] != Some(index) {
                    if cached_rows[1] == Some(index) {
                        row_buffers.swap(0, 1);
                        cached_rows.swap(0, 1);
                    } else {
                        horizontal(index, &mut row_buffers[0]);
                        cached_rows[0] = Some(index);
                    }
                }
                if cached_rows[1] != Some(index + 1) {
                    horizontal(index + 1, &mut row_buffers[1]);
                    cached_rows[1] = Some(index + 1);
                }
                let w0 = 256 - w1;
                for ((o, h0), h1) in out_row
                    .iter_mut()
                    .zip(row_buffers[0].iter())
                    .zip(row_buffers[1].iter())
                {
                    *o = ((h0 * w0 + h1 * w1 + (1 << 15)) >> 16).min(255) as u8;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn resize(src: &[u8], sw: usize, sh: usize, dw: usize, dh: usize) -> Vec<u8> {
        let mut dst = Vec::new();
        let mut buffers = [Vec::new(), Vec::new()];
        resize_linear_exact(src, sw, sh, &mut dst, dw, dh, &mut buffers);
        dst
    }

    #[test]
    fn halving_averages_two_by_two_blocks_with_rounding() {
        // At exactly half size every tap is a 50/50 blend, i.e. OpenCV's fast INTER_AREA:
        // (a + b + c + d + 2) / 4.
        let src = [0u8, 1, 10, 20, 2, 3, 30, 41];
        assert_eq!(resize(&src, 4, 2, 2, 1), vec![2, 25]);
    }

    #[test]
    fn constant_images_stay_constant_at_any_scale() {
        let src = vec![77u8; 37 * 23];
        for (dw, dh) in [(20, 20), (33, 21), (36, 22), (5, 3)] {
            assert!(resize(&src, 37, 23, dw, dh).iter().all(|&v| v == 77));
        }
    }

    #[test]
    fn same_size_is_a_copy_and_a_horizontal_ramp_stays_monotonic() {
        let src: Vec<u8> = (0..200).map(|i| (i % 20 * 12) as u8).collect();
        assert_eq!(resize(&src, 20, 10, 20, 10), src);
        let ramp: Vec<u8> = (0..64).map(|i| (i * 4) as u8).collect();
        let small = resize(&ramp, 64, 1, 29, 1);
        assert!(small.windows(2).all(|w| w[0] <= w[1]));
        assert_eq!(
            small[0],
            ramp[0] + 2,
            "first tap sits between source pixels 0 and 1"
        );
    }

    #[test]
    fn taps_replicate_edges_outside_the_source() {
        let taps = axis_taps(10, 7);
        assert_eq!(taps[0], Tap::Blend { index: 0, w1: 55 });
        // Upscaling puts the first destination centre before the first source centre.
        assert_eq!(axis_taps(4, 8)[0], Tap::Edge(0));
        assert_eq!(*axis_taps(4, 8).last().unwrap(), Tap::Edge(3));
    }
}
