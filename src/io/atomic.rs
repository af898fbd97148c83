//! Files that appear whole or not at all: the content goes to `<stem>.partial.<ext>` in
//! the same directory (same file system, so the rename is atomic) and is renamed onto the
//! final path only when it is complete. A failed or interrupted write never leaves a
//! 0-byte or half file at the final path, and never truncates a file that was there.
//!
//! Used for plots, JSON summaries, weights files and ROS 2 bags. Pose files and stats CSVs
//! are not written this way: they are streamed a line at a time so a kill keeps every
//! computed pose.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// The temporary file beside `path`: `<stem>.partial.<ext>` (`<name>.partial` without an
/// extension), so it keeps the extension that tools (and image encoders) go by.
pub fn partial_path(path: &Path) -> PathBuf {
    let stem = path
        .file_stem()
        .map_or_else(|| "output".into(), |s| s.to_string_lossy().into_owned());
    let name = match path.extension() {
        Some(ext) => format!("{stem}.partial.{}", ext.to_string_lossy()),
        None => format!("{stem}.partial"),
    };
    path.with_file_name(name)
}

/// Checks that a file can be written at `path` without touching it: `path` is not a
/// directory and its directory takes a new file (the partial file is created and removed
/// again). The error names `path`.
pub fn check_writable(path: &Path) -> Result<()> {
    if path.is_dir() {
        return Err(Error::Input(format!(
            "{}: is a directory (give a file name)",
            path.display()
        )));
    }
    let tmp = partial_path(path);
    File::create(&tmp).map_err(|e| Error::io(path, e))?;
    let _ = std::fs::remove_file(&tmp);
    Ok(())
}

/// A file being written at its partial path; [`AtomicFile::commit`] renames it onto the
/// final path. Dropped without a commit, the partial file is removed (unless
/// [`AtomicFile::keep_partial`] was called).
pub struct AtomicFile {
    file: Option<File>,
    tmp: PathBuf,
    path: PathBuf,
    keep: bool,
}

impl AtomicFile {
    /// Creates the partial file of `path` (a directory at `path` is refused).
    pub fn create(path: &Path) -> Result<AtomicFile> {
        if path.is_dir() {
            return Err(Error::Input(format!(
                "{}: is a directory (give a file name)",
                path.display()
            )));
        }
        let tmp = partial_path(path);
        let file = File::create(&tmp).map_err(|e| Error::io(path, e))?;
        Ok(AtomicFile {
            file: Some(file),
            tmp,
            path: path.to_path_buf(),
            keep: false,
        })
    }

    /// The final path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Where the content goes until the commit.
    pub fn partial(&self) -> &Path {
        &self.tmp
    }

    /// The open partial file.
    pub fn file(&mut self) -> &mut File {
        self.file.as_mut().expect("open until commit")
    }

    /// Takes the open file out (for a writer that owns it); commit with
    /// [`AtomicFile::commit_file`].
    pub fn take_file(&mut self) -> File {
        self.file.take().expect("open until commit")
    }

    /// Leaves the partial file in place when dropped without a commit (a streamed bag: what
    /// was written before a failure stays readable there).
    pub fn keep_partial(&mut self) {
        self.keep = true;
    }

    /// Syncs the file and renames it onto the final path.
    pub fn commit(mut self) -> Result<()> {
        let f = self.file.take().expect("open until commit");
        self.commit_file(f)
    }

    /// [`AtomicFile::commit`] with the file taken out by [`AtomicFile::take_file`] (its
    /// buffers flushed by the caller).
    pub fn commit_file(mut self, f: File) -> Result<()> {
        f.sync_all().map_err(|e| Error::io(&self.path, e))?;
        drop(f);
        std::fs::rename(&self.tmp, &self.path).map_err(|e| Error::io(&self.path, e))?;
        self.keep = true; // nothing left to remove
        Ok(())
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if !self.keep {
            self.file.take();
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Writes `bytes` to `path` whole or not at all ([`AtomicFile`]).
pub fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut f = AtomicFile::create(path)?;
    f.file().write_all(bytes).map_err(|e| Error::io(path, e))?;
    f.commit()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn partial_names_keep_the_extension() {
        assert_eq!(
            partial_path(Path::new("a/b.png")),
            Path::new("a/b.partial.png")
        );
        assert_eq!(partial_path(Path::new("b")), Path::new("b.partial"));
    }

    #[test]
    fn an_uncommitted_file_leaves_the_old_one_and_no_partial() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.json");
        std::fs::write(&p, "old").unwrap();
        {
            let mut f = AtomicFile::create(&p).unwrap();
            f.file().write_all(b"new, but never committed").unwrap();
        }
        assert_eq!(std::fs::read(&p).unwrap(), b"old");
        assert!(!partial_path(&p).exists());
        write(&p, b"new").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"new");
        assert!(!partial_path(&p).exists());
    }
}
