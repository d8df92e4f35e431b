//! Scan comparison against its peer: trimesh's distances from every vertex of a mesh to the
//! surface of another (tests/data/scan_compare: the meshes, trimesh's output and the scripts
//! that made them), and the `scan compare` command on those files.

use std::path::PathBuf;

use airway_booth::recon::compare::{DistanceStats, Surface};
use airway_booth::recon::mesh_io::read_mesh;

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/scan_compare")
        .join(name)
}

/// (distance, trimesh signed distance) per vertex of a.ply.
fn trimesh_reference() -> Vec<(f64, f64)> {
    let text = std::fs::read_to_string(data("trimesh_a_to_b.csv")).unwrap();
    text.lines()
        .skip(1)
        .map(|line| {
            let fields: Vec<f64> = line.split(',').map(|f| f.parse().unwrap()).collect();
            (fields[1], fields[2])
        })
        .collect()
}

#[test]
fn per_vertex_distances_match_trimesh_within_a_nanometre() {
    let a = read_mesh(&data("a.ply")).unwrap();
    let b = read_mesh(&data("b.ply")).unwrap();
    let reference = trimesh_reference();
    assert_eq!(reference.len(), a.positions.len());
    let ours = Surface::new(&b).unwrap().signed_distances(&a);
    let mut inside = 0;
    for (vertex, (d, (unsigned, trimesh_signed))) in ours.iter().zip(&reference).enumerate() {
        assert!(
            (d.abs() - unsigned).abs() < 1e-6,
            "vertex {vertex}: {d} vs {unsigned}"
        );
        // B is closed: trimesh's inside-positive sign is the opposite of ours.
        if unsigned.abs() > 1e-6 {
            assert_eq!(d.signum(), -trimesh_signed.signum(), "vertex {vertex}");
            inside += usize::from(*d < 0.0);
        }
    }
    assert!(
        inside > 100 && inside < a.positions.len() - 100,
        "both sides are exercised: {inside}"
    );
    let stats = DistanceStats::of(&ours);
    let peer_max = reference.iter().map(|r| r.0).fold(0.0, f64::max);
    assert!((stats.max - peer_max).abs() < 1e-6);
}

#[test]
fn scan_compare_prints_the_statistics_as_json() {
    let dir = tempfile::tempdir().unwrap();
    let colored = dir.path().join("colored.ply");
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_airway-booth"))
        .args(["scan", "compare"])
        .arg(data("a.ply"))
        .arg(data("b.ply"))
        .args(["--align", "none", "--json", "--output"])
        .arg(&colored)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    let reference = trimesh_reference();
    let peer_max = reference.iter().map(|r| r.0).fold(0.0, f64::max);
    let peer_rms =
        (reference.iter().map(|r| r.0 * r.0).sum::<f64>() / reference.len() as f64).sqrt();
    let stats = &report["distances_mm"];
    assert!((stats["max"].as_f64().unwrap() - peer_max).abs() < 1e-6);
    assert!((stats["rms"].as_f64().unwrap() - peer_rms).abs() < 1e-6);
    assert_eq!(stats["count"].as_u64().unwrap() as usize, reference.len());
    let mesh = read_mesh(&colored).unwrap();
    assert_eq!(mesh.positions.len(), reference.len());
    assert!(mesh.colors.is_some());
    let error = std::process::Command::new(env!("CARGO_BIN_EXE_airway-booth"))
        .args(["scan", "compare"])
        .arg(data("a.ply"))
        .arg(dir.path().join("missing.ply"))
        .output()
        .unwrap();
    assert!(!error.status.success());
    assert!(String::from_utf8_lossy(&error.stderr).contains("missing.ply"));
}
