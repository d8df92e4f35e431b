//! COCO keypoints JSON: `images` (`id`, `file_name`, `width`, `height`), `categories` (the
//! keypoint names and the 1-based `skeleton`) and `annotations` (`image_id`, `category_id`,
//! `keypoints` as `x, y, v` triples, `bbox`). Keypoints are 0-based pixel positions; `v` is 0
//! (not labelled, written as 0, 0), 1 (labelled, not visible) or 2 (visible). A labelled but
//! invisible point outside its image is read as [`Visibility::OutsideImage`], which is also how
//! that flag is written (COCO has no code of its own for it).

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

use super::{AnnotatedPoint, Annotation, FormatError, Visibility, MAX_POINTS};

/// Largest COCO file accepted.
pub const MAX_COCO_BYTES: usize = 512 * 1024 * 1024;

#[derive(Debug, Serialize, Deserialize)]
struct CocoFile {
    images: Vec<CocoImage>,
    annotations: Vec<CocoAnnotation>,
    categories: Vec<CocoCategory>,
}

#[derive(Debug, Serialize, Deserialize)]
struct CocoImage {
    id: u64,
    file_name: String,
    width: u32,
    height: u32,
}

#[derive(Debug, Serialize, Deserialize)]
struct CocoAnnotation {
    id: u64,
    image_id: u64,
    category_id: u64,
    keypoints: Vec<f64>,
    #[serde(default)]
    num_keypoints: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    bbox: Option<[f64; 4]>,
    #[serde(default)]
    iscrowd: u8,
}

#[derive(Debug, Serialize, Deserialize)]
struct CocoCategory {
    id: u64,
    name: String,
    keypoints: Vec<String>,
    #[serde(default)]
    skeleton: Vec<[usize; 2]>,
}

