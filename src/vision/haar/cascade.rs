//! OpenCV Haar cascade files: parsing and validation.
//!
//! Debian's `opencv-data` ships its `haarcascade_*.xml` files (including
//! `haarcascade_frontalface_alt2.xml` and `haarcascade_profileface.xml`) in the format written by
//! `opencv_traincascade`: `<opencv_storage><cascade type_id="opencv-cascade-classifier">` with
//! `<stageType>BOOST</stageType>`, `<featureType>HAAR</featureType>`, the window `<width>` and
//! `<height>`, `<stages>` (each a `<stageThreshold>` and `<weakClassifiers>`, each weak
//! classifier an `<internalNodes>` list of `left right featureIdx threshold` quadruples and its
//! `<leafValues>`), and `<features>` (each up to three weighted `<rects>` "x y w h weight" and an
//! optional `<tilted>` flag). This is the boosted cascade of thesis 1.2.1 (weak classifiers of
//! eq. 1.2 generalised to small trees, stages rejecting early). The pre-2.0 format
//! (`type_id="opencv-haar-classifier"`) is rejected with a clear error; none of the face cascades
//! we load uses it.
//!
//! Values are converted as OpenCV's `CascadeClassifierImpl::Data::read` does: thresholds and
//! leaves to `f32`, and every stage threshold lowered by `1e-5` (`THRESHOLD_EPS`), so that the
//! stage decisions match OpenCV's bit for bit.

use std::path::{Path, PathBuf};

/// Upper bound on a cascade file's size; the stock face cascades are below 2 MB.
const MAX_CASCADE_FILE_BYTES: u64 = 64 * 1024 * 1024;
/// Upper bound on the cascade window side; stock cascades use 20–40 pixels.
const MAX_WINDOW_SIDE: usize = 512;
/// OpenCV's `THRESHOLD_EPS`, subtracted from every stage threshold when a cascade is read.
const STAGE_THRESHOLD_EPS: f32 = 1e-5;

/// Why a cascade file could not be used. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum CascadeError {
    #[error("cannot read Haar cascade {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("Haar cascade {path} is {size} bytes, more than the {max} bytes accepted")]
    TooLarge { path: PathBuf, size: u64, max: u64 },
    #[error("Haar cascade {path} is not well-formed XML: {source}")]
    Xml {
        path: PathBuf,
        source: roxmltree::Error,
    },
    #[error("Haar cascade {path}: missing element <{element}>")]
    Missing { path: PathBuf, element: String },
    #[error("Haar cascade {path}: element <{element}> {problem}")]
    Invalid {
        path: PathBuf,
        element: String,
        problem: String,
    },
    #[error(
        "Haar cascade {path}: {what} is not supported (only OpenCV's BOOST/HAAR cascade format)"
    )]
    Unsupported { path: PathBuf, what: String },
}

/// One weighted rectangle of a Haar-like feature, in window coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WeightedRect {
    pub x: i32,
    pub y: i32,
    pub width: i32,
    pub height: i32,
    pub weight: f32,
}

/// A Haar-like feature (thesis figure 1.2): a weighted sum of up to three rectangle sums, either
/// upright or rotated by 45° (Lienhart's tilted features).
#[derive(Debug, Clone, PartialEq)]
pub struct HaarFeature {
    pub rects: Vec<WeightedRect>,
    pub tilted: bool,
}

/// A decision-tree node: go `left` when the normalised feature value is below `threshold`.
/// Children `> 0` index nodes of the same tree; children `≤ 0` are leaves `-child`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TreeNode {
    pub feature: usize,
    pub threshold: f32,
    pub left: i32,
    pub right: i32,
}

/// A weak classifier: a tree with `nodes.len() + 1` leaves (a stump when it has one node).
#[derive(Debug, Clone, PartialEq)]
pub struct WeakTree {
    pub nodes: Vec<TreeNode>,
    pub leaves: Vec<f32>,
}

