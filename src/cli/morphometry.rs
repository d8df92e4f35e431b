//! `airway-booth bench morphometry`: feature-extraction timings on a seeded synthetic cohort
//! (`morphometry::bench`).

use anyhow::Context;
use std::io::Write as _;

use crate::morphometry::bench;

#[derive(Debug, clap::Args)]
pub struct BenchMorphometryArgs {
    /// Synthetic consultations to fit on and extract from (10–2000).
    #[arg(long, default_value_t = 100)]
    pub consultations: usize,
    /// Seed of the synthetic cohort.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run_bench(args: &BenchMorphometryArgs) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    let report =
        bench::run(args.consultations, args.seed).context("morphometry benchmark failed")?;
    if args.json {
        writeln!(stdout, "{}", serde_json::to_string_pretty(&report)?)?;
    } else {
        writeln!(stdout, "{report}")?;
    }
    Ok(())
}
