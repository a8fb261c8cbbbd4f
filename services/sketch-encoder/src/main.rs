use clap::Parser;

fn main() -> std::process::ExitCode {
    match sketchgrasp_sketch_encoder::run(sketchgrasp_sketch_encoder::Args::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("[sketch-encoder] error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