/// A boosted stage: windows whose summed leaf values fall below `threshold` are rejected.
#[derive(Debug, Clone, PartialEq)]
pub struct Stage {
    /// Already lowered by OpenCV's `THRESHOLD_EPS`.
    pub threshold: f32,
    pub trees: Vec<WeakTree>,
}

/// A validated Haar cascade: every feature index exists, every rectangle lies inside the window,
/// every tree terminates (children point forward) and has one leaf more than nodes.
#[derive(Debug, Clone, PartialEq)]
pub struct HaarCascade {
    pub window_width: usize,
    pub window_height: usize,
    pub stages: Vec<Stage>,
    pub features: Vec<HaarFeature>,
    /// Where the cascade came from, for messages.
    pub source: PathBuf,
}

impl HaarCascade {
    /// Loads and validates an OpenCV cascade XML file.
    pub fn load(path: &Path) -> Result<Self, CascadeError> {
        let io_error = |source| CascadeError::Io {
            path: path.to_path_buf(),
            source,
        };
        let size = std::fs::metadata(path).map_err(io_error)?.len();
        if size > MAX_CASCADE_FILE_BYTES {
            return Err(CascadeError::TooLarge {
                path: path.to_path_buf(),
                size,
                max: MAX_CASCADE_FILE_BYTES,
            });
        }
        let text = std::fs::read_to_string(path).map_err(io_error)?;
        Self::from_xml(&text, path)
    }

    /// Parses cascade XML text; `source` names it in errors.
    pub fn from_xml(text: &str, source: &Path) -> Result<Self, CascadeError> {
        let parser = Parser { path: source };
        let document = roxmltree::Document::parse(text).map_err(|e| CascadeError::Xml {
            path: source.to_path_buf(),
            source: e,
        })?;
        let storage = document.root_element();
        let root = storage
            .children()
            .find(|n| n.is_element())
            .ok_or_else(|| parser.missing("cascade"))?;
        if root.attribute("type_id") == Some("opencv-haar-classifier") {
            return Err(parser
                .unsupported("the pre-2.0 cascade format (type_id=\"opencv-haar-classifier\")"));
        }
        let stage_type = parser.text(parser.child(root, "stageType", "cascade")?, "stageType")?;
        if stage_type != "BOOST" {
            return Err(parser.unsupported(&format!("stageType {stage_type}")));
        }
        let feature_type =
            parser.text(parser.child(root, "featureType", "cascade")?, "featureType")?;
        if feature_type != "HAAR" {
            return Err(parser.unsupported(&format!("featureType {feature_type}")));
        }
        let window_width: usize =
            parser.number(parser.child(root, "width", "cascade")?, "width")?;
        let window_height: usize =
            parser.number(parser.child(root, "height", "cascade")?, "height")?;
        for (side, name) in [(window_width, "width"), (window_height, "height")] {
            if !(3..=MAX_WINDOW_SIDE).contains(&side) {
                return Err(parser.invalid(
                    name,
                    format!("is {side}; the window side must lie in 3..={MAX_WINDOW_SIDE}"),
                ));
            }
        }
        let feature_params = parser.child(root, "featureParams", "cascade")?;
        if let Some(categories) = feature_params
            .children()
            .find(|n| n.has_tag_name("maxCatCount"))
        {
            let count: i64 = parser.number(categories, "featureParams/maxCatCount")?;
            if count != 0 {
                return Err(parser.unsupported("categorical (LBP-style) splits"));
            }
        }

        let features_node = parser.child(root, "features", "cascade")?;
        let features = items(features_node)
            .enumerate()
            .map(|(i, node)| parser.feature(node, i, window_width, window_height))
            .collect::<Result<Vec<_>, _>>()?;
        if features.is_empty() {
            return Err(parser.invalid("features", "is empty".into()));
        }

        let stages_node = parser.child(root, "stages", "cascade")?;
        let stages = items(stages_node)
            .enumerate()
            .map(|(i, node)| parser.stage(node, i, features.len()))
            .collect::<Result<Vec<_>, _>>()?;
        if stages.is_empty() {
            return Err(parser.invalid("stages", "is empty".into()));
        }
        if let Some(declared) = root.children().find(|n| n.has_tag_name("stageNum")) {
            let declared: usize = parser.number(declared, "stageNum")?;
            if declared != stages.len() {
                return Err(parser.invalid(
                    "stageNum",
                    format!(
                        "declares {declared} stages but <stages> holds {}",
                        stages.len()
                    ),
                ));
            }
        }
        Ok(Self {
            window_width,
            window_height,
            stages,
            features,
            source: source.to_path_buf(),
        })
    }

