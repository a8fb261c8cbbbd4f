use clap::Parser;

fn main() -> std::process::ExitCode {
    match sketchgrasp_station::run(sketchgrasp_station::Args::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("[station] error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
