use clap::Parser;

use airway_booth::cli::capture::{BenchCaptureArgs, CaptureCommand};

#[derive(Parser)]
#[command(name = "airway-booth", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Subcommand)]
enum Command {
    #[command(flatten)]
    Capture(CaptureCommand),
    /// Benchmarks that print figures.
    #[command(subcommand)]
    Bench(BenchCommand),
}

#[derive(clap::Subcommand)]
enum BenchCommand {
    /// Recording throughput and replay decode speed.
    Capture(BenchCaptureArgs),
}

fn main() -> std::process::ExitCode {
    env_logger::init();
    let result = match Cli::parse().command {
        Command::Capture(command) => airway_booth::cli::capture::run(command),
        Command::Bench(BenchCommand::Capture(args)) => airway_booth::cli::capture::run_bench(&args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
