//! `sketchgrasp launch FILE.toml`: validate a launch graph, then spawn and supervise it until
//! Ctrl-C / SIGTERM (exit 0), a `required` node ends, or every node has ended.
//!
//! The whole file is checked before anything starts; `--check` stops there. The graph format
//! is documented in the `sketchgrasp-launch` crate and in `launch/README.md`.

use std::path::PathBuf;

use anyhow::Context;
use sketchgrasp_launch::{
    shutdown_on_termination_signals, LaunchOptions, Launcher, Plan, PrefixChoice, StopReason,
};

#[derive(clap::Args)]
pub struct Args {
    /// The launch graph (TOML).
    file: PathBuf,
    /// Only validate the graph and print the start plan; start nothing.
    #[arg(long)]
    check: bool,
    /// Start this host's part of a graph whose nodes name hosts (`host = "a"`): its nodes and the
    /// bridge that carries the topics crossing to the other hosts over Zenoh.
    #[arg(long)]
    host: Option<String>,
    /// iceoryx2 prefix for this run, overriding the file's `[graph] prefix`.
    #[arg(long)]
    prefix: Option<String>,
    /// Do not print the nodes' output (lifecycle events are still printed).
    #[arg(long)]
    quiet: bool,
    #[command(flatten)]
    trace: crate::trace::TraceArgs,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let plan = Plan::from_file_for_host(&args.file, args.host.as_deref())?;
    if args.check {
        print_plan(&plan, args.prefix.as_deref());
        return Ok(());
    }
    // A trace subscribes before the graph starts, so it needs the prefix now.
    let prefix = match (&args.prefix, &plan.prefix) {
        (Some(p), _) => Some(p.clone()),
        (None, PrefixChoice::Fixed(p)) => Some(p.clone()),
        (None, PrefixChoice::Auto) if args.trace.wanted() => {
            Some(format!("sglaunch_{}_", std::process::id()))
        }
        (None, PrefixChoice::Auto) => None,
    };
    let collector = match &prefix {
        Some(p) => args.trace.start(p, true)?,
        None => None,
    };
    let options = LaunchOptions {
        prefix,
        print_output: !args.quiet,
        ..LaunchOptions::default()
    };
    let graph = Launcher::start_with(plan, options)
        .with_context(|| format!("starting {}", args.file.display()))?;
    eprintln!("[launch] iceoryx2 prefix {}", graph.prefix());
    let graph_prefix = &graph.prefix().to_string();
    shutdown_on_termination_signals(graph.shutdown_handle())
        .context("installing the SIGINT/SIGTERM handler")?;
    let outcome = graph.wait();
    let collected = crate::trace::TraceArgs::stop(collector, graph_prefix)?;
    args.trace
        .write(collected, &[], &args.file.display().to_string())?;
    for node in &outcome.nodes {
        let exit = node
            .last_exit
            .as_ref()
            .map_or_else(|| "never ran".to_string(), ToString::to_string);
        eprintln!(
            "[launch] {:<20} {:?}, {} restart(s), {exit}",
            node.name, node.state, node.restarts
        );
    }
    if !outcome.stuck.is_empty() {
        anyhow::bail!("processes survived SIGKILL: {}", outcome.stuck.join(", "));
    }
    if outcome.exit_code() == 0 {
        return Ok(());
    }
    match &outcome.reason {
        StopReason::RequiredNodeStopped {
            node,
            exit,
            gave_up,
        } => {
            let how = if *gave_up { ", restarts exhausted" } else { "" };
            anyhow::bail!("required node {node:?} ended ({exit}{how})")
        }
        StopReason::AllExited => anyhow::bail!("not every node ended successfully"),
        StopReason::Requested => anyhow::bail!("shutdown did not complete cleanly"),
    }
}

fn print_plan(plan: &Plan, prefix: Option<&str>) {
    let prefix = match (prefix, &plan.prefix) {
        (Some(p), _) => p,
        (None, PrefixChoice::Fixed(p)) => p.as_str(),
        (None, PrefixChoice::Auto) => "(unique per run)",
    };
    println!("graph {:?} from {}: valid", plan.name, plan.origin);
    println!("  iceoryx2 prefix: {prefix}");
    println!(
        "  shutdown: SIGINT, {:.1} s, SIGTERM, {:.1} s, SIGKILL",
        plan.sigint_grace.as_secs_f64(),
        plan.sigterm_grace.as_secs_f64()
    );
    println!("  start order:");
    for (i, node) in plan.nodes.iter().enumerate() {
        let required = if node.required { ", required" } else { "" };
        println!(
            "  {:>2}. {:<20} {} (restart {:?}{required})",
            i + 1,
            node.name,
            node.executable.display(),
            node.restart.policy
        );
    }
}
