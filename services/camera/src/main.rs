use clap::Parser;

fn main() -> std::process::ExitCode {
    match sketchgrasp_camera::run(sketchgrasp_camera::Args::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("[camera] error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