    /// True when every weak classifier is a single split (OpenCV then evaluates "stumps").
    pub fn is_stump_based(&self) -> bool {
        self.stages
            .iter()
            .flat_map(|s| &s.trees)
            .all(|t| t.nodes.len() == 1)
    }

    pub fn has_tilted_features(&self) -> bool {
        self.features.iter().any(|f| f.tilted)
    }
}

/// The `<_>` children of a sequence element.
fn items<'a, 'input>(
    node: roxmltree::Node<'a, 'input>,
) -> impl Iterator<Item = roxmltree::Node<'a, 'input>> {
    node.children().filter(|n| n.is_element())
}

struct Parser<'p> {
    path: &'p Path,
}

impl Parser<'_> {
    fn missing(&self, element: &str) -> CascadeError {
        CascadeError::Missing {
            path: self.path.to_path_buf(),
            element: element.into(),
        }
    }

    fn invalid(&self, element: &str, problem: String) -> CascadeError {
        CascadeError::Invalid {
            path: self.path.to_path_buf(),
            element: element.into(),
            problem,
        }
    }

    fn unsupported(&self, what: &str) -> CascadeError {
        CascadeError::Unsupported {
            path: self.path.to_path_buf(),
            what: what.into(),
        }
    }

    fn child<'a, 'input>(
        &self,
        node: roxmltree::Node<'a, 'input>,
        name: &str,
        parent: &str,
    ) -> Result<roxmltree::Node<'a, 'input>, CascadeError> {
        node.children()
            .find(|n| n.has_tag_name(name))
            .ok_or_else(|| self.missing(&format!("{parent}/{name}")))
    }

    fn text<'a>(
        &self,
        node: roxmltree::Node<'a, '_>,
        element: &str,
    ) -> Result<&'a str, CascadeError> {
        node.text()
            .map(str::trim)
            .filter(|t| !t.is_empty())
            .ok_or_else(|| self.invalid(element, "has no text".into()))
    }

    fn number<T: std::str::FromStr>(
        &self,
        node: roxmltree::Node<'_, '_>,
        element: &str,
    ) -> Result<T, CascadeError> {
        let text = self.text(node, element)?;
        text.parse()
            .map_err(|_| self.invalid(element, format!("holds {text:?}, which is not a number")))
    }

    fn numbers(
        &self,
        node: roxmltree::Node<'_, '_>,
        element: &str,
    ) -> Result<Vec<f64>, CascadeError> {
        let text = node.text().unwrap_or("");
        text.split_ascii_whitespace()
            .map(|token| {
                token
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| {
                        self.invalid(
                            element,
                            format!("holds {token:?}, which is not a finite number"),
                        )
                    })
            })
            .collect()
    }

    fn feature(
        &self,
        node: roxmltree::Node<'_, '_>,
        index: usize,
        window_width: usize,
        window_height: usize,
    ) -> Result<HaarFeature, CascadeError> {
        let name = format!("features/_[{index}]");
        let rects_node = self.child(node, "rects", &name)?;
        let tilted = match node.children().find(|n| n.has_tag_name("tilted")) {
            Some(flag) => self.number::<i64>(flag, &format!("{name}/tilted"))? != 0,
            None => false,
        };
        let (w, h) = (window_width as i64, window_height as i64);
        let mut rects = Vec::new();
        for (r, rect_node) in items(rects_node).enumerate() {
            let element = format!("{name}/rects/_[{r}]");
            let values = self.numbers(rect_node, &element)?;
            let [x, y, rw, rh, weight] = values[..] else {
                return Err(self.invalid(
                    &element,
                    format!(
                        "holds {} numbers; expected \"x y width height weight\"",
                        values.len()
                    ),
                ));
            };
            if [x, y, rw, rh]
                .iter()
                .any(|v| v.fract() != 0.0 || v.abs() > 1e6)
            {
                return Err(self.invalid(&element, "has non-integer coordinates".into()));
            }
            let (x, y, rw, rh) = (x as i64, y as i64, rw as i64, rh as i64);
            // Upright rectangles must lie inside the window (OpenCV's own input validation);
            // rotated ones must keep all four corners (x, y), (x−h, y+h), (x+w, y+w),
            // (x+w−h, y+w+h) inside it, so that no table lookup leaves the window.
            let inside = if tilted {
                rw >= 0 && rh >= 0 && x - rh >= 0 && y >= 0 && x + rw <= w && y + rw + rh <= h
            } else {
                rw >= 0
                    && rh >= 0
                    && x >= 0
                    && y >= 0
                    && x < w
                    && y < h
                    && x + rw <= w
                    && y + rh <= h
            };
            if !inside {
                return Err(self.invalid(
                    &element,
                    format!("rectangle ({x}, {y}, {rw}, {rh}) leaves the {w}×{h} window"),
                ));
            }
            rects.push(WeightedRect {
                x: x as i32,
                y: y as i32,
                width: rw as i32,
                height: rh as i32,
                weight: weight as f32,
            });
        }
        if rects.is_empty() || rects.len() > 3 {
            return Err(self.invalid(
                &format!("{name}/rects"),
                format!(
                    "holds {} rectangles; a Haar feature has 1 to 3",
                    rects.len()
                ),
            ));
        }
        Ok(HaarFeature { rects, tilted })
    }

    fn stage(
        &self,
        node: roxmltree::Node<'_, '_>,
        index: usize,
        feature_count: usize,
    ) -> Result<Stage, CascadeError> {
        let name = format!("stages/_[{index}]");
        let threshold: f64 = self.number(
            self.child(node, "stageThreshold", &name)?,
            &format!("{name}/stageThreshold"),
        )?;
        if !threshold.is_finite() {
            return Err(self.invalid(&format!("{name}/stageThreshold"), "is not finite".into()));
        }
        let weak_node = self.child(node, "weakClassifiers", &name)?;
        let trees = items(weak_node)
            .enumerate()
            .map(|(t, tree_node)| {
                self.tree(
                    tree_node,
                    &format!("{name}/weakClassifiers/_[{t}]"),
                    feature_count,
                )
            })
            .collect::<Result<Vec<_>, _>>()?;
        if trees.is_empty() {
            return Err(self.invalid(&format!("{name}/weakClassifiers"), "is empty".into()));
        }
        Ok(Stage {
            threshold: threshold as f32 - STAGE_THRESHOLD_EPS,
            trees,
        })
    }

    fn tree(
        &self,
        node: roxmltree::Node<'_, '_>,
        name: &str,
        feature_count: usize,
    ) -> Result<WeakTree, CascadeError> {
        let nodes_element = format!("{name}/internalNodes");
        let leaves_element = format!("{name}/leafValues");
        let raw_nodes = self.numbers(self.child(node, "internalNodes", name)?, &nodes_element)?;
        let leaves: Vec<f32> = self
            .numbers(self.child(node, "leafValues", name)?, &leaves_element)?
            .into_iter()
            .map(|v| v as f32)
            .collect();
        if raw_nodes.is_empty() || raw_nodes.len() % 4 != 0 {
            return Err(self.invalid(
                &nodes_element,
                format!(
                    "holds {} numbers; expected quadruples \"left right feature threshold\"",
                    raw_nodes.len()
                ),
            ));
        }
        let node_count = raw_nodes.len() / 4;
        if leaves.len() != node_count + 1 {
            return Err(self.invalid(
                &leaves_element,
                format!(
                    "holds {} leaves for {node_count} nodes; a binary tree has {}",
                    leaves.len(),
                    node_count + 1
                ),
            ));
        }
        let mut nodes = Vec::with_capacity(node_count);
        for (n, quad) in raw_nodes.chunks_exact(4).enumerate() {
            let integer = |v: f64, what: &str| -> Result<i64, CascadeError> {
                if v.fract() != 0.0 || v.abs() > 1e9 {
                    Err(self.invalid(
                        &nodes_element,
                        format!("node {n}: {what} {v} is not an integer"),
                    ))
                } else {
                    Ok(v as i64)
                }
            };
            let left = integer(quad[0], "left child")?;
            let right = integer(quad[1], "right child")?;
            let feature = integer(quad[2], "feature index")?;
            if feature < 0 || feature as usize >= feature_count {
                return Err(self.invalid(
                    &nodes_element,
                    format!("node {n}: feature index {feature} is outside 0..{feature_count}"),
                ));
            }
            for child in [left, right] {
                // Internal children must point forward (so evaluation terminates); leaves must
                // exist.
                let valid = if child > 0 {
                    (child as usize) > n && (child as usize) < node_count
                } else {
                    ((-child) as usize) < leaves.len()
                };
                if !valid {
                    return Err(self.invalid(
                        &nodes_element,
                        format!("node {n}: child {child} is neither a later node nor a leaf"),
                    ));
                }
            }
            nodes.push(TreeNode {
                feature: feature as usize,
                threshold: quad[3] as f32,
                left: left as i32,
                right: right as i32,
            });
        }
        Ok(WeakTree { nodes, leaves })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TINY: &str = r#"<?xml version="1.0"?>
<opencv_storage>
<cascade type_id="opencv-cascade-classifier"><stageType>BOOST</stageType>
  <featureType>HAAR</featureType>
  <height>4</height>
  <width>4</width>
  <featureParams><maxCatCount>0</maxCatCount></featureParams>
  <stageNum>1</stageNum>
  <stages>
    <_>
      <maxWeakCount>2</maxWeakCount>
      <stageThreshold>0.5</stageThreshold>
      <weakClassifiers>
        <_><internalNodes>0 -1 0 1.5e-01</internalNodes><leafValues>-1. 1.</leafValues></_>
        <_><internalNodes>0 1 1 0.2 -1 -2 0 0.3</internalNodes><leafValues>1. 2. 3.</leafValues></_>
      </weakClassifiers></_>
  </stages>
  <features>
    <_><rects><_>0 0 4 2 -1.</_><_>0 2 4 2 2.</_></rects></_>
    <_><rects><_>2 0 1 1 -1.</_><_>2 1 1 1 1.</_></rects><tilted>1</tilted></_>
  </features>
</cascade>
</opencv_storage>"#;

    fn parse(text: &str) -> Result<HaarCascade, CascadeError> {
        HaarCascade::from_xml(text, Path::new("test.xml"))
    }

    #[test]
    fn parses_stumps_trees_and_tilted_features() {
        let cascade = parse(TINY).expect("valid cascade");
        assert_eq!((cascade.window_width, cascade.window_height), (4, 4));
        assert_eq!(cascade.stages.len(), 1);
        assert_eq!(cascade.stages[0].threshold, 0.5f32 - 1e-5);
        let trees = &cascade.stages[0].trees;
        assert_eq!(
            trees[0].nodes,
            vec![TreeNode {
                feature: 0,
                threshold: 0.15,
                left: 0,
                right: -1
            }]
        );
        assert_eq!(trees[1].nodes[0].right, 1);
        assert_eq!(trees[1].leaves, vec![1.0, 2.0, 3.0]);
        assert!(!cascade.features[0].tilted && cascade.features[1].tilted);
        assert_eq!(
            cascade.features[0].rects[1],
            WeightedRect {
                x: 0,
                y: 2,
                width: 4,
                height: 2,
                weight: 2.0
            }
        );
        assert!(!cascade.is_stump_based());
        assert!(cascade.has_tilted_features());
    }

    fn expect_error(text: &str, needle: &str) {
        let message = parse(text).expect_err("must be rejected").to_string();
        assert!(
            message.contains("test.xml"),
            "error names the file: {message}"
        );
        assert!(
            message.contains(needle),
            "error {message:?} should mention {needle:?}"
        );
    }

    #[test]
    fn malformed_cascades_are_rejected_with_the_element_named() {
        expect_error("<opencv_storage><cascade>", "not well-formed");
        expect_error(&TINY.replace("<width>4</width>", ""), "cascade/width");
        expect_error(
            &TINY.replace("0 -1 0 1.5e-01", "0 -1 7 1.5e-01"),
            "stages/_[0]/weakClassifiers/_[0]/internalNodes",
        );
        expect_error(&TINY.replace("0 -1 0 1.5e-01", "0 -1 0"), "quadruples");
        expect_error(&TINY.replace("1. 2. 3.", "1. 2."), "leafValues");
        expect_error(
            &TINY
                .replace("0 1 1 0.2", "0 0 1 0.2")
                .replace("-1 -2 0 0.3", "-1 1 0 0.3"),
            "child 1",
        );
        expect_error(
            &TINY.replace("0 2 4 2 2.", "0 3 4 2 2."),
            "leaves the 4×4 window",
        );
        expect_error(
            &TINY.replace("2 0 1 1 -1.", "0 0 1 1 -1."),
            "leaves the 4×4 window",
        );
        expect_error(
            &TINY.replace("<stageThreshold>0.5", "<stageThreshold>abc"),
            "stageThreshold",
        );
        expect_error(
            &TINY.replace("<featureType>HAAR", "<featureType>LBP"),
            "featureType LBP",
        );
        expect_error(&TINY.replace("<stageNum>1", "<stageNum>2"), "stageNum");
        expect_error(
            &TINY.replace("-1. 1.</leafValues>", "-1. nan</leafValues>"),
            "finite",
        );
        expect_error(
            &TINY.replace("opencv-cascade-classifier", "opencv-haar-classifier"),
            "pre-2.0",
        );
    }

    #[test]
    fn missing_file_error_names_the_path() {
        let err = HaarCascade::load(Path::new("/nonexistent/cascade.xml")).unwrap_err();
        assert!(err.to_string().contains("/nonexistent/cascade.xml"));
    }

    /// Byte edits of the tiny cascade: (position, new byte, kind) where kind 0 replaces, 1
    /// inserts, 2 deletes and 3 truncates.
    fn mutated_cascade() -> impl proptest::strategy::Strategy<Value = Vec<u8>> {
        use proptest::prelude::*;
        let len = TINY.len();
        proptest::collection::vec((0..len, any::<u8>(), 0u8..4), 1..8).prop_map(|edits| {
            let mut bytes = TINY.as_bytes().to_vec();
            for (position, byte, kind) in edits {
                let at = position.min(bytes.len().saturating_sub(1));
                match kind {
                    0 if !bytes.is_empty() => bytes[at] = byte,
                    1 => bytes.insert(at, byte),
                    2 if !bytes.is_empty() => {
                        bytes.remove(at);
                    }
                    _ => bytes.truncate(at),
                }
            }
            bytes
        })
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(2000))]
        /// Damaged cascade files never panic: they are rejected with the file named, or (when
        /// the damage leaves a valid cascade) the detector built from them runs on an image.
        #[test]
        fn damaged_cascades_are_rejected_or_usable_never_a_panic(bytes in mutated_cascade()) {
            let text = String::from_utf8_lossy(&bytes);
            match HaarCascade::from_xml(&text, Path::new("damaged.xml")) {
                Err(error) => proptest::prop_assert!(error.to_string().contains("damaged.xml")),
                Ok(cascade) => {
                    let params = crate::vision::haar::HaarParams::default();
                    let mirroring = crate::vision::haar::Mirroring::BothSides;
                    if let Ok(detector) = crate::vision::haar::HaarDetector::new(cascade, params, mirroring) {
                        let image = image::GrayImage::from_fn(37, 29, |x, y| image::Luma([((x * 7 + y * 13) % 256) as u8]));
                        use crate::vision::detect::FaceDetector;
                        proptest::prop_assert!(detector.detect(&image).is_ok());
                    }
                }
            }
        }
    }
}
