//! Cutting the head out of a depth map before fusion (issue 14): the readings within a depth
//! band behind the nearest part of the scene (the face, which the booth's protocol puts closest
//! to the sensor), then the largest 4-connected region of that band, where neighbours are
//! connected unless their depths jump. The wall behind the patient falls outside the band; a
//! hand or a chair back beside the head at the same depth is a separate region.

use super::depth_image::DepthImage;

/// Parameters of the cut.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadCut {
    /// Readings farther than this behind the front of the scene are dropped, millimetres.
    pub band_mm: f32,
    /// Neighbouring readings further apart than this are not connected, millimetres.
    pub max_step_mm: f32,
    /// Fraction of the nearest readings taken as outliers when finding the front (so that a
    /// speck of noise does not set the band).
    pub front_quantile: f32,
}

impl Default for HeadCut {
    /// A 250 mm band: a head is about 190 mm deep (the synthetic head's 190 mm plus the nose),
    /// and the booth's wall is metres away.
    fn default() -> Self {
        HeadCut {
            band_mm: 250.0,
            max_step_mm: 20.0,
            front_quantile: 0.01,
        }
    }
}

/// What the cut kept.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HeadCutStats {
    pub front_mm: f32,
    pub kept: usize,
    pub dropped: usize,
}

/// Returns the depth map with everything but the head set to 0.
pub fn cut_head(depth: &DepthImage, params: &HeadCut) -> (DepthImage, HeadCutStats) {
    let mut valid: Vec<f32> = depth.mm.iter().copied().filter(|&d| d > 0.0).collect();
    let mut out = DepthImage::empty(depth.width, depth.height);
    if valid.is_empty() {
        return (out, HeadCutStats::default());
    }
    let k = ((valid.len() as f32 * params.front_quantile) as usize).min(valid.len() - 1);
    let (_, front, _) = valid.select_nth_unstable_by(k, f32::total_cmp);
    let front = *front;
    let far = front + params.band_mm;
    let in_band = |d: f32| d > 0.0 && d <= far;
    // Label the 4-connected regions of the band with a flood fill.
    let (w, h) = (depth.width, depth.height);
    let mut label = vec![u32::MAX; w * h];
    let mut sizes: Vec<usize> = Vec::new();
    let mut stack = Vec::new();
    for start in 0..w * h {
        if label[start] != u32::MAX || !in_band(depth.mm[start]) {
            continue;
        }
        let id = sizes.len() as u32;
        let mut size = 0;
        label[start] = id;
        stack.push(start);
        while let Some(i) = stack.pop() {
            size += 1;
            let (x, y) = (i % w, i / w);
            let d = depth.mm[i];
            let neighbours = [
                (x > 0).then(|| i - 1),
                (x + 1 < w).then(|| i + 1),
                (y > 0).then(|| i - w),
                (y + 1 < h).then(|| i + w),
            ];
            for n in neighbours.into_iter().flatten() {
                let dn = depth.mm[n];
                if label[n] == u32::MAX && in_band(dn) && (dn - d).abs() <= params.max_step_mm {
                    label[n] = id;
                    stack.push(n);
                }
            }
        }
        sizes.push(size);
    }
    let Some(largest) = (0..sizes.len()).max_by_key(|&i| sizes[i]) else {
        return (out, HeadCutStats::default());
    };
    let mut kept = 0;
    for i in 0..w * h {
        if label[i] == largest as u32 {
            out.mm[i] = depth.mm[i];
            kept += 1;
        }
    }
    (
        out,
        HeadCutStats {
            front_mm: front,
            kept,
            dropped: valid.len() - kept,
        },
    )
}
