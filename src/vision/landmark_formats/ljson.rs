//! menpo's landmark JSON (`.ljson`). Points are `[y, x]` (menpo's first axis is the image's
//! rows), 0-based, `null` for a point not annotated. Read: version 1 (`groups` of
//! `{"point": [y, x]}`), 2 (`landmarks.points` with `labels` masks) and 3 (named `groups`, the
//! first used); written: version 2 with one label per scheme group.

use serde_json::{json, Value};

use super::{FormatError, MAX_POINTS};

/// Largest `.ljson` file accepted.
pub const MAX_LJSON_BYTES: usize = 64 * 1024 * 1024;

/// Reads the points (`None` where null) of an `.ljson` document.
pub fn parse(text: &str, file: &str) -> Result<Vec<Option<[f64; 2]>>, FormatError> {
    if text.len() > MAX_LJSON_BYTES {
        return Err(FormatError::new(
            file,
            format!("larger than {MAX_LJSON_BYTES} bytes"),
        ));
    }
    let doc: Value = serde_json::from_str(text)
        .map_err(|e| FormatError::new(file, format!("not JSON: {e}")).at_line(e.line()))?;
    let err = |m: String| FormatError::new(file, m);
    let points: Vec<&Value> = match doc.get("version").and_then(Value::as_u64) {
        Some(1) => {
            let groups = doc
                .get("groups")
                .and_then(Value::as_array)
                .ok_or_else(|| err("version 1 without a `groups` list".into()))?;
            let mut points = Vec::new();
            for (g, group) in groups.iter().enumerate() {
                let landmarks = group
                    .get("landmarks")
                    .and_then(Value::as_array)
                    .ok_or_else(|| err(format!("group {g} has no `landmarks` list")))?;
                for l in landmarks {
                    points.push(
                        l.get("point")
                            .ok_or_else(|| err(format!("group {g}: a landmark has no `point`")))?,
                    );
                }
            }
            points
        }
        Some(2) => landmark_points(doc.get("landmarks"), &err)?,
        Some(3) => {
            let groups = doc
                .get("groups")
                .and_then(Value::as_object)
                .ok_or_else(|| err("version 3 without a `groups` object".into()))?;
            let (_, first) = groups
                .iter()
                .next()
                .ok_or_else(|| err("version 3 with no group".into()))?;
            landmark_points(first.get("landmarks"), &err)?
        }
        _ => {
            return Err(err(format!(
                "`version` {} is not 1, 2 or 3",
                doc.get("version").unwrap_or(&Value::Null)
            )))
        }
    };
    if points.len() > MAX_POINTS {
        return Err(err(format!(
            "{} points, more than {MAX_POINTS}",
            points.len()
        )));
    }
    points
        .iter()
        .enumerate()
        .map(|(k, p)| match p.as_array().map(Vec::as_slice) {
            Some([Value::Null, Value::Null]) => Ok(None),
            Some([y, x]) => match (y.as_f64(), x.as_f64()) {
                (Some(y), Some(x)) if x.is_finite() && y.is_finite() => Ok(Some([x, y])),
                _ => Err(err(format!("point {p} is not two numbers or two nulls")).at_point(k)),
            },
            _ => Err(err(format!("point {p} is not a [y, x] pair")).at_point(k)),
        })
        .collect()
}

fn landmark_points<'a>(
    landmarks: Option<&'a Value>,
    err: &dyn Fn(String) -> FormatError,
) -> Result<Vec<&'a Value>, FormatError> {
    Ok(landmarks
        .and_then(|l| l.get("points"))
        .and_then(Value::as_array)
        .ok_or_else(|| err("no `landmarks.points` list".into()))?
        .iter()
        .collect())
}

/// Writes points (0-based, `None` as null) as `.ljson` version 2; `groups` are
/// `(label, point indices)` and `connectivity` the scheme's edges.
pub fn to_string(
    points: &[Option<[f64; 2]>],
    groups: &[(String, Vec<usize>)],
    connectivity: &[(usize, usize)],
) -> String {
    let pts: Vec<Value> = points
        .iter()
        .map(|p| match p {
            Some([x, y]) => json!([y, x]),
            None => json!([null, null]),
        })
        .collect();
    let labels: Vec<Value> = groups
        .iter()
        .map(|(label, mask)| json!({"label": label, "mask": mask}))
        .collect();
    let edges: Vec<Value> = connectivity.iter().map(|(a, b)| json!([a, b])).collect();
    let doc = json!({"version": 2, "labels": labels, "landmarks": {"points": pts, "connectivity": edges}});
    serde_json::to_string_pretty(&doc).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn round_trip_with_missing_points_and_y_first_axis() {
        let points = vec![Some([10.5, 3.0]), None, Some([0.0, 7.25])];
        let text = to_string(&points, &[("all".into(), vec![0, 1, 2])], &[(0, 2)]);
        assert!(
            text.contains("3.0") && text.find("3.0") < text.find("10.5"),
            "[y, x] order: {text}"
        );
        assert_eq!(parse(&text, "a.ljson").unwrap(), points);
    }

    #[test]
    fn versions_1_and_3() {
        let v1 = r#"{"version":1,"groups":[{"label":"chin","landmarks":[{"point":[2,1]},{"point":[null,null]}]}]}"#;
        assert_eq!(parse(v1, "v1.ljson").unwrap(), vec![Some([1.0, 2.0]), None]);
        let v3 = r#"{"version":3,"groups":{"face":{"landmarks":{"points":[[5,4]]}}}}"#;
        assert_eq!(parse(v3, "v3.ljson").unwrap(), vec![Some([4.0, 5.0])]);
    }

    #[test]
    fn malformed_documents_are_named() {
        for (text, needle) in [
            ("{", "a.ljson line 1: not JSON"),
            (r#"{"version":9}"#, "not 1, 2 or 3"),
            (
                r#"{"version":2,"landmarks":{"points":[[1,2],[3]]}}"#,
                "point 1",
            ),
            (
                r#"{"version":2,"landmarks":{"points":[[1,null]]}}"#,
                "point 0",
            ),
            (r#"{"version":2}"#, "landmarks.points"),
        ] {
            let e = parse(text, "a.ljson").unwrap_err().to_string();
            assert!(e.contains(needle), "{e}");
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]
        #[test]
        fn mutated_documents_never_panic(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..5)) {
            let mut bytes = to_string(&[Some([1.0, 2.0]), None], &[("a".into(), vec![0, 1])], &[(0, 1)]).into_bytes();
            for (pos, value) in edits {
                let len = bytes.len();
                bytes[pos % len] = value;
            }
            let _ = parse(&String::from_utf8_lossy(&bytes), "fuzz.ljson");
        }
    }
}
