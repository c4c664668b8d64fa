//! Scratch directories for tests.

use std::ops::Deref;
use std::path::{Path, PathBuf};

/// A temporary directory of one test, `$TMPDIR/`[`unique_name`](crate::unique_name)`(suite,
/// test)`: emptied and created by [`new`](Self::new), removed with everything in it when
/// dropped (also when the test fails). Derefs to its [`Path`].
#[derive(Debug)]
pub struct ScratchDir(PathBuf);

impl ScratchDir {
    pub fn new(suite: &str, test: &str) -> Self {
        let path = std::env::temp_dir().join(crate::unique_name(suite, test));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path)
            .unwrap_or_else(|e| panic!("cannot create the scratch directory {path:?}: {e}"));
        Self(path)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }

    /// Keeps the directory (for a look at what the test wrote): its path, not removed.
    pub fn keep(self) -> PathBuf {
        let path = self.0.clone();
        std::mem::forget(self);
        path
    }

    /// Writes `contents` to the file `name` in the directory and returns its path.
    pub fn write(&self, name: &str, contents: impl AsRef<[u8]>) -> PathBuf {
        let path = self.0.join(name);
        std::fs::write(&path, contents).unwrap_or_else(|e| panic!("cannot write {path:?}: {e}"));
        path
    }
}

impl Deref for ScratchDir {
    type Target = Path;

    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for ScratchDir {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl Drop for ScratchDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scratch_directory_is_fresh_and_removed_when_dropped() {
        let first = ScratchDir::new("support", "scratch");
        let file = first.write("left-over", "x");
        drop(first);
        assert!(!file.exists());
        let stale = std::env::temp_dir().join(crate::unique_name("support", "scratch"));
        std::fs::create_dir_all(&stale).unwrap();
        std::fs::write(stale.join("old"), "y").unwrap();
        let scratch = ScratchDir::new("support", "scratch");
        assert!(scratch.is_dir());
        assert!(!scratch.join("old").exists(), "emptied");
        let path = scratch.path().to_owned();
        drop(scratch);
        assert!(!path.exists());
        let kept = ScratchDir::new("support", "scratch").keep();
        assert!(kept.is_dir());
        std::fs::remove_dir_all(kept).unwrap();
    }
}
