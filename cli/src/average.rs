//! `sketchgrasp average`: the element-wise mean of several checkpoints' weights (checkpoint
//! averaging, as in stochastic weight averaging) written as one model directory. Checkpoints of
//! one run late in its schedule sit close together, and their mean scores more steadily than any
//! one of them. BatchNorm's running statistics are averaged like the weights.

use anyhow::{bail, ensure, Context, Result};
use sketchgrasp_model::Weights;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct Args {
    /// Model directories (each `model.toml` + `model.safetensors`) of one architecture, e.g. the
    /// `iter-NNNNNN/` directories `sketchgrasp train --keep-checkpoints` writes.
    #[arg(required = true, num_args = 1..)]
    models: Vec<PathBuf>,
    /// Output model directory (created; its `model.toml` is the inputs' one).
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: Args) -> Result<()> {
    let n = average_dirs(&args.models, &args.out)?;
    println!("averaged {n} models into {}", args.out.display());
    Ok(())
}

/// Averages the model directories `dirs` into `out`; returns how many were averaged.
pub fn average_dirs(dirs: &[PathBuf], out: &Path) -> Result<usize> {
    ensure!(!dirs.is_empty(), "give at least one model directory");
    let read_config = |dir: &Path| {
        let path = dir.join("model.toml");
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))
    };
    let config = read_config(&dirs[0])?;
    sketchgrasp_model::config::ModelConfig::from_toml_str(&config)
        .with_context(|| format!("parsing {}", dirs[0].join("model.toml").display()))?;
    let mut stores = Vec::with_capacity(dirs.len());
    for dir in dirs {
        if read_config(dir)? != config {
            bail!(
                "{} differs from {}: only checkpoints of one architecture and config average",
                dir.join("model.toml").display(),
                dirs[0].join("model.toml").display()
            );
        }
        let path = dir.join("model.safetensors");
        stores.push(Weights::load(&path)?);
    }
    let mean = sketchgrasp_model::average(&stores)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    // Written beside and renamed, so an input directory can be the output.
    let tmp = out.join("model.safetensors.tmp");
    sketchgrasp_model::save_named(&tmp, &mean)?;
    std::fs::rename(&tmp, out.join("model.safetensors"))
        .with_context(|| format!("writing {}", out.display()))?;
    std::fs::write(out.join("model.toml"), config)
        .with_context(|| format!("writing {}", out.join("model.toml").display()))?;
    Ok(dirs.len())
}

#[cfg(test)]
mod tests {
    use super::*;
    use sketchgrasp_model::save_safetensors;

    fn model_dir(root: &Path, name: &str, config: &str, values: &[f32]) -> PathBuf {
        let dir = root.join(name);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("model.toml"), config).unwrap();
        save_safetensors(
            &dir.join("model.safetensors"),
            &[("w", &[values.len()], values)],
        )
        .unwrap();
        dir
    }

    #[test]
    fn writes_the_mean_with_the_config_and_refuses_another_config() {
        let root = tempfile::tempdir().unwrap();
        let shipped = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/default/model.toml");
        let config = std::fs::read_to_string(shipped).unwrap();
        let a = model_dir(root.path(), "a", &config, &[1.0, -2.0, 0.5]);
        let b = model_dir(root.path(), "b", &config, &[3.0, 4.0, 0.25]);
        let out = root.path().join("mean");
        assert_eq!(average_dirs(&[a.clone(), b.clone()], &out).unwrap(), 2);
        let mut w = Weights::load(&out.join("model.safetensors")).unwrap();
        assert_eq!(w.take("w", &[3]).unwrap(), vec![2.0, 1.0, 0.375]);
        assert_eq!(
            std::fs::read_to_string(out.join("model.toml")).unwrap(),
            config
        );

        let changed = config.replace("decode = \"best_class\"", "decode = \"per_class\"");
        assert_ne!(changed, config);
        let c = model_dir(root.path(), "c", &changed, &[0.0; 3]);
        let e = average_dirs(&[a.clone(), c], &out).unwrap_err().to_string();
        assert!(e.contains("c/model.toml") && e.contains("differs"), "{e}");
        let short = model_dir(root.path(), "short", &config, &[0.0; 2]);
        let e = format!("{:#}", average_dirs(&[a, short], &out).unwrap_err());
        assert!(e.contains("`w`") && e.contains("short"), "{e}");
    }
}
