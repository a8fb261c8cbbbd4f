//! Finding a model directory such as the shipped `models/default` when a command runs from inside
//! the checkout rather than at its root (e.g. from `cli/`).

use std::path::{Path, PathBuf};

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
