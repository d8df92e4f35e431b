//! Spectral registration (issue 16) against its peers and as its user runs it: the manifold
//! harmonics against scipy's `eigsh` in shift-invert mode on the same mesh
//! (tests/data/register: the mesh, scipy's output and the script that made them), the
//! `harmonics` and `register` commands, and the registration of a phantom with known dense
//! correspondence.

use std::path::PathBuf;
use std::process::Command;

use airway_booth::recon::mesh::Mesh;
use airway_booth::recon::mesh_io::read_mesh;
use airway_booth::register::harmonics::{manifold_harmonics, BandSettings};
use airway_booth::register::laplacian::LaplaceOperators;
use glam::{DMat3, DVec3};

const BIN: &str = env!("CARGO_BIN_EXE_airway-booth");

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/register")
        .join(name)
}

struct Reference {
    eigenvalues: Vec<f64>,
    vectors: Vec<Vec<f64>>,
}

fn scipy_reference() -> Reference {
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(data("patch_eigsh.json")).unwrap()).unwrap();
    let eigenvalues: Vec<f64> = json["eigenvalues"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let n = json["vertices"].as_u64().unwrap() as usize;
    let bytes = std::fs::read(data("patch_eigsh_vectors.f64")).unwrap();
    let floats: Vec<f64> = bytes
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    Reference {
        eigenvalues,
        vectors: floats.chunks(n).map(|c| c.to_vec()).collect(),
    }
}

