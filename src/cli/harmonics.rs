//! `airway-booth harmonics MESH`: the manifold harmonics of a mesh (thesis eq. 6.7, band by
//! band, Algorithm 2) — eigenvalues on standard output, eigenvectors on request.

use std::io::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use serde::Serialize;

use crate::recon::mesh_io::read_mesh;
use crate::register::harmonics::{manifold_harmonics, BandSettings};
use crate::register::laplacian::LaplaceOperators;

#[derive(Debug, clap::Args)]
pub struct HarmonicsArgs {
    /// Mesh file (PLY, OBJ or STL).
    pub mesh: PathBuf,
    /// Number of harmonics (smallest eigenvalues first).
    #[arg(long, default_value_t = 100)]
    pub count: usize,
    /// Eigenpairs per band of the shift-invert solver.
    #[arg(long, default_value_t = 50)]
    pub band: usize,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Also write eigenvalues and eigenvectors (JSON: `eigenvalues`, `eigenvectors[k][i]`).
    #[arg(long, value_name = "FILE.json")]
    pub out: Option<PathBuf>,
}

#[derive(Serialize)]
struct Summary<'a> {
    mesh: String,
    vertices: usize,
    triangles: usize,
    skipped_zero_area_triangles: usize,
    count: usize,
    bands: usize,
    band_retries: usize,
    seconds: f64,
    eigenvalues: &'a [f64],
}

#[derive(Serialize)]
struct Vectors<'a> {
    mesh: String,
    eigenvalues: &'a [f64],
    /// D-orthonormal, one vector per harmonic.
    eigenvectors: Vec<&'a [f64]>,
}

pub fn run(args: &HarmonicsArgs) -> anyhow::Result<()> {
    let mesh = read_mesh(&args.mesh)?;
    let started = Instant::now();
    let ops = LaplaceOperators::new(&mesh).with_context(|| format!("{}", args.mesh.display()))?;
    let settings = BandSettings {
        band: args.band.max(1),
        ..Default::default()
    };
    let mh = manifold_harmonics(&ops, args.count, settings)
        .with_context(|| format!("{}", args.mesh.display()))?;
    let seconds = started.elapsed().as_secs_f64();
    if let Some(out) = &args.out {
        let vectors = Vectors {
            mesh: args.mesh.display().to_string(),
            eigenvalues: &mh.eigenvalues,
            eigenvectors: (0..mh.len()).map(|k| mh.harmonic(k)).collect(),
        };
        let bytes = serde_json::to_vec(&vectors)?;
        crate::store::atomic::write_atomically(
            out,
            &bytes,
            crate::store::atomic::Existing::Replace,
        )
        .with_context(|| format!("cannot write {}", out.display()))?;
    }
    let summary = Summary {
        mesh: args.mesh.display().to_string(),
        vertices: mesh.positions.len(),
        triangles: mesh.triangles.len(),
        skipped_zero_area_triangles: ops.skipped_triangles,
        count: mh.len(),
        bands: mh.bands,
        band_retries: mh.retries,
        seconds,
        eigenvalues: &mh.eigenvalues,
    };
    let mut stdout = std::io::stdout().lock();
    if args.json {
        serde_json::to_writer_pretty(&mut stdout, &summary)?;
        writeln!(stdout)?;
    } else {
        writeln!(
            stdout,
            "{}: {} vertices, {} harmonics in {} bands ({} retried), {:.2} s",
            summary.mesh,
            summary.vertices,
            summary.count,
            summary.bands,
            summary.band_retries,
            seconds
        )?;
        if ops.skipped_triangles > 0 {
            writeln!(
                stdout,
                "skipped {} zero-area triangles",
                ops.skipped_triangles
            )?;
        }
        for (k, l) in mh.eigenvalues.iter().enumerate() {
            writeln!(stdout, "{k:5} {l:.9e}")?;
        }
    }
    Ok(())
}
