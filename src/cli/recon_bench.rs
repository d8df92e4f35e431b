//! `airway-booth bench recon`: fusion against Open3D's ScalableTSDFVolume on the synthetic
//! head turn (`recon::bench`).

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::Context;

use crate::recon::bench::{self, BenchOptions};

#[derive(Debug, clap::Args)]
pub struct BenchReconArgs {
    /// Frames of the head turn.
    #[arg(long, default_value_t = 30)]
    pub frames: usize,
    /// Amplitude of the head turn, degrees (±).
    #[arg(long, default_value_t = 45.0)]
    pub amplitude_deg: f64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long, default_value_t = 2.0)]
    pub voxel_mm: f32,
    #[arg(long, default_value_t = 8.0)]
    pub truncation_mm: f32,
    /// Python interpreter with open3d 0.19 (`pip install open3d-cpu==0.19.0`); the peer is
    /// skipped when it is not given.
    #[arg(long)]
    pub python: Option<String>,
    /// The peer script.
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/recon/scripts/open3d_tsdf.py"))]
    pub open3d_script: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run_bench(args: &BenchReconArgs) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    if !(2..=600).contains(&args.frames) {
        anyhow::bail!("--frames must be between 2 and 600");
    }
    let options = BenchOptions {
        frames: args.frames,
        amplitude_deg: args.amplitude_deg,
        seed: args.seed,
        voxel_mm: args.voxel_mm,
        truncation_mm: args.truncation_mm,
        open3d: args
            .python
            .clone()
            .map(|python| (python, args.open3d_script.clone())),
    };
    let report = bench::run(&options).context("recon benchmark failed")?;
    if args.json {
        writeln!(stdout, "{}", serde_json::to_string_pretty(&report)?)?;
    } else {
        writeln!(stdout, "{report}")?;
    }
    Ok(())
}
