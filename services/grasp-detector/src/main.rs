use clap::Parser;

fn main() -> std::process::ExitCode {
    match sketchgrasp_grasp_detector::run(sketchgrasp_grasp_detector::Args::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("[grasp-detector] error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
