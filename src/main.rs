use clap::Parser;

use airway_booth::cli;

/// Preoperative airway assessment booth.
#[derive(Parser)]
#[command(name = "airway-booth", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Subcommand)]
enum Command {
    /// Detect faces in an image.
    Detect(cli::detect::DetectArgs),
    #[command(flatten)]
    Vision(cli::vision::VisionCommand),
    /// Benchmarks that print figures.
    #[command(subcommand)]
    Bench(BenchCommand),
}

#[derive(clap::Subcommand)]
enum BenchCommand {
    /// ERT landmarks vs dlib, tracking-mode frame, detectors vs OpenCV.
    Vision(cli::vision::BenchVisionArgs),
}

fn main() -> anyhow::Result<()> {
    env_logger::init();
    match Cli::parse().command {
        Command::Detect(args) => cli::detect::run(&args),
        Command::Vision(command) => cli::vision::run(&command),
        Command::Bench(BenchCommand::Vision(args)) => cli::vision::run_bench(&args),
    }
}
