//! `laser`: the command-line tool of the laser-twin project.
//!
//! It parses the arguments and hands them to the part that owns the
//! process: `twin` (the twin, `analyze`, `simulate`, `schema`), `bridge`,
//! `recordings` (`record`, `replay`, `info`, `validate`) and `tui` (the
//! dashboard).

mod bench;

use std::process::ExitCode;

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};
use laser_kit::log::{self, Feed};

/// Digital twin, analysis and tools for a two-axis gimbaled laser pointing
/// system.
///
/// With no subcommand: a twin and its dashboard in one process.
#[derive(Debug, Parser)]
#[command(
    name = "laser",
    version,
    about,
    after_help = "Logs: on stderr, or in a file for the dashboard (--log-file); \
                  RUST_LOG filters them (RUST_LOG=debug, RUST_LOG=zenoh=debug).",
    propagate_version = true,
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    main: tui::dashboard::MainArgs,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Stability margins and step metrics of one axis, beside the paper's.
    Analyze(twin_node::cli::analyze::Args),
    /// Run the twin headless through a step of the aim point and report
    /// the step metrics of the simulated response.
    Simulate(twin_node::cli::simulate::Args),
    /// PIDF gains for one axis: a target phase margin with the sensor
    /// delay, the crossover the constraints allow, and why.
    Tune(twin_node::cli::tune::Args),
    /// The loop's pictures as SVG: the closed-loop step (with its spread
    /// over the units the data allows) and the Bode plot with its margins.
    Plot(twin_node::cli::plot::Args),
    /// Run the twin of both axes in real time and publish it on the bus.
    Twin(twin_node::Args),
    /// A Zenoh router in this process (the same file as `zenohd -c`):
    /// authentication and access control for a secured bus.
    Router(twin_node::cli::router::Args),
    /// Start or stop an excitation experiment on a running twin (a
    /// multisine, chirp, PRBS or steps on the aim point or the command).
    Excite(twin_node::cli::excite::Args),
    /// The dashboard, for a twin anywhere on the bus.
    Tui(tui::dashboard::TuiArgs),
    /// Every unit on the bus in one table: alive, mode, gains, margins,
    /// pixel error, hardware, recorders, lock (`--watch`, `--json`).
    Fleet(Box<tui::fleet::cli::Args>),
    /// Dashboards over SSH: each connection its own, on one shared twin,
    /// public keys only, with the gain lock and every change attributed.
    Serve(Box<tui::serve::Args>),
    /// What a recording holds: duration, channels, rates, gaps, schemas,
    /// metadata (also for a file cut short).
    Info(recordings::node::info::Args),
    /// Real amplifier and camera telemetry onto the bus, compared with the
    /// model; `--emulate` stands in for the hardware.
    Bridge(Box<bridge::node::Args>),
    /// The camera: frames from a folder or the virtual webcam, the laser dot by blob analysis on the screen's pixels, onto the bus.
    Camera(Box<bridge::node::camera::CameraArgs>),
    /// The twin against the real gimbal, from a recording of both: step
    /// metrics side by side and the fit, per gain set.
    Validate(recordings::node::validate::Args),
    /// The plant of one axis and the camera's latency from a recording's
    /// telemetry (grey-box), and with -o a parameter file of this unit.
    Identify(recordings::node::identify::Args),
    /// The measured frequency response of a recorded excitation, beside
    /// the model's, with the margins read off the measured loop.
    Frf(recordings::node::frf::Args),
    /// A recorded session as one self-contained HTML page (or its numbers
    /// as JSON): model, gains and changes, step tests, frequency response,
    /// identification, camera, pixel error.
    Report(recordings::node::report::Args),
    /// The bus in Foxglove's WebSocket protocol: the unit's keys as
    /// channels, its gains as parameters (through the twin's checks, the
    /// guard and the lock).
    Foxglove(Box<tui::foxglove::Args>),
    /// Record the bus to an MCAP file.
    Record(recordings::node::record::Args),
    /// Publish a recording back onto the bus with its original spacing.
    Replay(recordings::node::replay::Args),
    /// Print the JSON Schemas of the bus payloads.
    Schema(twin_node::cli::schema::Args),
    /// Performance figures: analysis, simulation, the twin's loop, the
    /// dashboard, recordings and the bridge.
    Bench(bench::Args),
}

