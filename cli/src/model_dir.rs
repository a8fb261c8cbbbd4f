//! Finding a model directory such as the shipped `models/default` when a command runs from inside
//! the checkout rather than at its root (e.g. from `cli/`).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use sketchgrasp_model::config::ModelConfig;
use sketchgrasp_service_runtime::ModelArgs;

/// Where the training side ships the default model, relative to the repository root.
pub const DEFAULT: &str = "models/default";

/// `dir` itself when it is absolute or exists from the working directory; otherwise the first
/// ancestor of the working directory under which it holds a `model.toml`. When none does, `dir`
/// unchanged, so the caller's error names the path the user gave.
pub fn resolve(dir: &Path) -> PathBuf {
    match std::env::current_dir() {
        Ok(cwd) => resolve_from(dir, &cwd),
        Err(_) => dir.to_path_buf(),
    }
}

/// [`resolve`] with the search starting at `start` instead of the working directory.
pub fn resolve_from(dir: &Path, start: &Path) -> PathBuf {
    if dir.is_absolute() || start.join(dir).exists() {
        return dir.to_path_buf();
    }
    start
        .ancestors()
        .skip(1)
        .map(|a| a.join(dir))
        .find(|candidate| candidate.join("model.toml").is_file())
        .unwrap_or_else(|| dir.to_path_buf())
}

/// The frame size a graph feeds this network: its trained `[input]` size, or 640×480 for random
/// weights without an architecture file.
pub fn input_size(m: &ModelArgs) -> anyhow::Result<(u32, u32)> {
    let config = match (&m.random_weights, &m.model_config) {
        (_, Some(path)) => path.clone(),
        (None, None) => m.model.join("model.toml"),
        (Some(_), None) => return Ok((640, 480)),
    };
    let c = ModelConfig::load(&config)
        .with_context(|| format!("reading the model's input size from {}", config.display()))?;
    Ok((c.input.width as u32, c.input.height as u32))
}

/// The flags that give every service of a graph this network.
pub fn service_flags(m: &ModelArgs) -> Vec<String> {
    match m.random_weights {
        Some(seed) => {
            let mut v = vec!["--random-weights".into(), seed.to_string()];
            if let Some(c) = &m.model_config {
                v.extend(["--model-config".into(), c.display().to_string()]);
            }
            v
        }
        None => vec!["--model".into(), m.model.display().to_string()],
    }
}

/// Refuses a graph whose model directory has no trained weights (unless weights are random).
pub fn require_weights(m: &ModelArgs) -> anyhow::Result<()> {
    if m.random_weights.is_none() && !m.model.join("model.safetensors").exists() {
        bail!(
            "no trained weights at {} (model.safetensors missing); pass --model DIR or --random-weights SEED",
            m.model.display()
        );
    }
    Ok(())
}

/// Absolute paths, for processes that run in another directory.
pub fn make_absolute(m: &mut ModelArgs) -> anyhow::Result<()> {
    m.model = std::fs::canonicalize(&m.model).unwrap_or(m.model.clone());
    if let Some(c) = &m.model_config {
        m.model_config =
            Some(std::fs::canonicalize(c).with_context(|| format!("{}", c.display()))?);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_model_in_an_ancestor_and_leaves_other_paths_alone() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().to_path_buf();
        let model = root.join("models/default");
        let sub = root.join("cli/src");
        std::fs::create_dir_all(&model).unwrap();
        std::fs::create_dir_all(&sub).unwrap();
        std::fs::write(model.join("model.toml"), "").unwrap();
        let rel = Path::new("models/default");

        assert_eq!(resolve_from(rel, &sub), root.join("models/default"));
        // At the root, the relative path is kept as given.
        assert_eq!(resolve_from(rel, &root), rel);
        // A directory without model.toml is not a model: the path stays as given.
        assert_eq!(
            resolve_from(Path::new("cli"), &sub.join("x")),
            Path::new("cli")
        );
        assert_eq!(
            resolve_from(Path::new("nowhere"), &sub),
            Path::new("nowhere")
        );
        std::fs::remove_file(model.join("model.toml")).unwrap();
        assert_eq!(resolve_from(rel, &sub), rel);
    }
}
