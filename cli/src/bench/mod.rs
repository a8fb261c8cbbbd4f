//! `sketchgrasp bench ...`: each benchmark in its own module.

mod across_hosts;
mod head;
mod ipc;
mod pipeline;
mod sketch;
mod trunk;

use clap::Subcommand;

#[derive(Subcommand)]
pub enum Command {
    /// The ResNet trunk, ours against ONNX Runtime on the same weights.
    Trunk(trunk::Args),
    /// Encoding one sketch with the graph encoder.
    Sketch(sketch::Args),
    /// The grasp head alone (fusion, RPN, ROI head, decode), per part.
    Head(head::Args),
    /// The whole process graph: end-to-end and per-stage latency.
    Pipeline(pipeline::Args),
    /// One iceoryx2 hop against a Unix-domain-socket copy.
    Ipc(ipc::Args),
}

pub fn run(cmd: Command) -> anyhow::Result<()> {
    match cmd {
        Command::Trunk(args) => trunk::run(args),
        Command::Sketch(args) => sketch::run(args),
        Command::Head(args) => head::run(args),
        Command::Pipeline(args) => pipeline::run(args),
        Command::Ipc(args) => ipc::run(args),
    }
}
