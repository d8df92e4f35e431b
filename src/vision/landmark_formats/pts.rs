//! iBUG `.pts` files, one per image, as the 300-W corpus ships them:
//!
//! ```text
//! version: 1
//! n_points:  68
//! {
//! 446.000 91.000
//! …
//! }
//! ```
//!
//! Coordinates are 1-based (Matlab's convention: the top-left pixel's centre is (1, 1)); they
//! are converted to and from the application's 0-based pixels. Missing points cannot be
//! expressed: a set with one is refused on export.

use super::{FormatError, MAX_POINTS};

/// Reads the 0-based points of a `.pts` file; `file` names it in errors.
pub fn parse(text: &str, file: &str) -> Result<Vec<[f64; 2]>, FormatError> {
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty());
    let err = |line: usize, m: String| FormatError::new(file, m).at_line(line);
    let mut n_points = None;
    loop {
        let Some((no, line)) = lines.next() else {
            return Err(FormatError::new(file, "ends before the opening `{`"));
        };
        if line == "{" {
            break;
        }
        let Some((key, value)) = line.split_once(':') else {
            return Err(err(
                no,
                format!("`{line}` is neither `key: value` nor `{{`"),
            ));
        };
        match key.trim() {
            "version" if value.trim() == "1" => {}
            "version" => {
                return Err(err(
                    no,
                    format!("version {} is not supported (1 is)", value.trim()),
                ))
            }
            "n_points" => {
                let n = value
                    .trim()
                    .parse::<usize>()
                    .ok()
                    .filter(|&n| n <= MAX_POINTS)
                    .ok_or_else(|| {
                        err(
                            no,
                            format!(
                                "n_points `{}` is not a count up to {MAX_POINTS}",
                                value.trim()
                            ),
                        )
                    })?;
                n_points = Some(n);
            }
            other => return Err(err(no, format!("unknown header field `{other}`"))),
        }
    }
    let n = n_points.ok_or_else(|| FormatError::new(file, "no `n_points` header"))?;
    let mut points = Vec::with_capacity(n);
    loop {
        let Some((no, line)) = lines.next() else {
            return Err(FormatError::new(file, "ends before the closing `}`"));
        };
        if line == "}" {
            break;
        }
        let mut fields = line.split_whitespace();
        let (Some(x), Some(y), None) = (fields.next(), fields.next(), fields.next()) else {
            return Err(err(no, format!("`{line}` is not two coordinates")).at_point(points.len()));
        };
        let parse = |v: &str| v.parse::<f64>().ok().filter(|v| v.is_finite());
        let (Some(x), Some(y)) = (parse(x), parse(y)) else {
            return Err(
                err(no, format!("`{line}` is not two finite numbers")).at_point(points.len())
            );
        };
        if points.len() == n {
            return Err(err(no, format!("more points than n_points = {n}")));
        }
        points.push([x - 1.0, y - 1.0]);
    }
    if points.len() != n {
        return Err(FormatError::new(
            file,
            format!("{} points; n_points says {n}", points.len()),
        ));
    }
    if let Some((no, line)) = lines.next() {
        return Err(err(no, format!("`{line}` after the closing `}}`")));
    }
    Ok(points)
}

/// Writes 0-based points as a 1-based `.pts` file.
pub fn to_string(points: &[[f64; 2]]) -> String {
    let mut out = format!("version: 1\nn_points:  {}\n{{\n", points.len());
    for p in points {
        out += &format!("{:.3} {:.3}\n", p[0] + 1.0, p[1] + 1.0);
    }
    out += "}\n";
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn one_based_round_trip() {
        let text = "version: 1\nn_points:  2\n{\n1.000 1.000\n446.5 91.25\n}\n";
        let points = parse(text, "a.pts").unwrap();
        assert_eq!(points, vec![[0.0, 0.0], [445.5, 90.25]]);
        assert_eq!(parse(&to_string(&points), "b.pts").unwrap(), points);
    }

    #[test]
    fn malformed_files_name_file_line_and_point() {
        for (text, needle) in [
            (
                "version: 1\nn_points: 3\n{\n1 1\n2 2\n}\n",
                "a.pts: 2 points; n_points says 3",
            ),
            (
                "version: 1\nn_points: 1\n{\n1 1\n2 2\n}\n",
                "a.pts line 5: more points",
            ),
            (
                "version: 1\nn_points: 2\n{\n1 1\nnan 2\n}\n",
                "a.pts line 5, point 1: `nan 2` is not two finite",
            ),
            (
                "version: 1\nn_points: 99999999999\n{\n}\n",
                "line 2: n_points",
            ),
            ("version: 2\n", "version 2"),
            ("version: 1\nn_points: 1\n{\n1 1\n", "closing"),
        ] {
            let e = parse(text, "a.pts").unwrap_err().to_string();
            assert!(e.contains(needle), "{e}");
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]
        #[test]
        fn arbitrary_text_never_panics(text in "(version: 1\n|n_points: [0-9]{1,3}\n|\\{\n|\\}\n|[-0-9.e ]{0,12}\n|[^\n]{0,8}\n){0,12}") {
            let _ = parse(&text, "fuzz.pts");
        }
    }
}
