//! Runs one service by name: `sketchgrasp-e2e-node camera --prefix ... ARGS`; or the
//! launcher on a graph file, as `sketchgrasp launch FILE` does: `sketchgrasp-e2e-node launch FILE`.
use clap::Parser;

fn main() -> std::process::ExitCode {
    let mut argv: Vec<String> = std::env::args().collect();
    if argv.len() < 2 {
        eprintln!("usage: sketchgrasp-e2e-node SERVICE ARGS...");
        return std::process::ExitCode::FAILURE;
    }
    let name = argv.remove(1);
    if name == "launch" {
        return launch(&argv[1..]);
    }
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

/// Runs a graph until SIGINT/SIGTERM (or it ends), printing lifecycle events and node output.
fn launch(args: &[String]) -> std::process::ExitCode {
    use sketchgrasp_launch::{shutdown_on_termination_signals, LaunchOptions, Launcher, Plan};
    let [file] = args else {
        eprintln!("usage: sketchgrasp-e2e-node launch FILE.toml");
        return std::process::ExitCode::FAILURE;
    };
    let graph = match Plan::from_file(file)
        .map_err(anyhow::Error::from)
        .and_then(|plan| Ok(Launcher::start_with(plan, LaunchOptions::default())?))
    {
        Ok(g) => g,
        Err(e) => {
            eprintln!("[launch] error: {e:#}");
            return std::process::ExitCode::FAILURE;
        }
    };
    eprintln!("[launch] iceoryx2 prefix {}", graph.prefix());
    if let Err(e) = shutdown_on_termination_signals(graph.shutdown_handle()) {
        eprintln!("[launch] error: installing the signal handler: {e}");
        return std::process::ExitCode::FAILURE;
    }
    let outcome = graph.wait();
    for n in &outcome.nodes {
        eprintln!(
            "[launch] {} {:?}, {} restart(s)",
            n.name, n.state, n.restarts
        );
    }
    std::process::ExitCode::from(outcome.exit_code() as u8)
}
