use clap::Parser;

fn main() -> std::process::ExitCode {
    match sketchgrasp_sketch_source::run(sketchgrasp_sketch_source::Args::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("[sketch-source] error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
