//! Neighbour grouping of raw cascade hits, as OpenCV's `groupRectangles` (eps = 0.2).
//!
//! A true face fires the cascade at many neighbouring positions and scales; isolated hits are
//! usually false positives (thesis 1.2.1 leaves this post-processing to the implementation). The
//! hits are partitioned into equivalence classes of the "similar rectangles" relation (every
//! edge within `eps · (mean of the smaller width and height)`), each class is averaged, classes
//! with no more than `min_neighbors` members are dropped, and so are averaged boxes lying inside
//! a larger, better-supported one.

use super::PixelRect;

/// OpenCV's `SimilarRects` predicate.
fn similar(a: &PixelRect, b: &PixelRect, eps: f64) -> bool {
    let delta = eps * f64::from(a.width.min(b.width) + a.height.min(b.height)) * 0.5;
    f64::from((a.x - b.x).abs()) <= delta
        && f64::from((a.y - b.y).abs()) <= delta
        && f64::from((a.x + a.width - b.x - b.width).abs()) <= delta
        && f64::from((a.y + a.height - b.y - b.height).abs()) <= delta
}

/// Equivalence classes of `similar` (its transitive closure), labelled in order of first
/// appearance, with union by rank and path compression as `cv::partition`.
fn partition(rects: &[PixelRect], eps: f64) -> (Vec<usize>, usize) {
    let n = rects.len();
    let mut parent: Vec<Option<usize>> = vec![None; n];
    let mut rank = vec![0u32; n];
    let find = |parent: &[Option<usize>], mut node: usize| {
        while let Some(p) = parent[node] {
            node = p;
        }
        node
    };
    for i in 0..n {
        let mut root = find(&parent, i);
        for j in 0..n {
            if i == j || !similar(&rects[i], &rects[j], eps) {
                continue;
            }
            let root2 = find(&parent, j);
            if root2 != root {
                if rank[root] > rank[root2] {
                    parent[root2] = Some(root);
                } else {
                    parent[root] = Some(root2);
                    if rank[root] == rank[root2] {
                        rank[root2] += 1;
                    }
                    root = root2;
                }
                for start in [j, i] {
                    let mut k = start;
                    while let Some(p) = parent[k] {
                        parent[k] = Some(root);
                        k = p;
                    }
                }
            }
        }
    }
    let mut class_of_root: Vec<Option<usize>> = vec![None; n];
    let mut classes = 0;
    let labels = (0..n)
        .map(|i| {
            let root = find(&parent, i);
            *class_of_root[root].get_or_insert_with(|| {
                classes += 1;
                classes - 1
            })
        })
        .collect();
    (labels, classes)
}

/// Groups raw hits; returns the surviving averaged rectangles with their neighbour counts.
/// `min_neighbors == 0` returns every hit with count 1, as OpenCV does.
pub(crate) fn group_rectangles(
    rects: &[PixelRect],
    min_neighbors: u32,
    eps: f64,
) -> Vec<(PixelRect, u32)> {
    if min_neighbors == 0 || rects.is_empty() {
        return rects.iter().map(|r| (*r, 1)).collect();
    }
    let threshold = min_neighbors as i64;
    let (labels, classes) = partition(rects, eps);
    let mut sums = vec![(0i64, 0i64, 0i64, 0i64); classes];
    let mut counts = vec![0i64; classes];
    for (rect, &class) in rects.iter().zip(&labels) {
        let s = &mut sums[class];
        s.0 += i64::from(rect.x);
        s.1 += i64::from(rect.y);
        s.2 += i64::from(rect.width);
        s.3 += i64::from(rect.height);
        counts[class] += 1;
    }
    // OpenCV averages in single precision: saturate_cast<int>(sum * (1.f / n)), rounding half
    // to even.
    let averaged: Vec<PixelRect> = sums
        .iter()
        .zip(&counts)
        .map(|(s, &n)| {
            let inv = 1.0f32 / n as f32;
            let avg = |v: i64| (v as f32 * inv).round_ties_even() as i32;
            PixelRect {
                x: avg(s.0),
                y: avg(s.1),
                width: avg(s.2),
                height: avg(s.3),
            }
        })
        .collect();

    let mut result = Vec::new();
    for i in 0..classes {
        let (r1, n1) = (averaged[i], counts[i]);
        if n1 <= threshold {
            continue;
        }
        let swallowed = (0..classes).any(|j| {
            let n2 = counts[j];
            if j == i || n2 <= threshold {
                return false;
            }
            let r2 = averaged[j];
            let dx = (f64::from(r2.width) * eps).round_ties_even() as i32;
            let dy = (f64::from(r2.height) * eps).round_ties_even() as i32;
            r1.x >= r2.x - dx
                && r1.y >= r2.y - dy
                && r1.x + r1.width <= r2.x + r2.width + dx
                && r1.y + r1.height <= r2.y + r2.height + dy
                && (n2 > n1.max(3) || n1 < 3)
        });
        if !swallowed {
            result.push((r1, n1 as u32));
        }
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rect(x: i32, y: i32, side: i32) -> PixelRect {
        PixelRect {
            x,
            y,
            width: side,
            height: side,
        }
    }

    #[test]
    fn clusters_are_averaged_and_weak_clusters_dropped() {
        let hits = [
            rect(100, 100, 50),
            rect(102, 101, 50),
            rect(98, 99, 52),
            rect(400, 10, 30),
        ];
        let grouped = group_rectangles(&hits, 2, 0.2);
        // 300/3 = 100, 300/3 = 100, 152/3 = 50.67 → 51.
        assert_eq!(
            grouped,
            vec![(
                PixelRect {
                    x: 100,
                    y: 100,
                    width: 51,
                    height: 51
                },
                3
            )]
        );
        assert!(group_rectangles(&hits, 3, 0.2).is_empty());
    }

    #[test]
    fn similarity_is_transitive_through_chains() {
        // Each hit is similar to the next (shift 9 ≤ 0.2·50 = 10) but not the first to the last.
        let hits = [rect(0, 0, 50), rect(9, 0, 50), rect(18, 0, 50)];
        assert!(!similar(&hits[0], &hits[2], 0.2));
        let (labels, classes) = partition(&hits, 0.2);
        assert_eq!((labels, classes), (vec![0, 0, 0], 1));
    }

    #[test]
    fn small_box_inside_better_supported_big_box_is_removed() {
        let mut hits = vec![rect(200, 200, 20); 2];
        hits.extend(std::iter::repeat_n(rect(190, 190, 60), 5));
        let grouped = group_rectangles(&hits, 1, 0.2);
        assert_eq!(grouped, vec![(rect(190, 190, 60), 5)]);
    }

    #[test]
    fn zero_min_neighbors_keeps_raw_hits() {
        let hits = [rect(0, 0, 20), rect(1, 0, 20)];
        assert_eq!(
            group_rectangles(&hits, 0, 0.2),
            vec![(hits[0], 1), (hits[1], 1)]
        );
    }
}
