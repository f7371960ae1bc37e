//! `laser`: the command-line tool of the laser-twin project.

mod analyze;
mod bench;
mod bus;
mod config;
mod node;
mod schema;
mod simulate;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Digital twin, analysis and tools for a two-axis gimbaled laser pointing
/// system.
#[derive(Debug, Parser)]
#[command(name = "laser", version, about, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Stability margins and step metrics of one axis, beside the paper's.
    Analyze(analyze::Args),
    /// Run the twin headless through a step of the aim point and report
    /// the step metrics of the simulated response.
    Simulate(simulate::Args),
    /// Run the twin of both axes in real time and publish it on the bus.
    Twin(node::Args),
    /// Print the JSON Schemas of the bus payloads.
    Schema(schema::Args),
    /// Time the analysis and the simulation.
    Bench(bench::Args),
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if !e.use_stderr() => {
            // --help and --version.
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            let text = e.to_string();
            let first = text
                .lines()
                .find(|l| !l.trim().is_empty())
                .unwrap_or("invalid arguments");
            eprintln!("{first} (see `laser --help`)");
            return ExitCode::from(2);
        }
    };
    let result = match cli.command {
        Command::Analyze(args) => analyze::run(&args),
        Command::Simulate(args) => simulate::run(&args),
        Command::Twin(args) => node::run(&args),
        Command::Schema(args) => schema::run(&args),
        Command::Bench(args) => bench::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