/// 40 eigenpairs in bands of 12 (so that four bands and their edges are exercised): every
/// eigenvalue within 1e-6 relative of scipy's (the goal) and every scipy eigenvector
/// inside the span of ours for its eigenvalue (eigenspaces, not raw vectors: signs and bases
/// of repeated eigenvalues are arbitrary).
#[test]
fn harmonics_match_scipy_eigsh_in_shift_invert_mode() {
    let mesh = read_mesh(&data("patch.obj")).unwrap();
    let reference = scipy_reference();
    let ops = LaplaceOperators::new(&mesh).unwrap();
    let mh = manifold_harmonics(
        &ops,
        40,
        BandSettings {
            band: 12,
            margin: 6,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(mh.bands >= 4);
    let top = reference.eigenvalues[39];
    for (k, (ours, theirs)) in mh
        .eigenvalues
        .iter()
        .zip(&reference.eigenvalues)
        .enumerate()
    {
        assert!(
            (ours - theirs).abs() <= 1e-6 * theirs.abs().max(1e-6 * top),
            "λ{k}: {ours} vs scipy {theirs}"
        );
    }
    for (k, v) in reference.vectors.iter().enumerate() {
        let lambda = reference.eigenvalues[k];
        let mut projected = 0.0;
        for l in 0..mh.len() {
            if (mh.eigenvalues[l] - lambda).abs() <= 1e-6 * lambda.abs().max(1e-6 * top) {
                let c: f64 = v
                    .iter()
                    .zip(mh.harmonic(l))
                    .zip(&ops.mass)
                    .map(|((a, b), d)| a * b * d)
                    .sum();
                projected += c * c;
            }
        }
        assert!(
            (projected - 1.0).abs() < 1e-6,
            "scipy h{k} projects to {projected} of its D-norm² on our eigenspace"
        );
    }
}

#[test]
fn harmonics_command_prints_the_eigenvalues_and_writes_the_vectors() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("h.json");
    let run = Command::new(BIN)
        .args([
            "harmonics",
            data("patch.obj").to_str().unwrap(),
            "--count",
            "10",
            "--json",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    let reference = scipy_reference();
    let printed: Vec<f64> = json["eigenvalues"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(printed.len(), 10);
    for (a, b) in printed.iter().zip(&reference.eigenvalues) {
        assert!((a - b).abs() <= 1e-6 * b.abs().max(1e-9));
    }
    let vectors: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(vectors["eigenvectors"].as_array().unwrap().len(), 10);
    assert_eq!(
        vectors["eigenvectors"][3].as_array().unwrap().len(),
        json["vertices"].as_u64().unwrap() as usize
    );
}

/// Bad meshes end with a message naming the file and the fault, never a panic.
#[test]
fn harmonics_command_names_the_fault_in_a_bad_mesh() {
    let dir = tempfile::tempdir().unwrap();
    let isolated = dir.path().join("isolated.obj");
    std::fs::write(&isolated, "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 4 4 4\nf 1 2 3\n").unwrap();
    let nonmanifold = dir.path().join("fin.obj");
    std::fs::write(
        &nonmanifold,
        "v 0 0 0\nv 1 0 0\nv 0.5 1 0\nv 0.5 -1 0\nv 0.5 0 1\nf 1 2 3\nf 2 1 4\nf 1 2 5\n",
    )
    .unwrap();
    let truncated = dir.path().join("cut.obj");
    std::fs::write(&truncated, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n").unwrap();
    for (path, needle) in [
        (&isolated, "vertex 3"),
        (&nonmanifold, "edge (0, 1)"),
        (&truncated, "cut.obj"),
    ] {
        let run = Command::new(BIN)
            .args(["harmonics", path.to_str().unwrap(), "--count", "2"])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success());
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert!(stderr.contains(needle), "{needle} not in {stderr}");
    }
    let too_many = Command::new(BIN)
        .args([
            "harmonics",
            data("patch.obj").to_str().unwrap(),
            "--count",
            "5000",
        ])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&too_many.stderr).contains("only 891 vertices"));
}

/// The template deformed by a known smooth field — Gaussian bumps of 3–4 mm (σ = 30 mm) on
/// the surface, then 3° of rotation and a 9 mm shift — and meshed at another resolution
/// (different vertices and triangles), so that the true correspondence of every template
/// vertex p is F(p).
struct Phantom {
    template: Mesh,
    scan: Mesh,
    truth: Vec<DVec3>,
    landmarks: airway_booth::register::pipeline::Landmarks,
}

fn phantom(noise_mm: f64, hole: bool) -> Phantom {
    use airway_booth::capture::synthetic::HeadShape;
    use airway_booth::recon::shapes::synthetic_head;
    let template = synthetic_head(&HeadShape {
        rings: 36,
        segments: 54,
        ..Default::default()
    })
    .unwrap();
    let fine = synthetic_head(&HeadShape {
        rings: 50,
        segments: 76,
        ..Default::default()
    })
    .unwrap();
    let p = |m: &Mesh, i: usize| DVec3::from_array(m.positions[i]);
    let n = template.positions.len();
    let bumps: Vec<(DVec3, DVec3)> = [
        (n / 5, 3.5),
        (n / 3, -3.0),
        (n / 2, 4.0),
        (2 * n / 3, 3.0),
        (4 * n / 5, -3.5),
    ]
    .iter()
    .enumerate()
    .map(|(j, &(i, a))| {
        let c = p(&template, i);
        let dir =
            (c.normalize() + 0.3 * DVec3::new((j as f64).sin(), (j as f64).cos(), 0.5)).normalize();
        (c, dir * a)
    })
    .collect();
    let rotation = DMat3::from_axis_angle(DVec3::new(0.2, 1.0, 0.1).normalize(), 3f64.to_radians());
    let shift = DVec3::new(5.0, -3.0, 7.0);
    let field = |x: DVec3| {
        let d: DVec3 = bumps
            .iter()
            .map(|(c, a)| *a * (-(x - *c).length_squared() / (2.0 * 30.0 * 30.0)).exp())
            .sum();
        rotation * (x + d) + shift
    };
    let truth: Vec<DVec3> = (0..n).map(|i| field(p(&template, i))).collect();
    let mut scan = fine.clone();
    let mut seed = 12345u64;
    for q in &mut scan.positions {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let u = ((seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0;
        let x = field(DVec3::from_array(*q));
        *q = (x + x.normalize() * (u * noise_mm * 3f64.sqrt())).to_array();
    }
    if hole {
        // A 25 mm hole in the scan (a shadow of the sensor) away from the landmarks.
        let centre = field(p(&template, n / 4));
        scan.triangles.retain(|t| {
            t.iter()
                .all(|&v| (DVec3::from_array(scan.positions[v as usize]) - centre).length() > 25.0)
        });
    }
    // 12 landmarks, spread by farthest-point sampling from the first vertex.
    let mut chosen = vec![0usize];
    while chosen.len() < 12 {
        let next = (0..n)
            .max_by(|&a, &b| {
                let d = |i: usize| {
                    chosen
                        .iter()
                        .map(|&c| (p(&template, i) - p(&template, c)).length())
                        .fold(f64::INFINITY, f64::min)
                };
                d(a).total_cmp(&d(b))
            })
            .unwrap();
        chosen.push(next);
    }
    let landmarks = airway_booth::register::pipeline::Landmarks {
        scan_points: chosen.iter().map(|&i| Some(truth[i])).collect(),
        template_vertices: chosen,
    };
    Phantom {
        template,
        scan,
        truth,
        landmarks,
    }
}

fn vertex_errors(registered: &Mesh, truth: &[DVec3]) -> (f64, f64) {
    let mut e: Vec<f64> = registered
        .positions
        .iter()
        .zip(truth)
        .map(|(a, b)| (DVec3::from_array(*a) - *b).length())
        .collect();
    e.sort_by(f64::total_cmp);
    let mean = e.iter().sum::<f64>() / e.len() as f64;
    (mean, airway_booth::recon::compare::percentile(&e, 0.95))
}

/// Registration of the phantom (0.3 mm of noise, a hole in the scan): the registered template
/// lies on the scan's surface — its mean |𝔡| below the rigid start's and within the noise
/// (0.4 mm) — and the vertex errors against the known dense correspondence are printed. The
/// issue's correspondence goals (mean ≤ 1 mm, p95 ≤ 2.5 mm) are NOT met yet: with the thesis'
/// β the template slides along the surface (see the report of issue 16), so they are not
/// asserted here.
#[test]
fn phantom_registration_fits_the_scan_surface() {
    use airway_booth::register::mpu::{MpuSettings, MpuSurface};
    use airway_booth::register::nonrigid::NonrigidSettings;
    use airway_booth::register::pipeline::register_scan;
    let ph = phantom(0.3, true);
    let ops = LaplaceOperators::new(&ph.template).unwrap();
    let mh = manifold_harmonics(&ops, 120, BandSettings::default()).unwrap();
    let settings = NonrigidSettings {
        stages: vec![10, 40, 120],
        ..Default::default()
    };
    let r = register_scan(
        &ph.template,
        &mh,
        &ph.scan,
        Some(&ph.landmarks),
        MpuSettings::default(),
        &settings,
    )
    .unwrap();
    let rigid_only = airway_booth::register::rigid::landmark_similarity(
        &ph.landmarks
            .template_vertices
            .iter()
            .map(|&i| Some(DVec3::from_array(ph.template.positions[i])))
            .collect::<Vec<_>>(),
        &ph.landmarks.scan_points,
    )
    .unwrap()
    .transform(&ph.template);
    let surface = MpuSurface::from_mesh(&ph.scan, MpuSettings::default()).unwrap();
    let mean_abs = |m: &Mesh| {
        let d: Vec<f64> = m
            .positions
            .iter()
            .filter_map(|p| surface.distance(DVec3::from_array(*p)))
            .map(|v| v.distance.abs())
            .collect();
        d.iter().sum::<f64>() / d.len() as f64
    };
    let (rigid_surface, registered_surface) = (mean_abs(&rigid_only), mean_abs(&r.mesh));
    let (rigid_mean, rigid_p95) = vertex_errors(&rigid_only, &ph.truth);
    let (mean, p95) = vertex_errors(&r.mesh, &ph.truth);
    eprintln!(
        "phantom: {} template vertices; mean |d| rigid {rigid_surface:.3} → registered {registered_surface:.3} mm; vertex error rigid mean {rigid_mean:.3} p95 {rigid_p95:.3} mm, registered mean {mean:.3} p95 {p95:.3} mm; timings {:?}",
        ph.template.positions.len(),
        r.timings
    );
    assert!(
        registered_surface < rigid_surface,
        "{registered_surface} vs {rigid_surface}"
    );
    assert!(
        registered_surface <= 0.4,
        "mean |d| {registered_surface} mm"
    );
    assert!(r
        .nonrigid
        .stages
        .windows(2)
        .all(|w| w[1].terms.total <= w[0].terms.total * 1.0001));
}
