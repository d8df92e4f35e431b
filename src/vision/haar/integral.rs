//! Integral images (thesis 1.2.1, eq. 1.1) and Lienhart's rotated ("tilted") integral image.
//!
//! Layout follows OpenCV's `cv::integral`: for a `w`×`h` image the tables are `(w+1)`×`(h+1)`,
//! row 0 and column 0 are zero, and entry `(X, Y)` sums the pixels strictly above and left of it,
//! so the sum over a rectangle `(x, y, width, height)` is
//! `I(x, y) − I(x+width, y) − I(x, y+height) + I(x+width, y+height)` (thesis figure 1.3).
//!
//! The squared-sum table is kept modulo 2³², exactly as OpenCV's 32-bit `sqsum` used by the
//! cascade detector: window sums are recovered exactly by wrapping subtraction because a single
//! window's true sum of squares (at most 20·20·255² for the stock cascades) is far below 2³².
//!
//! The tilted table (Lienhart & Maydt 2002, used by cascades with `<tilted>1</tilted>` features)
//! has entry `(X, Y)` = sum of `I(x, y)` over `y < Y` and `|x − X + 1| ≤ Y − 1 − y`: a triangle
//! with its apex at pixel `(X−1, Y−1)` opening upwards, the definition OpenCV documents for
//! `integral(..., tilted)`.

/// Entries after each table's last row, read (and ignored) by the batched scan of
/// [`super::lanes`] when its last batch of a row reaches past the level's width.
pub(crate) const TAIL_PADDING: usize = 16;

/// Length of one table (sums, squares or tilted sums) of `rows` rows of `stride` entries.
pub(crate) fn plane_len(stride: usize, rows: usize) -> usize {
    stride * rows + TAIL_PADDING
}

/// Sum and squared-sum tables of one image, with a caller-chosen row stride so that every
/// pyramid level of a detection pass shares one feature-offset table.
pub(crate) struct IntegralTables {
    /// Plain sums (row-major, `stride` entries per row, `rows` rows, [`TAIL_PADDING`] spare
    /// entries), followed — when tilted features are needed — by the tilted table at offset
    /// `tilted_offset`.
    pub sums: Vec<i32>,
    /// Squared sums modulo 2³², same layout as the plain sums.
    pub squares: Vec<u32>,
    pub stride: usize,
    pub tilted_offset: usize,
}

impl IntegralTables {
    pub fn new() -> Self {
        Self {
            sums: Vec::new(),
            squares: Vec::new(),
            stride: 0,
            tilted_offset: 0,
        }
    }

    /// Fills the tables for the row-major `width`×`height` image `pixels`. `stride` must be at
    /// least `width + 1` and `rows` at least `height + 1`: every pyramid level is stored with the
    /// stride and row count of the largest one, so a feature's offsets are level-independent.
    pub fn compute(
        &mut self,
        pixels: &[u8],
        width: usize,
        height: usize,
        stride: usize,
        rows: usize,
        with_tilted: bool,
    ) {
        debug_assert!(stride > width && rows > height && pixels.len() == width * height);
        let plane = plane_len(stride, rows);
        self.stride = stride;
        self.tilted_offset = plane;
        let sums_len = if with_tilted { 2 * plane } else { plane };
        // Buffers keep their size across the levels of a pyramid; only this level's zero row and
        // column need clearing, since every other entry it can read is written below.
        if self.sums.len() != sums_len || self.squares.len() != plane {
            self.sums.clear();
            self.sums.resize(sums_len, 0);
            self.squares.clear();
            self.squares.resize(plane, 0);
        }
        self.sums[..=width].fill(0);
        self.squares[..=width].fill(0);
        for y in 1..=height {
            self.sums[y * stride] = 0;
            self.squares[y * stride] = 0;
        }

        for y in 0..height {
            let line = &pixels[y * width..(y + 1) * width];
            let (above, below) = self.sums.split_at_mut((y + 1) * stride);
            let previous = &above[y * stride..y * stride + width + 1];
            let current = &mut below[..width + 1];
            let (sq_above, sq_below) = self.squares.split_at_mut((y + 1) * stride);
            let sq_previous = &sq_above[y * stride..y * stride + width + 1];
            let sq_current = &mut sq_below[..width + 1];
            let mut row_sum = 0i32;
            let mut row_squares = 0u32;
            for x in 0..width {
                let v = i32::from(line[x]);
                row_sum = row_sum.wrapping_add(v);
                row_squares = row_squares.wrapping_add((v * v) as u32);
                current[x + 1] = previous[x + 1].wrapping_add(row_sum);
                sq_current[x + 1] = sq_previous[x + 1].wrapping_add(row_squares);
            }
        }
        if with_tilted {
            let tilted = tilted_table(pixels, width, height);
            let wide = width + 1;
            for y in 0..=height {
                let dst = plane + y * stride;
                self.sums[dst..dst + wide].copy_from_slice(&tilted[y * wide..(y + 1) * wide]);
            }
        }
    }
}

