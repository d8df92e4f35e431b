//! `airway-booth register SCAN`: the spectral nonrigid registration of a template to a scan
//! (thesis ch. 6) — rigid initialisation, MPU surface, coarse-to-fine fit of eq. (6.14) — with
//! the registered template written on request.

use std::io::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::recon::mesh::Mesh;
use crate::recon::mesh_io::{read_mesh, write_mesh, MeshFormat, WriteOptions};
use crate::register::cache::cached_harmonics;
use crate::register::harmonics::BandSettings;
use crate::register::mpu::MpuSettings;
use crate::register::nonrigid::NonrigidSettings;
use crate::register::pipeline::{register_scan, Landmarks, Registration};

#[derive(Debug, clap::Args)]
pub struct RegisterArgs {
    /// The scan (PLY, OBJ or STL), millimetres.
    pub scan: PathBuf,
    /// The template mesh. Without it the built-in synthetic head is used (SYNTHETIC: for
    /// trying the pipeline, not for clinical registration).
    #[arg(long, value_name = "TEMPLATE.obj")]
    pub template: Option<PathBuf>,
    /// Landmark pairs: JSON `{"template_vertices": [i, …], "scan_points": [[x, y, z] | null, …]}`.
    /// Without them the rigid initialisation is ICP from the centroids.
    #[arg(long, value_name = "LANDMARKS.json")]
    pub landmarks: Option<PathBuf>,
    /// Harmonics of the finest stage (stages at /12, /3 and all).
    #[arg(long, default_value_t = 120)]
    pub harmonics: usize,
    /// Directory of the cached harmonic bases (default: the user cache directory).
    #[arg(long, value_name = "DIR")]
    pub cache: Option<PathBuf>,
    /// Write the registered template (PLY, OBJ or STL by extension).
    #[arg(long, value_name = "MESH.ply")]
    pub out: Option<PathBuf>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct LandmarkFile {
    template_vertices: Vec<usize>,
    scan_points: Vec<Option<[f64; 3]>>,
}

#[derive(Serialize)]
struct Output<'a> {
    scan: String,
    template: String,
    template_provenance: &'static str,
    template_vertices: usize,
    harmonics: usize,
    harmonics_cached: bool,
    harmonics_s: f64,
    total_s: f64,
    out: Option<String>,
    registration: &'a Registration,
}

fn template(args: &RegisterArgs) -> anyhow::Result<(Mesh, String, &'static str)> {
    match &args.template {
        Some(path) => Ok((read_mesh(path)?, path.display().to_string(), "file")),
        None => {
            let shape = crate::capture::synthetic::HeadShape {
                rings: 40,
                segments: 60,
                ..Default::default()
            };
            let mesh = crate::recon::shapes::synthetic_head(&shape)?;
            Ok((
                mesh,
                "built-in synthetic head (recon::shapes::synthetic_head, 40×60)".into(),
                "SYNTHETIC",
            ))
        }
    }
}

pub fn run(args: &RegisterArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    let scan = read_mesh(&args.scan)?;
    let (template_mesh, template_name, provenance) = template(args)?;
    let landmarks = match &args.landmarks {
        Some(path) => {
            let bytes = super::output::read_limited(path, 16 << 20)?;
            let file: LandmarkFile = serde_json::from_slice(&bytes)
                .with_context(|| format!("{}: not a landmark file", path.display()))?;
            if file.template_vertices.len() != file.scan_points.len() {
                anyhow::bail!(
                    "{}: {} template_vertices but {} scan_points",
                    path.display(),
                    file.template_vertices.len(),
                    file.scan_points.len()
                );
            }
            Some(Landmarks {
                template_vertices: file.template_vertices,
                scan_points: file
                    .scan_points
                    .into_iter()
                    .map(|p| p.map(DVec3::from_array))
                    .collect(),
            })
        }
        None => None,
    };
    let cache = match &args.cache {
        Some(dir) => dir.clone(),
        None => directories::ProjectDirs::from("", "", "airway-booth")
            .map(|d| d.cache_dir().join("harmonics"))
            .context("no user cache directory: pass --cache DIR")?,
    };
    let count = args.harmonics.clamp(3, template_mesh.positions.len());
    let harmonics_started = Instant::now();
    let (basis, harmonics_cached) =
        cached_harmonics(&cache, &template_mesh, count, BandSettings::default())
            .with_context(|| format!("manifold harmonics of {template_name}"))?;
    let harmonics_s = harmonics_started.elapsed().as_secs_f64();
    let settings = NonrigidSettings {
        stages: vec![(count / 12).max(1), (count / 3).max(1), count],
        ..Default::default()
    };
    let registration = register_scan(
        &template_mesh,
        &basis,
        &scan,
        landmarks.as_ref(),
        MpuSettings::default(),
        &settings,
    )
    .with_context(|| format!("registering {} to {template_name}", args.scan.display()))?;
    if let Some(out) = &args.out {
        let format = MeshFormat::from_path(out)?;
        write_mesh(&registration.mesh, out, format, WriteOptions::default())?;
    }
    let output = Output {
        scan: args.scan.display().to_string(),
        template: template_name,
        template_provenance: provenance,
        template_vertices: template_mesh.positions.len(),
        harmonics: count,
        harmonics_cached,
        harmonics_s,
        total_s: started.elapsed().as_secs_f64(),
        out: args.out.as_ref().map(|p| p.display().to_string()),
        registration: &registration,
    };
    let mut stdout = std::io::stdout().lock();
    if args.json {
        serde_json::to_writer_pretty(&mut stdout, &output)?;
        writeln!(stdout)?;
    } else {
        let r = &registration;
        writeln!(
            stdout,
            "template: {} [{}], {} vertices",
            output.template, provenance, output.template_vertices
        )?;
        writeln!(
            stdout,
            "rigid ({:?}): scale {:.4}, rotation {:.2}°, translation {:.1?} mm",
            r.rigid.source, r.rigid.scale, r.rigid.rotation_degrees, r.rigid.translation_mm
        )?;
        for s in &r.nonrigid.stages {
            writeln!(
                stdout,
                "stage {:4} harmonics: E = {:.4e} (data {:.4e}, landmarks {:.3e}, bending {:.3e}, magnitude {:.3e}), {} iterations",
                s.harmonics, s.terms.total, s.terms.data, s.terms.landmarks, s.terms.bending, s.terms.magnitude, s.optimiser.iterations
            )?;
        }
        writeln!(
            stdout,
            "residual |𝔡|: mean {:.3} mm, p95 {:.3} mm over {} vertices",
            r.residuals.mean_abs_mm, r.residuals.p95_abs_mm, r.residuals.covered_vertices
        )?;
        writeln!(
            stdout,
            "time: harmonics {:.2} s ({}), rigid {:.2} s, MPU {:.2} s, nonrigid {:.2} s, total {:.2} s",
            harmonics_s,
            if harmonics_cached { "cached" } else { "computed" },
            r.timings.rigid_s,
            r.timings.implicit_surface_s,
            r.timings.nonrigid_s,
            output.total_s
        )?;
    }
    Ok(())
}
