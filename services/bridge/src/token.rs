//! The link's shared secret: a token file every host holds, checked before use, and the
//! user-password dictionary Zenoh reads it from.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};

/// The token in `path`: one line, at least 16 characters of `[A-Za-z0-9+/=_-]`, in a file only
/// its owner can read.
pub fn read_token(path: &Path) -> anyhow::Result<String> {
    use std::os::unix::fs::PermissionsExt;
    let meta = std::fs::metadata(path)
        .with_context(|| format!("the link's token file {}", path.display()))?;
    if meta.permissions().mode() & 0o077 != 0 {
        bail!(
            "the link's token file {} is readable by others (mode {:o}): chmod 600 it",
            path.display(),
            meta.permissions().mode() & 0o777
        );
    }
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading the link's token file {}", path.display()))?;
    let token = text.trim();
    let ok = token.len() >= 16
        && token
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"+/=_-".contains(&b));
    if !ok {
        bail!(
            "the link's token file {} must hold one token of 16 or more characters of [A-Za-z0-9+/=_-]",
            path.display()
        );
    }
    Ok(token.to_string())
}

/// The user-password dictionary Zenoh reads at start: removed on drop.
pub(crate) struct Dictionary(pub(crate) PathBuf);

impl Dictionary {
    pub(crate) fn write(node: &str, token: &str) -> anyhow::Result<Self> {
        use std::io::Write;
        use std::os::unix::fs::OpenOptionsExt;
        let path = std::env::temp_dir().join(format!(
            "sketchgrasp-bridge-{node}-{}.auth",
            std::process::id()
        ));
        let _ = std::fs::remove_file(&path);
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(&path)
            .with_context(|| format!("writing {}", path.display()))?;
        writeln!(f, "sketchgrasp:{token}")?;
        Ok(Dictionary(path))
    }
}

impl Drop for Dictionary {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_token_file_is_checked_before_use() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("sgtoken{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("t");
        let write = |text: &str, mode: u32| {
            std::fs::write(&file, text).unwrap();
            std::fs::set_permissions(&file, std::fs::Permissions::from_mode(mode)).unwrap();
        };
        write("abcdefghijklmnop0123\n", 0o600);
        assert_eq!(read_token(&file).unwrap(), "abcdefghijklmnop0123");
        write("abcdefghijklmnop0123\n", 0o644);
        assert!(read_token(&file)
            .unwrap_err()
            .to_string()
            .contains("chmod 600"));
        write("short", 0o600);
        assert!(read_token(&file)
            .unwrap_err()
            .to_string()
            .contains("16 or more"));
        write("abcdefghijklmnop\"0123", 0o600);
        assert!(
            read_token(&file).is_err(),
            "a quote is not a token character"
        );
        assert!(read_token(&dir.join("missing")).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
