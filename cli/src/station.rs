//! `sketchgrasp station`: the process graph with a free-running camera and, as one more node, the
//! station service (the operator's page and the Foxglove live view), until Ctrl-C.
//!
//! The graph is written as a launch file (`launch/station.toml` is the same file at the
//! defaults, for the service binaries) and run through `sketchgrasp-launch`, each service as this
//! binary in multi-call form. There is no sketch source: the page's drawings are the queries.
//! The token is made here and handed to the station in a 0600 file in the run's private
//! directory, so it never shows in a process list; once every node is ready this prints
//! `station: http://127.0.0.1:PORT/?token=TOKEN`. On SIGINT/SIGTERM the graph shuts down and
//! the run's shared-memory files are removed and checked gone.

use std::path::PathBuf;
use std::sync::mpsc;
use std::time::Duration;

use crate::demo::Launch;
use anyhow::{bail, Context};
use sketchgrasp_camera::SourceArgs;
use sketchgrasp_launch::{shutdown_on_termination_signals, Event, LaunchOptions, Launcher, Plan};
use sketchgrasp_service_runtime::ModelArgs;

#[derive(clap::Args, Clone, Debug)]
pub struct Args {
    /// Port of the page (0: any free port).
    #[arg(long, default_value_t = 8080)]
    pub port: u16,
    /// Address the page and Foxglove listen on; anything but loopback prints a warning.
    #[arg(long, default_value = "127.0.0.1")]
    pub bind: std::net::IpAddr,
    /// Port of the Foxglove WebSocket server (0: none).
    #[arg(long, default_value_t = 8765)]
    pub foxglove_port: u16,
    /// The network: `--model DIR` (a relative path missing here is looked up in the parent
    /// directories), or `--random-weights SEED [--model-config FILE]`.
    #[command(flatten)]
    pub weights: ModelArgs,
    /// Frame width [default: the model's trained input width; 640 with --random-weights].
    #[arg(long)]
    pub width: Option<u32>,
    /// Frame height [default: the model's trained input height; 480 with --random-weights].
    #[arg(long)]
    pub height: Option<u32>,
    /// Camera source: synthetic scenes, a folder of images (--folder), or a GStreamer pipeline.
    #[command(flatten)]
    pub source: SourceArgs,
    /// Scene seed of the synthetic camera.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Camera frame rate.
    #[arg(long, default_value_t = 10.0)]
    pub fps: f64,
    /// Print the graph file for the service binaries (what `launch/station.toml` holds) and exit.
    #[arg(long)]
    pub print_graph: bool,
    #[command(flatten)]
    pub trace: crate::trace::TraceArgs,
}

impl Args {
    /// The frame size: given, or the model's trained input (640×480 for random weights).
    pub(crate) fn size(&self) -> anyhow::Result<(u32, u32)> {
        if let (Some(w), Some(h)) = (self.width, self.height) {
            return Ok((w, h));
        }
        let (w, h) = crate::model_dir::input_size(&self.weights)?;
        Ok((self.width.unwrap_or(w), self.height.unwrap_or(h)))
    }
}

