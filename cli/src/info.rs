//! `sketchgrasp info FILE.mcap`: topics, schemas, message counts, duration, size and state of a
//! recording. Files of other MCAP profiles are summarised too (with a note); damaged files are
//! summarised from what a linear scan could read.

use std::path::PathBuf;

use anyhow::Context;
use sketchgrasp_recording::reader::{ReadOptions, Recording};

#[derive(clap::Args)]
pub struct Args {
    /// The recording (`.mcap`, or a `.mcap.active` a killed recorder left behind).
    pub file: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let rec = Recording::open_with(&args.file, ReadOptions { any_profile: true })
        .with_context(|| format!("cannot summarise {}", args.file.display()))?;
    print!("{}", rec.info());
    Ok(())
}
