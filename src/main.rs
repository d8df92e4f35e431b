use clap::Parser;

use airway_booth::cli::predict::{BenchPredictArgs, PredictCommand};

#[derive(Parser)]
#[command(name = "airway-booth", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Subcommand)]
enum Command {
    #[command(flatten)]
    Predict(PredictCommand),
    /// Benchmarks that print figures.
    #[command(subcommand)]
    Bench(BenchCommand),
}

#[derive(clap::Subcommand)]
enum BenchCommand {
    /// Random forest and training-pipeline timings.
    Predict(BenchPredictArgs),
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Predict(command) => airway_booth::cli::predict::run(command),
        Command::Bench(BenchCommand::Predict(args)) => airway_booth::cli::predict::run_bench(args),
    }
}
