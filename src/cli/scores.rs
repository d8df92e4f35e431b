//! `airway-booth scores --json FILE`: the five bedside scores of a consultation given as JSON
//! (the `BedsideAssessment` document: height, weight, history, measurements), printed as JSON.

use crate::domain::{BedsideAssessment, BedsideScores};
use anyhow::{bail, Context};
use std::io::Write as _;
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct ScoresArgs {
    /// The consultation's assessment as JSON (`-` reads standard input).
    #[arg(long = "json", value_name = "FILE")]
    pub json: PathBuf,
}

/// Reads, validates and scores the assessment; the JSON result goes to stdout.
pub fn run(args: &ScoresArgs) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    let scores = scores_of_file(&args.json)?;
    writeln!(stdout, "{}", serde_json::to_string_pretty(&scores)?)?;
    Ok(())
}

/// The scores of the assessment in `path`; errors name the file and the field at fault.
pub fn scores_of_file(path: &Path) -> anyhow::Result<BedsideScores> {
    let origin = path.display();
    let text = if path == Path::new("-") {
        std::io::read_to_string(std::io::stdin()).context("cannot read standard input")?
    } else {
        std::fs::read_to_string(path).with_context(|| format!("cannot read {origin}"))?
    };
    let assessment: BedsideAssessment = serde_json::from_str(&text)
        .with_context(|| format!("{origin} is not a valid consultation assessment"))?;
    if let Err(problems) = assessment.validate() {
        bail!("{origin}: {problems}");
    }
    Ok(BedsideScores::compute(&assessment))
}
