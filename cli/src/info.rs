//! `sketchgrasp info FILE.mcap`: topics, schemas, message counts, duration, size and state of a
//! recording. Files of other MCAP profiles are summarised too (with a note); damaged files are
//! summarised from what a linear scan could read. A recording with `/grasp/outcome` also gets the
//! per-stage latency table (p50/p90/p99/max) from the stamps the outcome headers carry.

use std::path::PathBuf;

use anyhow::Context;
use sketchgrasp_profile::latency;
use sketchgrasp_recording::reader::{ReadOptions, Recording};
use sketchgrasp_recording::{convert, schemas};

#[derive(clap::Args)]
pub struct Args {
    /// The recording (`.mcap`, or a `.mcap.active` a killed recorder left behind).
    pub file: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let rec = Recording::open_with(&args.file, ReadOptions { any_profile: true })
        .with_context(|| format!("cannot summarise {}", args.file.display()))?;
    print!("{}", rec.info());
    // The per-stage table from the stamps the recorded outcomes carry.
    let Ok(messages) = rec.messages() else {
        return Ok(());
    };
    let headers: Vec<_> = messages
        .filter_map(Result::ok)
        .filter(|m| m.channel.topic == schemas::TOPIC_OUTCOME)
        .filter_map(|m| schemas::decode_outcome(&m.data).ok())
        .filter_map(|o| convert::header_to_ipc(&o.header).ok())
        .collect();
    if !headers.is_empty() {
        let table = latency::latency_table(&headers);
        println!(
            "\nlatency of {} recorded outcomes (from their header stamps):",
            headers.len()
        );
        print!("{}", latency::format_table("stage (ms)", &table));
        let hops = latency::hop_table(&headers);
        if !hops.is_empty() {
            print!("{}", latency::format_table("hop (ms)", &hops));
        }
    }
    Ok(())
}
