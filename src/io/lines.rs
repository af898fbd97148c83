//! Files streamed a whole line at a time that end on a whole line after any failure.
//!
//! A full disk (or a file size limit) can take part of a `write`: the kernel writes what
//! fits and fails the rest, which would leave a torn last line (7 of a pose's 12 numbers).
//! [`LineFile`] writes each line unbuffered and, when a write fails, cuts the file back to
//! the end of the last line that was written whole before returning the error (shrinking
//! a file needs no free space). Used for trajectories and stats CSVs, which are streamed
//! so that a kill keeps every computed line.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use nalgebra::Matrix4;

use crate::error::{Error, Result};
use crate::io::kitti;

/// Bytes of one KITTI pose line at most: 12 values of at most 24 characters (`{:e}` of an
/// f64), 11 spaces and the newline take 300.
const POSE_LINE: usize = 384;

/// An output file that only ever holds whole lines (see the module documentation).
#[derive(Debug)]
pub struct LineFile {
    file: File,
    path: PathBuf,
    /// Bytes of the lines written whole.
    len: u64,
    /// A write failed: the file was cut back and takes no more (its offset is past the cut).
    failed: bool,
}

impl LineFile {
    /// Takes over `file`, opened for writing at `path` and empty or ending on a whole line
    /// (its current length is kept as the last whole line's end).
    pub fn new(file: File, path: &Path) -> Result<LineFile> {
        let len = file.metadata().map_err(|e| Error::io(path, e))?.len();
        Ok(LineFile {
            file,
            path: path.to_path_buf(),
            len,
            failed: false,
        })
    }

    /// Creates (or truncates) `path`.
    pub fn create(path: &Path) -> Result<LineFile> {
        let file = File::create(path).map_err(|e| Error::io(path, e))?;
        LineFile::new(file, path)
    }

    /// Appends `line` (one or more whole lines, each ending in `\n`) with one write. On
    /// failure the file is cut back to its last whole line and the error names the file;
    /// the file takes no further write after that.
    pub fn append(&mut self, line: &[u8]) -> Result<()> {
        debug_assert!(line.ends_with(b"\n"));
        if self.failed {
            let e = std::io::Error::other("an earlier write to this file failed");
            return Err(Error::io(&self.path, e));
        }
        match self.file.write_all(line) {
            Ok(()) => {
                self.len += line.len() as u64;
                Ok(())
            }
            Err(e) => {
                self.failed = true;
                // What a partial write left after the last whole line goes; if even that
                // fails, the error says so beside the write's.
                let cut = self.file.set_len(self.len);
                let e = match cut {
                    Ok(()) => e,
                    Err(c) => std::io::Error::new(
                        e.kind(),
                        format!("{e} (and cutting the torn line failed: {c})"),
                    ),
                };
                Err(Error::io(&self.path, e))
            }
        }
    }

    /// Appends `m` as a KITTI pose line, formatted on the stack (no allocation) and
    /// written as [`append`](Self::append) writes.
    pub fn append_pose(&mut self, m: &Matrix4<f64>) -> Result<()> {
        let mut line = heapless::String::<POSE_LINE>::new();
        kitti::write_pose_fields(&mut line, m)
            .and_then(|()| std::fmt::Write::write_char(&mut line, '\n'))
            .map_err(|_| {
                let e = std::io::Error::other("a pose line longer than expected");
                Error::io(&self.path, e)
            })?;
        self.append(line.as_bytes())
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }
}
