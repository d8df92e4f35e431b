//! `airway-booth fuse`: a recording's depth stream fused into a face scan (thesis 5.3).

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::Context;
use serde::Serialize;

use crate::recon::clip::{fuse_recording, FusionReport};
use crate::recon::fusion::FusionSettings;
use crate::recon::mesh_io::{write_mesh, MeshFormat, WriteOptions};
use crate::recon::trajectory::Trajectory;

#[derive(Debug, clap::Args)]
pub struct FuseArgs {
    /// Recording folder with a depth stream.
    pub recording: PathBuf,
    /// Camera-to-world poses in TUM format (timestamp tx ty tz qx qy qz qw, seconds and
    /// metres): integrate with them instead of tracking.
    #[arg(long, value_name = "TRAJECTORY.txt")]
    pub poses: Option<PathBuf>,
    /// Voxel size, millimetres.
    #[arg(long, default_value_t = 2.0)]
    pub voxel_mm: f32,
    /// TSDF truncation μ (eq. 5.7), millimetres.
    #[arg(long, default_value_t = 8.0)]
    pub truncation_mm: f32,
    /// Fuse the whole depth map instead of cutting the head from its background.
    #[arg(long)]
    pub no_head_cut: bool,
    /// Output mesh (binary PLY, or OBJ/STL by extension).
    #[arg(long, value_name = "MESH.ply")]
    pub out: PathBuf,
    /// Also write the tracked trajectory (TUM format).
    #[arg(long, value_name = "TRAJECTORY.txt")]
    pub trajectory_out: Option<PathBuf>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// The JSON `fuse --json` prints: the figures first, then the full report.
#[derive(Serialize)]
struct FuseOutput<'a> {
    out: String,
    median_integration_ms: f64,
    total_ms: f64,
    frames_used: usize,
    mesh_vertices: usize,
    mesh_triangles: usize,
    report: &'a FusionReport,
}

pub fn run(args: &FuseArgs) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    let poses = args.poses.as_deref().map(Trajectory::read).transpose()?;
    let settings = FusionSettings {
        voxel_mm: args.voxel_mm,
        truncation_mm: args.truncation_mm,
        head_cut: if args.no_head_cut {
            None
        } else {
            FusionSettings::default().head_cut
        },
        ..FusionSettings::default()
    };
    let fused = fuse_recording(&args.recording, poses.as_ref(), settings, &mut |_, _| true)
        .with_context(|| format!("cannot fuse {}", args.recording.display()))?;
    if fused.report.frames_used == 0 {
        anyhow::bail!(
            "{}: no depth frame could be fused ({} skipped)",
            args.recording.display(),
            fused.report.frames_skipped.len()
        );
    }
    let format = MeshFormat::from_path(&args.out)?;
    write_mesh(&fused.mesh, &args.out, format, WriteOptions::default())?;
    if let Some(path) = &args.trajectory_out {
        let mut file = std::fs::File::create(path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        fused
            .trajectory
            .write(&mut file)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    let r = &fused.report;
    if args.json {
        let output = FuseOutput {
            out: args.out.display().to_string(),
            median_integration_ms: r.median_integration_ms,
            total_ms: r.total_ms,
            frames_used: r.frames_used,
            mesh_vertices: r.mesh_vertices,
            mesh_triangles: r.mesh_triangles,
            report: r,
        };
        writeln!(stdout, "{}", serde_json::to_string_pretty(&output)?)?;
    } else {
        writeln!(
            stdout,
            "{}: {} of {} depth frames fused ({}), {} vertices, {} triangles -> {}",
            r.recording,
            r.frames_used,
            r.frames_listed,
            r.pose_source,
            r.mesh_vertices,
            r.mesh_triangles,
            args.out.display()
        )?;
        let origin = match r.intrinsics_source {
            crate::recon::clip::IntrinsicsSource::Nominal => {
                "nominal (the recording has no booth calibration)".to_owned()
            }
            crate::recon::clip::IntrinsicsSource::Calibrated(v) => {
                format!("booth calibration v{v}")
            }
        };
        writeln!(
            stdout,
            "intrinsics: {origin}: fx {:.1} fy {:.1} cx {:.1} cy {:.1}",
            r.intrinsics.fx, r.intrinsics.fy, r.intrinsics.cx, r.intrinsics.cy
        )?;
        if !r.icp_rms_mm.is_empty() {
            writeln!(
                stdout,
                "ICP residual: median {:.2} mm RMS, worst {:.2} mm",
                crate::recon::clip::median(r.icp_rms_mm.clone()),
                r.icp_rms_mm.iter().copied().fold(0.0, f64::max)
            )?;
        }
        for s in &r.frames_skipped {
            writeln!(stdout, "skipped frame {}: {}", s.index, s.reason)?;
        }
        writeln!(
            stdout,
            "median integration {:.2} ms/frame, median frame {:.2} ms, total {:.0} ms",
            r.median_integration_ms, r.median_frame_ms, r.total_ms
        )?;
    }
    Ok(())
}