fn quote(v: &[String]) -> String {
    v.iter()
        .map(|a| format!("\"{}\"", a.replace('\\', "\\\\").replace('"', "\\\"")))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The station graph as a launch file; `token_file` is passed to the station node.
pub fn graph_toml(
    args: &Args,
    (w, h): (u32, u32),
    prefix: Option<&str>,
    token_file: Option<&str>,
    launch: &Launch,
) -> String {
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<String>>();
    let model = crate::model_dir::service_flags(&args.weights);
    let (w, h) = (w.to_string(), h.to_string());
    let mut camera = s(&[
        "--width",
        &w,
        "--height",
        &h,
        "--fps",
        &args.fps.to_string(),
    ]);
    camera.extend(s(&["--seed", &args.seed.to_string()]));
    camera.extend(args.source.to_argv());
    let mut station = s(&[
        "--port",
        &args.port.to_string(),
        "--bind",
        &args.bind.to_string(),
        "--foxglove-port",
        &args.foxglove_port.to_string(),
    ]);
    if let Some(t) = token_file {
        station.extend(s(&["--token-file", t]));
    }
    // name, args, inputs, outputs
    let nodes: Vec<(&str, Vec<String>, &str, &str)> = vec![
        ("camera", camera, "\"sketch/query\"", "\"camera/frame\""),
        (
            "sketch-encoder",
            model.clone(),
            "\"sketch/query\"",
            "\"sketch/features\"",
        ),
        (
            "image-encoder",
            [model.clone(), s(&["--max-width", &w, "--max-height", &h])].concat(),
            "\"camera/frame\"",
            "\"image/features\"",
        ),
        (
            "grasp-detector",
            model,
            "\"image/features\", \"sketch/features\"",
            "\"grasp/detections\"",
        ),
        (
            "grasp-executor",
            vec![],
            "\"grasp/detections\", \"camera/frame\"",
            "\"grasp/command\", \"grasp/outcome\"",
        ),
        (
            "station",
            station,
            "\"camera/frame\", \"grasp/detections\", \"grasp/outcome\", \"sketch/query\"",
            "\"sketch/query\"",
        ),
    ];
    let mut out = String::from(
        "# The station graph: a free-running synthetic camera, the network, the simulated robot, and\n\
         # the station (the operator's page and the Foxglove live view), whose drawings are the queries.\n\
         # `sketchgrasp launch launch/station.toml` runs each service through the `sketchgrasp` binary\n\
         # (the station logs its URL with a fresh token); `sketchgrasp station` writes the same graph\n\
         # with its flags.\n\n\
         [graph]\nname = \"station\"\n",
    );
    out += &format!("prefix = \"{}\"\n", prefix.unwrap_or("auto"));
    out += "search_path = [\"../target/release\", \"../target/debug\"]\n";
    out += "sigint_grace_s = 5.0\nsigterm_grace_s = 3.0\nclean_stale_shm = true\n";
    for (name, node_args, inputs, outputs) in nodes {
        let (exe, mut argv) = launch.command(name);
        argv.extend(s(&["--prefix", "{prefix}", "--name", "{node}"]));
        argv.extend(node_args);
        // Without the page there is nothing to run for; every other node restarts.
        let restart = if name == "station" {
            "restart = \"never\"\nrequired = true\n"
        } else {
            "restart = \"on-failure\"\nrestart_delay_s = 0.2\nmax_restarts = 5\nrestart_window_s = 60.0\n"
        };
        out += &format!(
            "\n[[node]]\nname = \"{name}\"\nexecutable = \"{}\"\nargs = [{}]\n{restart}inputs = [{inputs}]\noutputs = [{outputs}]\nready = {{ log_line = \"{name} ready\", timeout_s = 120.0 }}\n",
            exe.replace('\\', "\\\\"),
            quote(&argv),
        );
    }
    out
}

/// A private directory for the run (mode 0700) holding the graph file and the token (0600).
fn private_dir() -> anyhow::Result<PathBuf> {
    use std::os::unix::fs::{DirBuilderExt, OpenOptionsExt};
    let dir = std::env::temp_dir().join(format!("sketchgrasp-station-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::DirBuilder::new()
        .mode(0o700)
        .create(&dir)
        .with_context(|| format!("creating {}", dir.display()))?;
    let _ = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(dir.join("token"))
        .with_context(|| format!("creating the token file in {}", dir.display()))?;
    Ok(dir)
}

pub fn run(mut args: Args) -> anyhow::Result<()> {
    args.weights.model = crate::model_dir::resolve(&args.weights.model);
    let size = args.size()?;
    if args.print_graph {
        print!("{}", graph_toml(&args, size, None, None, &Launch::Binaries));
        return Ok(());
    }
    crate::model_dir::require_weights(&args.weights)?;
    args.source.validate()?;
    crate::model_dir::make_absolute(&mut args.weights)?;
    let exe = std::env::current_exe().context("locating this executable")?;
    let prefix = format!("sgstation_{}_", std::process::id());
    let dir = private_dir()?;
    let token = sketchgrasp_station::random_token()?;
    let token_file = dir.join("token");
    std::fs::write(&token_file, &token)?;
    let text = graph_toml(
        &args,
        size,
        Some(&prefix),
        Some(&token_file.display().to_string()),
        &Launch::MultiCall(exe),
    );
    let file = dir.join("station.toml");
    std::fs::write(&file, text)?;
    let collector = args.trace.start(&prefix, true)?;
    let result = run_graph(&file, &token, &prefix);
    let collected = crate::trace::TraceArgs::stop(collector, &prefix)?;
    args.trace.write(collected, &[], "station")?;
    let _ = std::fs::remove_dir_all(&dir);
    sketchgrasp_service_runtime::remove_run_leftovers(&prefix)?;
    let left = sketchgrasp_service_runtime::run_leftovers(&prefix);
    if !left.is_empty() {
        bail!("the run left shared-memory files behind: {left:?}");
    }
    result
}

fn run_graph(file: &std::path::Path, token: &str, prefix: &str) -> anyhow::Result<()> {
    let plan = Plan::from_file(file)?;
    let (events_tx, events) = mpsc::channel();
    let options = LaunchOptions {
        prefix: Some(prefix.to_string()),
        print_output: true,
        print_events: false,
        events: Some(events_tx),
    };
    let graph = Launcher::start_with(plan, options)?;
    shutdown_on_termination_signals(graph.shutdown_handle())
        .context("installing the SIGINT/SIGTERM handler")?;
    // The station names its address once it listens; the URL is printed when every node is ready.
    let mut url = None;
    let mut ready = std::collections::BTreeSet::new();
    let nodes = graph.node_names().len();
    let started = loop {
        match events.recv_timeout(Duration::from_secs(180)) {
            Ok(Event::Output { node, line, .. }) if node == "station" && url.is_none() => {
                if let Some(i) = line.find("station listening on http://") {
                    let base = line[i + "station listening on ".len()..].trim();
                    url = Some(format!("{base}?token={token}"));
                }
            }
            Ok(Event::Ready { node }) => {
                ready.insert(node);
                if ready.len() == nodes {
                    break true;
                }
            }
            Ok(Event::Stopping { .. } | Event::Stopped { .. }) => break false,
            Ok(_) => {}
            Err(_) => break false,
        }
    };
    match (&url, started) {
        (Some(url), true) => {
            println!("station: {url}");
            eprintln!("[station] Ctrl-C stops the graph");
        }
        _ => eprintln!("[station] the graph did not start; stopping"),
    }
    // Until Ctrl-C (the signal handler asks the graph to stop) or a required node ends.
    let outcome = if started {
        graph.wait()
    } else {
        graph.shutdown()
    };
    if !outcome.stuck.is_empty() {
        bail!("processes did not exit: {:?}", outcome.stuck);
    }
    if !started {
        bail!("the station graph did not start (see the node output above)");
    }
    if outcome.exit_code() != 0 {
        bail!("the station graph ended: {:?}", outcome.reason);
    }
    eprintln!("[station] stopped");
    Ok(())
}
