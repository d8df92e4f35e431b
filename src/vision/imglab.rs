//! dlib's imglab XML data sets (`dlib/data_io/image_dataset_metadata.cpp`), the training and
//! test files of dlib's `train_shape_predictor` and of `airway-booth landmarks train/test`.
//!
//! ```xml
//! <dataset><name>…</name><comment>…</comment><images>
//!   <image file='faces/a.png'>
//!     <box top='76' left='116' width='90' height='91' ignore='1'>
//!       <label>face</label>
//!       <part name='00' x='115' y='104'/> …
//!     </box>
//!   </image>
//! </images></dataset>
//! ```
//!
//! As dlib reads it: a box is `left, top, width, height` in pixels (dlib's rectangle runs to
//! `left + width − 1`), part coordinates are integers, and a shape's parts are the union of all
//! part names of the data set in sorted (byte) order; a name missing from a box is a part not
//! annotated there. Boxes flagged `ignore` are not training objects. Relative image paths are
//! relative to the XML file's folder. dlib writes the file as ISO-8859-1; a file that is not
//! UTF-8 is read as Latin-1.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use super::detect::DlibRect;

/// Largest XML file accepted.
pub const MAX_XML_BYTES: u64 = 256 * 1024 * 1024;
/// Largest coordinate magnitude accepted in a file (dlib stores `long`s; beyond this a value is
/// a corruption, not a pixel).
const MAX_COORDINATE: f64 = 1e7;

/// A data set: images with boxes, each box with named parts.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Dataset {
    pub name: String,
    pub comment: String,
    pub images: Vec<ImageEntry>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ImageEntry {
    /// As written in the file (relative to the XML's folder unless absolute).
    pub file: String,
    pub boxes: Vec<BoxEntry>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct BoxEntry {
    pub rect: DlibRect,
    pub ignore: bool,
    pub label: Option<String>,
    /// Part name → pixel position.
    pub parts: BTreeMap<String, [f64; 2]>,
}

/// A data set file that cannot be used, naming the file, the line and the element at fault.
#[derive(Debug, thiserror::Error)]
pub enum ImglabError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is {size} bytes, more than the {max} accepted")]
    TooLarge { path: PathBuf, size: u64, max: u64 },
    #[error("{file}: not well-formed XML: {message}")]
    Xml { file: String, message: String },
    #[error("{file}: the root element is <{found}>, not <dataset>")]
    NotADataset { file: String, found: String },
    #[error("{file} line {line}: {message}")]
    Invalid {
        file: String,
        line: u32,
        message: String,
    },
}