/// The tilted integral image as a dense `(width+1)`×`(height+1)` table.
///
/// Computed with Lienhart's recurrence
/// `T(X, Y) = T(X−1, Y−1) + T(X+1, Y−1) − T(X, Y−2) + I(X−1, Y−1) + I(X−1, Y−2)`
/// on a table padded by `height + 1` columns on each side, because a triangle whose apex is near
/// the right or left border still needs the (zero-valued) columns outside the image for the
/// recurrence to hold.
pub(crate) fn tilted_table(pixels: &[u8], width: usize, height: usize) -> Vec<i32> {
    let pad = height + 1;
    let padded_width = width + 1 + 2 * pad;
    let mut table = vec![0i32; padded_width * (height + 1)];
    let pixel = |x: isize, y: isize| -> i32 {
        if x < 0 || y < 0 || x as usize >= width || y as usize >= height {
            0
        } else {
            i32::from(pixels[y as usize * width + x as usize])
        }
    };
    for y in 1..=height {
        for px in 0..padded_width {
            let x = px as isize - pad as isize;
            let up_left = if px >= 1 {
                table[(y - 1) * padded_width + px - 1]
            } else {
                0
            };
            let up_right = if px + 1 < padded_width {
                table[(y - 1) * padded_width + px + 1]
            } else {
                0
            };
            let two_up = if y >= 2 {
                table[(y - 2) * padded_width + px]
            } else {
                0
            };
            let yi = y as isize;
            table[y * padded_width + px] = up_left
                .wrapping_add(up_right)
                .wrapping_sub(two_up)
                .wrapping_add(pixel(x - 1, yi - 1))
                .wrapping_add(pixel(x - 1, yi - 2));
        }
    }
    let wide = width + 1;
    let mut dense = vec![0i32; wide * (height + 1)];
    for y in 0..=height {
        let src = y * padded_width + pad;
        dense[y * wide..(y + 1) * wide].copy_from_slice(&table[src..src + wide]);
    }
    dense
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pseudo_random_image(width: usize, height: usize, seed: u32) -> Vec<u8> {
        let mut state = seed;
        (0..width * height)
            .map(|_| {
                state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                (state >> 24) as u8
            })
            .collect()
    }

    #[test]
    fn rectangle_sums_match_direct_summation() {
        let (w, h) = (13, 9);
        let img = pseudo_random_image(w, h, 7);
        let mut t = IntegralTables::new();
        t.compute(&img, w, h, w + 4, h + 2, false);
        let at = |x: usize, y: usize| t.sums[y * t.stride + x];
        for (rx, ry, rw, rh) in [(0, 0, w, h), (2, 3, 5, 4), (12, 8, 1, 1), (0, 4, 13, 2)] {
            let direct: i32 = (ry..ry + rh)
                .flat_map(|y| (rx..rx + rw).map(move |x| (x, y)))
                .map(|(x, y)| i32::from(img[y * w + x]))
                .sum();
            let from_table = at(rx, ry) - at(rx + rw, ry) - at(rx, ry + rh) + at(rx + rw, ry + rh);
            assert_eq!(from_table, direct);
        }
    }

    #[test]
    fn reused_tables_give_the_same_sums_as_fresh_ones() {
        let big = pseudo_random_image(30, 20, 1);
        let small = pseudo_random_image(17, 11, 2);
        let mut reused = IntegralTables::new();
        reused.compute(&big, 30, 20, 31, 21, true);
        reused.compute(&small, 17, 11, 31, 21, true);
        let mut fresh = IntegralTables::new();
        fresh.compute(&small, 17, 11, 31, 21, true);
        for y in 0..=11 {
            for x in 0..=17 {
                let i = y * 31 + x;
                assert_eq!(reused.sums[i], fresh.sums[i]);
                assert_eq!(reused.squares[i], fresh.squares[i]);
                assert_eq!(
                    reused.sums[reused.tilted_offset + i],
                    fresh.sums[fresh.tilted_offset + i]
                );
            }
        }
    }

    #[test]
    fn squared_sums_wrap_but_window_differences_stay_exact() {
        // 600×600 white pixels: the full-image sum of squares (2.3e10) overflows 32 bits.
        let (w, h) = (600, 600);
        let img = vec![255u8; w * h];
        let mut t = IntegralTables::new();
        t.compute(&img, w, h, w + 1, h + 1, false);
        let at = |x: usize, y: usize| t.squares[y * t.stride + x];
        let window = at(500, 500)
            .wrapping_sub(at(520, 500))
            .wrapping_sub(at(500, 520))
            .wrapping_add(at(520, 520));
        assert_eq!(window, 400 * 255 * 255);
    }

    #[test]
    fn tilted_table_matches_its_definition() {
        let (w, h) = (11, 8);
        let img = pseudo_random_image(w, h, 3);
        let table = tilted_table(&img, w, h);
        for big_y in 0..=h {
            for big_x in 0..=w {
                let mut direct = 0i32;
                for y in 0..big_y {
                    for x in 0..w {
                        let reach = (big_y - 1 - y) as isize;
                        if (x as isize - big_x as isize + 1).abs() <= reach {
                            direct += i32::from(img[y * w + x]);
                        }
                    }
                }
                assert_eq!(
                    table[big_y * (w + 1) + big_x],
                    direct,
                    "at ({big_x}, {big_y})"
                );
            }
        }
    }
}
