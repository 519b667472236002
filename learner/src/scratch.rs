//! Scratch directories for the crate's unit tests, kept as the end-to-end
//! tests keep theirs: under the system's temporary directory, removed when
//! the test passes, kept (and their path printed) when it fails.

use std::path::{Path, PathBuf};

/// The scratch directory of one test: removed when dropped, unless the
/// test is failing, when it is kept and its path printed.
pub(crate) struct Scratch(PathBuf);

impl Scratch {
    /// The scratch directory of the test `name`, cleared of what an earlier
    /// run left there and not made yet: the code under test makes it, or
    /// the test does.
    pub(crate) fn new(name: &str) -> Scratch {
        let dir = std::env::temp_dir().join(format!("eeac-learner-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        Scratch(dir)
    }
}

impl std::ops::Deref for Scratch {
    type Target = Path;

    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for Scratch {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        } else if self.0.exists() {
            eprintln!("the failed test's files are kept in {}", self.0.display());
        }
    }
}
