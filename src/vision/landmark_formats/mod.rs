//! Exchange formats of landmark annotations and training corpora, beside dlib's imglab XML
//! ([`super::imglab`]): iBUG `.pts` ([`pts`], 1-based as 300-W ships them), menpo `.ljson`
//! ([`ljson`], `[y, x]` points, `null` for a missing point) and COCO keypoints JSON ([`coco`],
//! with visibility). Inside the application every point is 0-based in pixels, the centre of the
//! top-left pixel at (0, 0).
//!
//! Each reader checks its own syntax; [`validate`] then checks a whole corpus against the
//! scheme's point count and the image sizes. Every error names the file, and where it applies
//! the image, the point (0-based) and the line.

pub mod coco;
pub mod ljson;
pub mod pts;

use std::collections::HashSet;
use std::fmt;

/// Largest number of points a file may declare (the largest scheme has 99).
pub const MAX_POINTS: usize = 4096;

/// How a point was annotated (COCO's `v`: 2 visible, 1 labelled but not visible, 0 not
/// labelled).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Visibility {
    Visible,
    /// Placed where it lies under hair, a hand or the other side of the face.
    Occluded,
    /// Placed outside the image (e.g. a chin cut off by the frame).
    OutsideImage,
    NotLabelled,
}

/// One point of an annotation; `xy` is `None` exactly when it is not labelled.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AnnotatedPoint {
    pub xy: Option<[f64; 2]>,
    pub visibility: Visibility,
}

impl AnnotatedPoint {
    pub fn visible(x: f64, y: f64) -> Self {
        Self {
            xy: Some([x, y]),
            visibility: Visibility::Visible,
        }
    }

    pub fn missing() -> Self {
        Self {
            xy: None,
            visibility: Visibility::NotLabelled,
        }
    }
}

/// The landmarks of one face in one image.
#[derive(Debug, Clone, PartialEq)]
pub struct Annotation {
    /// The image's file name as the corpus gives it.
    pub image: String,
    pub points: Vec<AnnotatedPoint>,
}

/// A file or corpus that cannot be imported.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct FormatError {
    pub file: String,
    pub line: Option<usize>,
    pub image: Option<String>,
    pub point: Option<usize>,
    pub message: String,
}

impl fmt::Display for FormatError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file)?;
        if let Some(line) = self.line {
            write!(f, " line {line}")?;
        }
        if let Some(image) = &self.image {
            write!(f, ", image {image}")?;
        }
        if let Some(point) = self.point {
            write!(f, ", point {point}")?;
        }
        write!(f, ": {}", self.message)
    }
}

impl FormatError {
    pub fn new(file: &str, message: impl Into<String>) -> Self {
        Self {
            file: file.to_string(),
            line: None,
            image: None,
            point: None,
            message: message.into(),
        }
    }

    pub fn at_line(mut self, line: usize) -> Self {
        self.line = Some(line);
        self
    }

    pub fn in_image(mut self, image: &str) -> Self {
        self.image = Some(image.to_string());
        self
    }

    pub fn at_point(mut self, point: usize) -> Self {
        self.point = Some(point);
        self
    }
}

/// Checks a corpus read from `file`: every annotation has `expected_points` points, finite
/// coordinates, labelled points inside their image (unless flagged outside it) when
/// `image_size` knows the image's size, and no image is annotated twice. Returns every problem
/// found, not only the first.
pub fn validate(
    file: &str,
    annotations: &[Annotation],
    expected_points: usize,
    image_size: &dyn Fn(&str) -> Option<(u32, u32)>,
) -> Result<(), Vec<FormatError>> {
    let mut errors = Vec::new();
    let mut seen = HashSet::new();
    for a in annotations {
        let err = || FormatError::new(file, "").in_image(&a.image);
        if !seen.insert(a.image.as_str()) {
            errors.push(FormatError {
                message: "the image is annotated twice".into(),
                ..err()
            });
        }
        if a.points.len() != expected_points {
            errors.push(FormatError {
                message: format!(
                    "{} points; the scheme has {expected_points}",
                    a.points.len()
                ),
                ..err()
            });
            continue;
        }
        let size = image_size(&a.image);
        for (k, p) in a.points.iter().enumerate() {
            let Some([x, y]) = p.xy else { continue };
            if !(x.is_finite() && y.is_finite()) {
                errors.push(FormatError {
                    message: format!("coordinate ({x}, {y}) is not finite"),
                    ..err().at_point(k)
                });
                continue;
            }
            if let Some((w, h)) = size {
                let inside =
                    x > -0.5 && y > -0.5 && x < f64::from(w) - 0.5 && y < f64::from(h) - 0.5;
                if !inside && p.visibility != Visibility::OutsideImage {
                    errors.push(FormatError {
                        message: format!("({x:.1}, {y:.1}) lies outside the {w}×{h} image"),
                        ..err().at_point(k)
                    });
                }
            }
        }
    }
    if errors.is_empty() {
        Ok(())
    } else {
        Err(errors)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_malformed_case_is_named() {
        let ok = Annotation {
            image: "a.png".into(),
            points: vec![AnnotatedPoint::visible(1.0, 2.0), AnnotatedPoint::missing()],
        };
        let mut nan = ok.clone();
        nan.image = "b.png".into();
        nan.points[0].xy = Some([f64::NAN, 0.0]);
        let mut outside = ok.clone();
        outside.image = "c.png".into();
        outside.points[1] = AnnotatedPoint::visible(15.0, 3.0);
        let mut flagged = outside.clone();
        flagged.image = "d.png".into();
        flagged.points[1].visibility = Visibility::OutsideImage;
        let mut short = ok.clone();
        short.image = "e.png".into();
        short.points.pop();
        let corpus = [ok.clone(), nan, outside, flagged, short, ok];
        let errors = validate("corpus.json", &corpus, 2, &|_| Some((10, 10))).unwrap_err();
        let text: Vec<String> = errors.iter().map(|e| e.to_string()).collect();
        assert_eq!(text.len(), 4, "{text:#?}");
        assert!(
            text[0].starts_with("corpus.json, image b.png, point 0: coordinate (NaN"),
            "{}",
            text[0]
        );
        assert!(text[1].contains("image c.png, point 1") && text[1].contains("outside the 10×10"));
        assert!(text[2].contains("image e.png") && text[2].contains("1 points; the scheme has 2"));
        assert!(text[3].contains("image a.png") && text[3].contains("twice"));
    }
}
