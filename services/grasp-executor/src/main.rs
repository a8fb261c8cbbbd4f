use clap::Parser;

fn main() -> std::process::ExitCode {
    match sketchgrasp_grasp_executor::run(sketchgrasp_grasp_executor::Args::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("[grasp-executor] error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
