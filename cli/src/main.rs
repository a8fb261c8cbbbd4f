//! `sketchgrasp`: the command-line front door to every part of the project.
//!
//! Each subcommand lives in its own module with an `Args` type and a `run` function; `main` only
//! parses and dispatches, and maps errors to a non-zero exit code.

mod average;
mod bench;
mod calib;
mod demo;
mod detect;
mod eval;
mod info;
mod launch;
mod model_dir;
mod record;
mod replay;
mod sketch;
mod station;
mod top;
mod trace;
mod train;
mod two_hosts;
mod world;

use clap::{Parser, Subcommand};

/// Sketch-conditioned robot grasping: draw the object, the robot grasps it.
#[derive(Parser)]
#[command(name = "sketchgrasp", version, about, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the whole process graph on the shipped model and synthetic scenes.
    Demo(demo::Args),
    /// Run the graph with the operator's station: draw the query in a browser, watch it live.
    Station(station::Args),
    /// Detect sketch-conditioned grasps in one image.
    Detect(detect::Args),
    /// Inspect and encode sketches.
    #[command(subcommand)]
    Sketch(sketch::Command),
    /// Generate and view the synthetic world.
    #[command(subcommand)]
    World(world::Command),
    /// Evaluate grasps the paper's way (rotated Jaccard, P@k, R@k).
    Eval(eval::Args),
    /// Train the network with candle.
    Train(train::Args),
    /// Average checkpoints' weights into one model directory.
    Average(average::Args),
    /// Spawn and supervise a process graph from a launch file.
    Launch(launch::Args),
    /// Record services into an MCAP file.
    Record(record::Args),
    /// Replay an MCAP recording into the services.
    Replay(replay::Args),
    /// Summarise an MCAP recording.
    Info(info::Args),
    /// A running graph's per-stage latency, rate, drops, CPU and memory, live (or once, as JSON).
    Top(top::Args),
    /// A recording's per-stage timeline as Chrome trace JSON (Perfetto) or a PNG.
    Trace(trace::Args),
    /// Benchmarks, side by side with their peers.
    #[command(subcommand)]
    Bench(bench::Command),
    /// Check a camera calibration file (ROS camera_info or OpenCV YAML).
    #[command(subcommand)]
    Calib(calib::Command),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(args) => demo::run(args),
        Command::Station(args) => station::run(args),
        Command::Detect(args) => detect::run(args),
        Command::Sketch(cmd) => sketch::run(cmd),
        Command::World(cmd) => world::run(cmd),
        Command::Eval(args) => eval::run(args),
        Command::Train(args) => train::run(args),
        Command::Average(args) => average::run(args),
        Command::Launch(args) => launch::run(args),
        Command::Record(args) => record::run(args),
        Command::Replay(args) => replay::run(args),
        Command::Info(args) => info::run(args),
        Command::Top(args) => top::run(args),
        Command::Trace(args) => trace::run(args),
        Command::Bench(cmd) => bench::run(cmd),
        Command::Calib(cmd) => calib::run(cmd),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Parses `argv` into one subcommand's flags, as clap does inside the whole command line.
    pub(crate) fn parse_args<A: clap::Args>(argv: &[&str]) -> Result<A, clap::Error> {
        #[derive(Parser)]
        struct Wrap<A: clap::Args> {
            #[command(flatten)]
            args: A,
        }
        Wrap::<A>::try_parse_from(argv).map(|w| w.args)
    }

    fn command(argv: &[&str]) -> Command {
        Cli::try_parse_from(argv).unwrap().command
    }

    /// A shipped graph file, which must be what its command prints at the defaults.
    fn assert_shipped(file: &str, want: String, how: &str) {
        let path = format!("{}/../launch/{file}", env!("CARGO_MANIFEST_DIR"));
        let have = std::fs::read_to_string(path).unwrap();
        assert_eq!(have, want, "regenerate with `{how}`");
    }

    #[test]
    fn launch_demo_toml_is_the_default_graph() {
        let Command::Demo(args) = command(&["sketchgrasp", "demo", "--model", "../models/default"])
        else {
            unreachable!()
        };
        let args = args.with_resolved_size().unwrap();
        assert_shipped(
            "demo.toml",
            demo::graph_toml(&args, None, &demo::Launch::Binaries),
            "sketchgrasp demo --print-graph --model ../models/default",
        );
    }

    #[test]
    fn launch_station_toml_is_the_default_graph() {
        let argv = ["sketchgrasp", "station", "--model", "../models/default"];
        let Command::Station(args) = command(&argv) else {
            unreachable!()
        };
        let size = args.size().unwrap();
        assert_shipped(
            "station.toml",
            station::graph_toml(&args, size, None, None, &demo::Launch::Binaries),
            "sketchgrasp station --print-graph --model ../models/default > launch/station.toml",
        );
    }
}