impl Dataset {
    /// Reads and validates a data set file.
    pub fn read(path: &Path) -> Result<Dataset, ImglabError> {
        let io = |source| ImglabError::Io {
            path: path.to_path_buf(),
            source,
        };
        let size = std::fs::metadata(path).map_err(io)?.len();
        if size > MAX_XML_BYTES {
            return Err(ImglabError::TooLarge {
                path: path.to_path_buf(),
                size,
                max: MAX_XML_BYTES,
            });
        }
        let bytes = std::fs::read(path).map_err(io)?;
        let text = match String::from_utf8(bytes) {
            Ok(text) => text,
            Err(e) => e.into_bytes().iter().map(|&b| char::from(b)).collect(),
        };
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses a data set; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Dataset, ImglabError> {
        let doc = roxmltree::Document::parse_with_options(
            text,
            roxmltree::ParsingOptions {
                allow_dtd: true,
                ..roxmltree::ParsingOptions::default()
            },
        )
        .map_err(|e| ImglabError::Xml {
            file: file.to_string(),
            message: e.to_string(),
        })?;
        let root = doc.root_element();
        if root.tag_name().name() != "dataset" {
            return Err(ImglabError::NotADataset {
                file: file.to_string(),
                found: root.tag_name().name().to_string(),
            });
        }
        let invalid =
            |node: roxmltree::Node, message: String| invalid_at(&doc, file, node, message);
        let mut dataset = Dataset::default();
        for child in root.children().filter(|n| n.is_element()) {
            match child.tag_name().name() {
                "name" => dataset.name = child.text().unwrap_or_default().to_string(),
                "comment" => dataset.comment = child.text().unwrap_or_default().to_string(),
                "images" => {
                    for image in child.children().filter(|n| n.is_element()) {
                        if image.tag_name().name() != "image" {
                            continue;
                        }
                        let file_attr = image.attribute("file").ok_or_else(|| {
                            invalid(image, "<image> has no `file` attribute".into())
                        })?;
                        let mut entry = ImageEntry {
                            file: file_attr.to_string(),
                            boxes: Vec::new(),
                        };
                        for b in image.children().filter(|n| n.is_element()) {
                            if b.tag_name().name() != "box" {
                                continue;
                            }
                            entry.boxes.push(parse_box(&doc, file, b, file_attr)?);
                        }
                        dataset.images.push(entry);
                    }
                }
                _ => {}
            }
        }
        Ok(dataset)
    }

    /// The data set as imglab XML. Part coordinates are written as dlib reads them: integers
    /// (rounded half up).
    pub fn to_xml(&self) -> String {
        let mut out = String::from(
            "<?xml version='1.0' encoding='UTF-8'?>\n\
             <?xml-stylesheet type='text/xsl' href='image_metadata_stylesheet.xsl'?>\n<dataset>\n",
        );
        out += &format!("<name>{}</name>\n", escape(&self.name));
        out += &format!("<comment>{}</comment>\n<images>\n", escape(&self.comment));
        for image in &self.images {
            out += &format!("  <image file='{}'>\n", escape(&image.file));
            for b in &image.boxes {
                let r = b.rect;
                out += &format!(
                    "    <box top='{}' left='{}' width='{}' height='{}'{}>\n",
                    r.top,
                    r.left,
                    r.right - r.left + 1,
                    r.bottom - r.top + 1,
                    if b.ignore { " ignore='1'" } else { "" }
                );
                if let Some(label) = &b.label {
                    out += &format!("      <label>{}</label>\n", escape(label));
                }
                for (name, [x, y]) in &b.parts {
                    out += &format!(
                        "      <part name='{}' x='{}' y='{}'/>\n",
                        escape(name),
                        (x + 0.5).floor() as i64,
                        (y + 0.5).floor() as i64
                    );
                }
                out += "    </box>\n";
            }
            out += "  </image>\n";
        }
        out += "</images>\n</dataset>\n";
        out
    }

    /// Writes the data set as imglab XML.
    pub fn write(&self, path: &Path) -> Result<(), ImglabError> {
        std::fs::write(path, self.to_xml()).map_err(|source| ImglabError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// The parts of a shape: every part name of the non-ignored boxes, sorted as dlib does.
    pub fn part_names(&self) -> Vec<String> {
        let names: BTreeSet<&String> = self
            .images
            .iter()
            .flat_map(|i| &i.boxes)
            .filter(|b| !b.ignore)
            .flat_map(|b| b.parts.keys())
            .collect();
        names.into_iter().cloned().collect()
    }

    /// Names `n` parts `00`, `01`, … (zero-padded so that dlib's sorted order is part order).
    pub fn numbered_part_names(n: usize) -> Vec<String> {
        let width = n.saturating_sub(1).to_string().len().max(2);
        (0..n).map(|i| format!("{i:0width$}")).collect()
    }

    /// Where an image entry's file lies, relative to the XML file's folder `base`.
    pub fn image_path(base: &Path, entry: &ImageEntry) -> PathBuf {
        let file = Path::new(&entry.file);
        if file.is_absolute() {
            file.to_path_buf()
        } else {
            base.join(file)
        }
    }
}

impl BoxEntry {
    /// The box's parts in the order of `names`, `None` where the box lacks one.
    pub fn shape(&self, names: &[String]) -> Vec<Option<[f64; 2]>> {
        names.iter().map(|n| self.parts.get(n).copied()).collect()
    }
}

fn invalid_at(
    doc: &roxmltree::Document,
    file: &str,
    node: roxmltree::Node,
    message: String,
) -> ImglabError {
    ImglabError::Invalid {
        file: file.to_string(),
        line: doc.text_pos_at(node.range().start).row,
        message,
    }
}

fn parse_box(
    doc: &roxmltree::Document,
    file: &str,
    b: roxmltree::Node,
    image_file: &str,
) -> Result<BoxEntry, ImglabError> {
    let invalid = |node: roxmltree::Node, message: String| invalid_at(doc, file, node, message);
    let int_attr = |node: roxmltree::Node, name: &str| -> Result<i64, ImglabError> {
        let value = node.attribute(name).ok_or_else(|| {
            invalid(
                node,
                format!(
                    "image {image_file}: <{}> has no `{name}` attribute",
                    node.tag_name().name()
                ),
            )
        })?;
        value
            .trim()
            .parse::<i64>()
            .ok()
            .filter(|v| (v.unsigned_abs() as f64) < MAX_COORDINATE)
            .ok_or_else(|| {
                invalid(
                    node,
                    format!(
                        "image {image_file}: `{name}='{value}'` is not an integer pixel coordinate"
                    ),
                )
            })
    };
    let (top, left) = (int_attr(b, "top")?, int_attr(b, "left")?);
    let (width, height) = (int_attr(b, "width")?, int_attr(b, "height")?);
    if width < 0 || height < 0 {
        return Err(invalid(
            b,
            format!("image {image_file}: box {width}×{height} has a negative size"),
        ));
    }
    let ignore = matches!(b.attribute("ignore").map(str::trim), Some("1" | "true"));
    let mut entry = BoxEntry {
        rect: DlibRect {
            left,
            top,
            right: left + width - 1,
            bottom: top + height - 1,
        },
        ignore,
        label: None,
        parts: BTreeMap::new(),
    };
    for child in b.children().filter(|n| n.is_element()) {
        match child.tag_name().name() {
            "label" => entry.label = Some(child.text().unwrap_or_default().to_string()),
            "part" => {
                let name = child.attribute("name").ok_or_else(|| {
                    invalid(
                        child,
                        format!("image {image_file}: <part> has no `name` attribute"),
                    )
                })?;
                let coordinate = |axis: &str| -> Result<f64, ImglabError> {
                    let value = child.attribute(axis).ok_or_else(|| {
                        invalid(
                            child,
                            format!("image {image_file}, part {name}: no `{axis}` attribute"),
                        )
                    })?;
                    value
                        .trim()
                        .parse::<f64>()
                        .ok()
                        .filter(|v| v.is_finite() && v.abs() < MAX_COORDINATE)
                        .ok_or_else(|| {
                            invalid(
                                child,
                                format!("image {image_file}, part {name}: `{axis}='{value}'` is not a finite pixel coordinate"),
                            )
                        })
                };
                let xy = [coordinate("x")?, coordinate("y")?];
                if entry.parts.insert(name.to_string(), xy).is_some() {
                    return Err(invalid(
                        child,
                        format!("image {image_file}: part {name} appears twice in one box"),
                    ));
                }
            }
            _ => {}
        }
    }
    Ok(entry)
}

fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out += "&amp;",
            '<' => out += "&lt;",
            '>' => out += "&gt;",
            '\'' => out += "&apos;",
            '"' => out += "&quot;",
            c => out.push(c),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sample() -> Dataset {
        let mut parts = BTreeMap::new();
        parts.insert("00".to_string(), [115.0, 104.0]);
        parts.insert("01".to_string(), [-3.0, 7.0]);
        Dataset {
            name: "faces & <more>".into(),
            comment: "it's".into(),
            images: vec![
                ImageEntry {
                    file: "dir/a b.png".into(),
                    boxes: vec![
                        BoxEntry {
                            rect: DlibRect {
                                left: 116,
                                top: 76,
                                right: 205,
                                bottom: 166,
                            },
                            ignore: false,
                            label: Some("face".into()),
                            parts,
                        },
                        BoxEntry {
                            rect: DlibRect {
                                left: 0,
                                top: 0,
                                right: 9,
                                bottom: 19,
                            },
                            ignore: true,
                            label: None,
                            parts: BTreeMap::new(),
                        },
                    ],
                },
                ImageEntry {
                    file: "/abs/c.jpg".into(),
                    boxes: vec![],
                },
            ],
        }
    }

    #[test]
    fn round_trip() {
        let d = sample();
        assert_eq!(Dataset::parse(&d.to_xml(), "x.xml").unwrap(), d);
    }

    /// dlib's own example file layout (`examples/faces/training_with_face_landmarks.xml`),
    /// typed here by hand: box geometry converts to dlib's inclusive rectangle.
    #[test]
    fn reads_dlib_layout() {
        let xml = "<?xml version='1.0' encoding='ISO-8859-1'?>\n\
            <?xml-stylesheet type='text/xsl' href='image_metadata_stylesheet.xsl'?>\n\
            <dataset><name>Training faces</name><images>\n\
            <image file='2008_002470.jpg'>\n\
              <box top='78' left='74' width='138' height='142'>\n\
                <part name='01' x='80' y='161'/><part name='00' x='83' y='132'/>\n\
              </box>\n\
            </image></images></dataset>";
        let d = Dataset::parse(xml, "t.xml").unwrap();
        let b = &d.images[0].boxes[0];
        assert_eq!(
            b.rect,
            DlibRect {
                left: 74,
                top: 78,
                right: 211,
                bottom: 219
            }
        );
        assert_eq!(d.part_names(), vec!["00", "01"]);
        assert_eq!(
            b.shape(&d.part_names()),
            vec![Some([83.0, 132.0]), Some([80.0, 161.0])]
        );
    }

    #[test]
    fn numbered_names_sort_in_part_order() {
        let names = Dataset::numbered_part_names(120);
        let mut sorted = names.clone();
        sorted.sort();
        assert_eq!(names, sorted);
        assert_eq!(names[7], "007");
        assert_eq!(Dataset::numbered_part_names(68)[67], "67");
    }

    #[test]
    fn malformed_files_name_the_line_and_field() {
        let cases = [
            ("<dataset><images><image file='a.png'><box top='1' left='2' width='x' height='3'/></image></images></dataset>", "width='x'"),
            ("<dataset>\n<images>\n<image file='a.png'><box top='1' left='2' width='3' height='3'><part name='00' x='NaN' y='1'/></box></image></images></dataset>", "line 3"),
            ("<dataset><images><image><box/></image></images></dataset>", "no `file`"),
            ("<dataset><images><image file='a.png'><box top='1' left='2' width='3' height='3'><part name='00' x='1' y='1'/><part name='00' x='1' y='2'/></box></image></images></dataset>", "twice"),
            ("<dataset><images><image file='a.png'><box top='1' left='2' width='-3' height='3'/></image></images></dataset>", "negative"),
            ("<dataset><images><image file='a.png'>", "not well-formed"),
            ("<cascade/>", "not <dataset>"),
        ];
        for (xml, needle) in cases {
            let err = Dataset::parse(xml, "bad.xml").unwrap_err().to_string();
            assert!(err.contains("bad.xml") && err.contains(needle), "{err}");
        }
    }

    #[test]
    fn latin1_files_are_read() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("l.xml");
        let mut bytes = b"<dataset><name>caf".to_vec();
        bytes.push(0xE9);
        bytes.extend_from_slice(b"</name></dataset>");
        std::fs::write(&path, bytes).unwrap();
        assert_eq!(Dataset::read(&path).unwrap().name, "café");
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

        /// Corrupted files give an error or a data set, never a panic.
        #[test]
        fn mutated_xml_never_panics(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6)) {
            let mut bytes = sample().to_xml().into_bytes();
            for (pos, value) in edits {
                let len = bytes.len();
                bytes[pos % len] = value;
            }
            let text: String = bytes.iter().map(|&b| char::from(b)).collect();
            let _ = Dataset::parse(&text, "fuzz.xml");
        }
    }
}
