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
        "camera" => parse_and_run(&argv, sketchgrasp_camera::run),
        "sketch-source" => parse_and_run(&argv, sketchgrasp_sketch_source::run),
        "sketch-encoder" => parse_and_run(&argv, sketchgrasp_sketch_encoder::run),
        "image-encoder" => parse_and_run(&argv, sketchgrasp_image_encoder::run),
        "grasp-detector" => parse_and_run(&argv, sketchgrasp_grasp_detector::run),
        "grasp-executor" => parse_and_run(&argv, sketchgrasp_grasp_executor::run),
        "bridge" => parse_and_run(&argv, sketchgrasp_bridge::run),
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

/// Parses `argv` as a service's arguments and runs the service.
fn parse_and_run<A: Parser>(
    argv: &[String],
    run: fn(A) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    A::try_parse_from(argv)
        .map_err(anyhow::Error::from)
        .and_then(run)
}

/// Runs a graph until SIGINT/SIGTERM (or it ends), printing lifecycle events and node output.
fn launch(args: &[String]) -> std::process::ExitCode {
    use sketchgrasp_launch::{shutdown_on_termination_signals, LaunchOptions, Launcher, Plan};
    let (file, host) = match args {
        [file] => (file, None),
        [file, flag, host] if flag == "--host" => (file, Some(host.as_str())),
        _ => {
            eprintln!("usage: sketchgrasp-e2e-node launch FILE.toml [--host NAME]");
            return std::process::ExitCode::FAILURE;
        }
    };
    let graph = match Plan::from_file_for_host(file, host)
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
