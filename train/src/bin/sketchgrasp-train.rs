//! `sketchgrasp-train`: the same command as `sketchgrasp train`, as a binary of the training crate
//! alone (a long background run need not build the whole CLI).

use clap::Parser;

#[derive(Parser)]
#[command(
    name = "sketchgrasp-train",
    version,
    about = "Train the network with candle"
)]
struct Cli {
    #[command(flatten)]
    args: sketchgrasp_train::cli::Args,
}

fn main() -> std::process::ExitCode {
    match sketchgrasp_train::cli::run(Cli::parse().args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
