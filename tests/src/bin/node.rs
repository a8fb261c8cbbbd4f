//! Runs one service by name: `sketchgrasp-e2e-node camera --prefix ... ARGS`.
use clap::Parser;

fn main() -> std::process::ExitCode {
    let mut argv: Vec<String> = std::env::args().collect();
    if argv.len() < 2 {
        eprintln!("usage: sketchgrasp-e2e-node SERVICE ARGS...");
        return std::process::ExitCode::FAILURE;
    }
    let name = argv.remove(1);
    argv[0] = format!("sketchgrasp-{name}");
    let result = match name.as_str() {
        "camera" => sketchgrasp_camera::Args::try_parse_from(&argv)
            .map_err(anyhow::Error::from)
            .and_then(sketchgrasp_camera::run),
        "sketch-source" => sketchgrasp_sketch_source::Args::try_parse_from(&argv)
            .map_err(anyhow::Error::from)
            .and_then(sketchgrasp_sketch_source::run),
        "sketch-encoder" => sketchgrasp_sketch_encoder::Args::try_parse_from(&argv)
            .map_err(anyhow::Error::from)
            .and_then(sketchgrasp_sketch_encoder::run),
        "image-encoder" => sketchgrasp_image_encoder::Args::try_parse_from(&argv)
            .map_err(anyhow::Error::from)
            .and_then(sketchgrasp_image_encoder::run),
        "grasp-detector" => sketchgrasp_grasp_detector::Args::try_parse_from(&argv)
            .map_err(anyhow::Error::from)
            .and_then(sketchgrasp_grasp_detector::run),
        "grasp-executor" => sketchgrasp_grasp_executor::Args::try_parse_from(&argv)
            .map_err(anyhow::Error::from)
            .and_then(sketchgrasp_grasp_executor::run),
        other => Err(anyhow::anyhow!("unknown service {other:?}")),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("[{name}] error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
