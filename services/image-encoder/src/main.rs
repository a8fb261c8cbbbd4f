use clap::Parser;

fn main() -> std::process::ExitCode {
    match sketchgrasp_image_encoder::run(sketchgrasp_image_encoder::Args::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("[image-encoder] error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