/// The arguments, and the command's name (`laser twin`).
fn parse() -> Result<(Cli, String), clap::Error> {
    let matches = Cli::command().try_get_matches()?;
    let name = matches
        .subcommand_name()
        .map_or_else(|| "laser".to_owned(), |s| format!("laser {s}"));
    Ok((Cli::from_arg_matches(&matches)?, name))
}

/// Installs the subscriber this command's events go to: a file when it
/// draws on the terminal (plain `laser`, `laser tui`), else stderr; the
/// warnings and errors also to the feed returned, for the dashboards.
fn logging(cli: &Cli, name: &str) -> anyhow::Result<Option<Feed>> {
    let file = match &cli.command {
        None => cli.main.log.file(),
        Some(Command::Tui(args)) => args.log.file(),
        Some(Command::Serve(_)) => return Ok(Some(log::to_stderr_and_feed(name))),
        Some(_) => {
            log::to_stderr(name);
            return Ok(None);
        }
    };
    let (_, feed) = log::to_file(name, file.as_deref())?;
    Ok(Some(feed))
}

fn main() -> ExitCode {
    let (cli, name) = match parse() {
        Ok(parsed) => parsed,
        Err(e) if !e.use_stderr() => {
            // --help and --version.
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            let text = e.to_string();
            let mut lines = text.lines().map(str::trim).filter(|l| !l.is_empty());
            let first = lines.next().unwrap_or("invalid arguments");
            // A flag with a fixed set of values lists them on a line of its
            // own; the arguments missing are on the lines after the first.
            let rest: Vec<&str> = lines.take_while(|l| !l.starts_with("Usage:")).collect();
            match rest.iter().find(|l| l.starts_with("[possible values:")) {
                Some(values) => eprintln!("{first} {values} (see `laser --help`)"),
                None if first.ends_with("were not provided:") => {
                    eprintln!("{first} {} (see `laser --help`)", rest.join(", "));
                }
                None => eprintln!("{first} (see `laser --help`)"),
            }
            return ExitCode::from(2);
        }
    };
    let feed = match logging(&cli, &name) {
        Ok(feed) => feed,
        Err(e) => {
            eprintln!("error: {e:#}");
            return ExitCode::FAILURE;
        }
    };
    let to_file = matches!(cli.command, None | Some(Command::Tui(_)));
    let result = match cli.command {
        None => tui::dashboard::run_main(&cli.main, feed),
        Some(Command::Tui(args)) => tui::dashboard::run_tui(&args, feed),
        Some(Command::Serve(args)) => tui::serve::run(&args, feed),
        Some(Command::Fleet(args)) => tui::fleet::cli::run(&args),
        Some(Command::Analyze(args)) => twin_node::cli::analyze::run(&args),
        Some(Command::Simulate(args)) => twin_node::cli::simulate::run(&args),
        Some(Command::Tune(args)) => twin_node::cli::tune::run(&args),
        Some(Command::Plot(args)) => twin_node::cli::plot::run(&args),
        Some(Command::Twin(args)) => twin_node::run(&args),
        Some(Command::Router(args)) => twin_node::cli::router::run(&args),
        Some(Command::Excite(args)) => twin_node::cli::excite::run(&args),
        Some(Command::Record(args)) => recordings::node::record::run(&args),
        Some(Command::Bridge(args)) => bridge::node::run(&args),
        Some(Command::Camera(args)) => bridge::node::camera::run(&args),
        Some(Command::Validate(args)) => recordings::node::validate::run(&args),
        Some(Command::Identify(args)) => recordings::node::identify::run(&args),
        Some(Command::Frf(args)) => recordings::node::frf::run(&args),
        Some(Command::Report(args)) => recordings::node::report::run(&args),
        Some(Command::Foxglove(args)) => tui::foxglove::run(&args),
        Some(Command::Info(args)) => recordings::node::info::run(&args),
        Some(Command::Replay(args)) => recordings::node::replay::run(&args),
        Some(Command::Schema(args)) => twin_node::cli::schema::run(&args),
        Some(Command::Bench(args)) => bench::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        // The reader took what it wanted (`laser schema | head -1`).
        Err(e) if laser_kit::out::is_closed_pipe(&e) => ExitCode::SUCCESS,
        Err(e) => {
            // The terminal is restored by now: the reason goes there (and
            // to the log file, beside what led to it).
            if to_file {
                tracing::error!("{e:#}");
            }
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    #[test]
    fn the_command_line_is_consistent() {
        super::Cli::command().debug_assert();
    }
}
