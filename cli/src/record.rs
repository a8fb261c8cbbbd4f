//! `sketchgrasp record --prefix P --out FILE.mcap [--topics ...] [--exclude ...]
//! [--split-size BYTES | --split-duration S]`: the recorder service in the foreground; Ctrl-C
//! finishes the file.

#[derive(clap::Args)]
pub struct Args {
    /// iceoryx2 prefix of the run to record (the one its launch file or demo uses).
    #[arg(long)]
    pub prefix: String,
    #[command(flatten)]
    pub record: sketchgrasp_recorder::RecordArgs,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let files = sketchgrasp_recorder::run(&sketchgrasp_recorder::Args {
        prefix: args.prefix.clone(),
        name: "recorder".into(),
        record: args.record,
    });
    // The last process of a run removes what iceoryx2 keeps per prefix.
    sketchgrasp_service_runtime::remove_run_leftovers_if_unused(&args.prefix)?;
    let files = files?;
    for f in files {
        println!("wrote {}", f.display());
    }
    Ok(())
}
