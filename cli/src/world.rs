//! `sketchgrasp world`: write the synthetic world as a VMRD-layout dataset, and look at it.

use anyhow::{bail, Context};
use sketchgrasp_world::dataset::{image_id, write_dataset, DatasetConfig};
use sketchgrasp_world::vmrd::VmrdDataset;
use sketchgrasp_world::SceneConfig;
use std::path::PathBuf;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Write a dataset in VMRD's layout (plus depth, masks, cameras and the sketch sets: the
    /// human sketches' train / validation / testA / testB and generated synthetic-* sets).
    Generate(GenerateArgs),
    /// Draw one scene of a dataset with its ground-truth grasps into a PNG.
    Show(ShowArgs),
}

#[derive(clap::Args)]
pub struct GenerateArgs {
    /// Output directory (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// Number of scenes.
    #[arg(long)]
    scenes: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 640)]
    width: u32,
    #[arg(long, default_value_t = 480)]
    height: u32,
    /// Share of scenes listed in ImageSets/Main/test.txt (the last ones).
    #[arg(long, default_value_t = 0.2)]
    test_fraction: f32,
    /// Generated sketches per category in synthetic-train.
    #[arg(long, default_value_t = 100)]
    train_sketches: usize,
    /// Generated sketches per category in each of synthetic-testA and synthetic-testB.
    #[arg(long, default_value_t = 20)]
    test_sketches: usize,
}

#[derive(clap::Args)]
pub struct ShowArgs {
    /// Dataset directory.
    dir: PathBuf,
    /// Scene number (image id `{index:06}`).
    #[arg(long)]
    index: usize,
    /// Output PNG.
    #[arg(long)]
    png: PathBuf,
}

pub fn run(cmd: Command) -> anyhow::Result<()> {
    match cmd {
        Command::Generate(a) => generate(a),
        Command::Show(a) => show(a),
    }
}

fn generate(a: GenerateArgs) -> anyhow::Result<()> {
    let config = DatasetConfig {
        scenes: a.scenes,
        seed: a.seed,
        scene: SceneConfig::with_size(a.width, a.height),
        test_fraction: a.test_fraction,
        sketches: [a.train_sketches, a.test_sketches, a.test_sketches],
    };
    let bar = indicatif::ProgressBar::new(a.scenes as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} scenes, {elapsed} (eta {eta})",
        )
        .context("progress bar template")?,
    );
    write_dataset(&a.out, &config, |done| bar.set_position(done as u64))
        .with_context(|| format!("writing the dataset into {}", a.out.display()))?;
    bar.finish();
    println!(
        "wrote {} scenes ({}x{}) and sketch sets to {}",
        a.scenes,
        a.width,
        a.height,
        a.out.display()
    );
    Ok(())
}

fn show(a: ShowArgs) -> anyhow::Result<()> {
    let ds = VmrdDataset::open(&a.dir)?;
    let id = image_id(a.index);
    if !a.dir.join("Annotations").join(format!("{id}.xml")).exists() {
        bail!(
            "{} has no scene {} (no Annotations/{id}.xml)",
            a.dir.display(),
            a.index
        );
    }
    let img = sketchgrasp_world::draw::dataset_overlay(&ds, &id)?;
    img.save(&a.png)
        .with_context(|| format!("writing {}", a.png.display()))?;
    println!("wrote {}", a.png.display());
    Ok(())
}
