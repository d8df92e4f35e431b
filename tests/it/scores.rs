//! `airway-booth scores --json FILE`, end to end through the binary.

use std::path::Path;
use std::process::Command;

const EXAMPLE: &str = include_str!("../../src/domain/assessment_example.json");

fn scores(file: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_airway-booth"))
        .args(["scores", "--json"])
        .arg(file)
        .output()
        .unwrap()
}

#[test]
fn prints_all_five_scores_as_json() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("visit.json");
    std::fs::write(&file, EXAMPLE).unwrap();
    let out = scores(&file);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for name in ["wilson", "arne", "naguib_i", "naguib_ii", "el_ganzouri"] {
        assert!(json.get(name).is_some(), "missing {name} in {json}");
    }
    // The library and the binary agree on every score.
    let library = airway_booth::cli::scores::scores_of_file(&file).unwrap();
    assert_eq!(serde_json::to_value(&library).unwrap(), json);
}

#[test]
fn incomplete_assessment_names_what_is_missing() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("partial.json");
    std::fs::write(&file, r#"{ "weight_kg": 80 }"#).unwrap();
    let out = scores(&file);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("mallampati_class"), "{text}");
}

#[test]
fn malformed_and_out_of_range_input_is_refused_with_file_and_field_named() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        (
            "truncated.json",
            &EXAMPLE[..EXAMPLE.len() / 2],
            "truncated.json",
        ),
        ("typo.json", r#"{ "weigth_kg": 80 }"#, "weigth_kg"),
        ("range.json", r#"{ "weight_kg": 0 }"#, "weight_kg"),
        (
            "mallampati.json",
            r#"{ "measurements": { "mallampati_class": 5 } }"#,
            "mallampati",
        ),
        (
            "negative.json",
            r#"{ "measurements": { "thyromental_distance_cm": -3 } }"#,
            "thyromental_distance_cm",
        ),
    ];
    for (name, content, expected) in cases {
        let file = dir.path().join(name);
        std::fs::write(&file, content).unwrap();
        let out = scores(&file);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{name} accepted");
        assert!(
            stderr.contains(name),
            "{name}: error does not name the file: {stderr}"
        );
        assert!(
            stderr.contains(expected),
            "{name}: error does not name {expected}: {stderr}"
        );
    }
    let missing = scores(&dir.path().join("absent.json"));
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("absent.json"));
}