/// A COCO keypoints corpus of one category.
#[derive(Debug, Clone, PartialEq)]
pub struct CocoCorpus {
    pub category: String,
    pub keypoint_names: Vec<String>,
    /// 0-based edges.
    pub skeleton: Vec<(usize, usize)>,
    pub faces: Vec<CocoFace>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct CocoFace {
    pub annotation: Annotation,
    pub width: u32,
    pub height: u32,
    /// `[x, y, width, height]`.
    pub bbox: Option<[f64; 4]>,
}

/// Reads a COCO keypoints file of one keypoint category.
pub fn parse(text: &str, file: &str) -> Result<CocoCorpus, FormatError> {
    if text.len() > MAX_COCO_BYTES {
        return Err(FormatError::new(
            file,
            format!("larger than {MAX_COCO_BYTES} bytes"),
        ));
    }
    let doc: CocoFile = serde_json::from_str(text).map_err(|e| {
        FormatError::new(file, format!("not COCO keypoints JSON: {e}")).at_line(e.line())
    })?;
    let err = |m: String| FormatError::new(file, m);
    let [category] = doc.categories.as_slice() else {
        return Err(err(format!(
            "{} categories; one keypoint category is supported",
            doc.categories.len()
        )));
    };
    let k = category.keypoints.len();
    if k == 0 || k > MAX_POINTS {
        return Err(err(format!("category {} has {k} keypoints", category.name)));
    }
    let skeleton = category
        .skeleton
        .iter()
        .map(|&[a, b]| {
            (a >= 1 && b >= 1 && a <= k && b <= k)
                .then(|| (a - 1, b - 1))
                .ok_or_else(|| {
                    err(format!(
                        "skeleton edge [{a}, {b}] is not two of the 1-based keypoints 1..={k}"
                    ))
                })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let images: HashMap<u64, &CocoImage> = doc.images.iter().map(|i| (i.id, i)).collect();
    if images.len() != doc.images.len() {
        return Err(err("two images share an id".into()));
    }
    let mut faces = Vec::with_capacity(doc.annotations.len());
    for a in &doc.annotations {
        let image = images.get(&a.image_id).ok_or_else(|| {
            err(format!(
                "annotation {} refers to image id {}, which is not listed",
                a.id, a.image_id
            ))
        })?;
        let name = image.file_name.as_str();
        if a.category_id != category.id {
            return Err(err(format!(
                "annotation {}: category {} is not {}",
                a.id, a.category_id, category.id
            ))
            .in_image(name));
        }
        if a.keypoints.len() != 3 * k {
            return Err(err(format!(
                "annotation {}: {} keypoint values; {k} points need {}",
                a.id,
                a.keypoints.len(),
                3 * k
            ))
            .in_image(name));
        }
        let mut points = Vec::with_capacity(k);
        for (p, t) in a.keypoints.chunks_exact(3).enumerate() {
            let (x, y, v) = (t[0], t[1], t[2]);
            let point = match v {
                v if v == 0.0 => AnnotatedPoint::missing(),
                v if v == 1.0 || v == 2.0 => {
                    if !(x.is_finite() && y.is_finite()) {
                        return Err(err(format!(
                            "annotation {}: coordinate ({x}, {y}) is not finite",
                            a.id
                        ))
                        .in_image(name)
                        .at_point(p));
                    }
                    let inside = x > -0.5
                        && y > -0.5
                        && x < f64::from(image.width) - 0.5
                        && y < f64::from(image.height) - 0.5;
                    let visibility = match (v == 2.0, inside) {
                        (true, _) => Visibility::Visible,
                        (false, true) => Visibility::Occluded,
                        (false, false) => Visibility::OutsideImage,
                    };
                    AnnotatedPoint {
                        xy: Some([x, y]),
                        visibility,
                    }
                }
                v => {
                    return Err(err(format!(
                        "annotation {}: visibility {v} is not 0, 1 or 2",
                        a.id
                    ))
                    .in_image(name)
                    .at_point(p))
                }
            };
            points.push(point);
        }
        faces.push(CocoFace {
            annotation: Annotation {
                image: name.to_string(),
                points,
            },
            width: image.width,
            height: image.height,
            bbox: a.bbox,
        });
    }
    Ok(CocoCorpus {
        category: category.name.clone(),
        keypoint_names: category.keypoints.clone(),
        skeleton,
        faces,
    })
}

/// Writes a corpus as COCO keypoints JSON (ids from 1, in order).
pub fn to_string(corpus: &CocoCorpus) -> String {
    let mut images = Vec::new();
    let mut ids: HashMap<&str, u64> = HashMap::new();
    for f in &corpus.faces {
        let next = ids.len() as u64 + 1;
        ids.entry(f.annotation.image.as_str()).or_insert_with(|| {
            images.push(CocoImage {
                id: next,
                file_name: f.annotation.image.clone(),
                width: f.width,
                height: f.height,
            });
            next
        });
    }
    let annotations = corpus
        .faces
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let mut keypoints = Vec::with_capacity(3 * f.annotation.points.len());
            let mut labelled = 0;
            for p in &f.annotation.points {
                let (xy, v) = match (p.xy, p.visibility) {
                    (Some(xy), Visibility::Visible) => (xy, 2.0),
                    (Some(xy), Visibility::Occluded | Visibility::OutsideImage) => (xy, 1.0),
                    _ => ([0.0, 0.0], 0.0),
                };
                labelled += u64::from(v > 0.0);
                keypoints.extend_from_slice(&[xy[0], xy[1], v]);
            }
            CocoAnnotation {
                id: i as u64 + 1,
                image_id: ids[f.annotation.image.as_str()],
                category_id: 1,
                keypoints,
                num_keypoints: Some(labelled),
                bbox: f.bbox,
                iscrowd: 0,
            }
        })
        .collect();
    let doc = CocoFile {
        images,
        annotations,
        categories: vec![CocoCategory {
            id: 1,
            name: corpus.category.clone(),
            keypoints: corpus.keypoint_names.clone(),
            skeleton: corpus
                .skeleton
                .iter()
                .map(|&(a, b)| [a + 1, b + 1])
                .collect(),
        }],
    };
    serde_json::to_string_pretty(&doc).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn corpus() -> CocoCorpus {
        CocoCorpus {
            category: "face".into(),
            keypoint_names: vec!["a".into(), "b".into(), "c".into()],
            skeleton: vec![(0, 1), (1, 2)],
            faces: vec![
                CocoFace {
                    annotation: Annotation {
                        image: "img1.png".into(),
                        points: vec![
                            AnnotatedPoint::visible(3.0, 4.5),
                            AnnotatedPoint {
                                xy: Some([5.0, 6.0]),
                                visibility: Visibility::Occluded,
                            },
                            AnnotatedPoint {
                                xy: Some([12.0, 1.0]),
                                visibility: Visibility::OutsideImage,
                            },
                        ],
                    },
                    width: 10,
                    height: 8,
                    bbox: Some([1.0, 1.0, 6.0, 6.0]),
                },
                CocoFace {
                    annotation: Annotation {
                        image: "img2.png".into(),
                        points: vec![
                            AnnotatedPoint::missing(),
                            AnnotatedPoint::visible(1.0, 1.0),
                            AnnotatedPoint::visible(2.0, 2.0),
                        ],
                    },
                    width: 10,
                    height: 8,
                    bbox: None,
                },
            ],
        }
    }

    #[test]
    fn round_trip_keeps_visibility() {
        let c = corpus();
        let text = to_string(&c);
        let raw: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(
            raw["categories"][0]["skeleton"],
            serde_json::json!([[1, 2], [2, 3]])
        );
        assert_eq!(
            raw["annotations"][0]["keypoints"][8],
            serde_json::json!(1.0)
        );
        assert_eq!(parse(&text, "c.json").unwrap(), c);
    }

    #[test]
    fn malformed_files_are_named() {
        let text = to_string(&corpus());
        for (from, to, needle) in [
            ("\"image_id\": 2", "\"image_id\": 9", "refers to image id 9"),
            (
                "4.5,",
                "4.5, 7.0,",
                "image img1.png: annotation 1: 10 keypoint values",
            ),
            (
                "6.0,\n        1.0",
                "6.0,\n        3.0",
                "image img1.png, point 1: annotation 1: visibility 3",
            ),
            ("\"images\"", "\"imgs\"", "not COCO keypoints JSON"),
        ] {
            assert!(text.contains(from), "{from}");
            let e = parse(&text.replacen(from, to, 1), "c.json")
                .unwrap_err()
                .to_string();
            assert!(e.contains("c.json") && e.contains(needle), "{e}");
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]
        #[test]
        fn mutated_files_never_panic(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..5)) {
            let mut bytes = to_string(&corpus()).into_bytes();
            for (pos, value) in edits {
                let len = bytes.len();
                bytes[pos % len] = value;
            }
            let _ = parse(&String::from_utf8_lossy(&bytes), "fuzz.json");
        }
    }
}
