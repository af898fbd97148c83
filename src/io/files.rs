//! Opening the files a user names: only regular files are read (a FIFO would block a run
//! forever, a device such as `/dev/zero` never ends), no text input is read past a bound,
//! and names that become file names (a sequence) cannot leave the directory they go in.

use std::fs::File;
use std::io::{BufRead, BufReader, Read};
use std::path::Path;

use crate::error::{Error, Result};

/// Largest text input read (poses, calib, times, configs, trajectories): far beyond the
/// poses file of any sequence, while a mistaken multi-GB file is refused before it is read
/// into memory.
pub const MAX_TEXT_BYTES: u64 = 256 << 20;

/// Opens `path` for reading if it is a regular file of at most `max_bytes`; returns the file
/// and its size. The error names the file and says what it is instead.
pub fn open_regular(path: &Path, max_bytes: u64) -> Result<(File, u64)> {
    // The kind is checked before opening: opening a FIFO for reading blocks until a writer
    // comes.
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if !meta.is_file() {
        let what = if meta.is_dir() {
            "a directory"
        } else {
            "not a regular file (a FIFO, socket or device)"
        };
        return Err(Error::format(path, None, format!("is {what}")));
    }
    if meta.len() > max_bytes {
        return Err(Error::format(
            path,
            None,
            format!(
                "{} bytes is more than the {} this input may have",
                meta.len(),
                max_bytes
            ),
        ));
    }
    let f = File::open(path).map_err(|e| Error::io(path, e))?;
    Ok((f, meta.len()))
}

/// The UTF-8 byte order mark (U+FEFF) some editors write at the start of a text file.
const BOM: &[u8] = b"\xEF\xBB\xBF";

/// Opens a text input of at most [`MAX_TEXT_BYTES`] (see [`open_regular`]), positioned
/// past a leading UTF-8 byte order mark: the mark is invisible, so a first line read with
/// it looks right in an error and is not (`0.0` "is not a number", no `Tr:` line). Every
/// text reader (times, calib, poses, configs, weights) opens its file here. Returns the
/// reader and the file's size.
pub fn open_text(path: &Path) -> Result<(BufReader<File>, u64)> {
    let (f, len) = open_regular(path, MAX_TEXT_BYTES)?;
    let mut r = BufReader::new(f);
    // A regular file fills the buffer with its first 8 KiB: the mark is all there.
    let head = r.fill_buf().map_err(|e| Error::io(path, e))?;
    if head.starts_with(BOM) {
        r.consume(BOM.len());
    }
    Ok((r, len))
}

/// Reads a text input of at most [`MAX_TEXT_BYTES`] (see [`open_text`]: without a leading
/// byte order mark).
pub fn read_text(path: &Path) -> Result<String> {
    let (mut f, len) = open_text(path)?;
    let mut s = String::with_capacity(len as usize);
    f.read_to_string(&mut s).map_err(|e| Error::io(path, e))?;
    Ok(s)
}

/// Checks that `name` (`what` says which option gave it) is one plain file-name component,
/// so that a sequence name joined to a directory (`ROOT/sequences/NAME`, `OUT/NAME.txt`)
/// stays inside it: not empty, no `/` or `\`, not `.` or `..`, no NUL.
pub fn plain_name<'a>(what: &str, name: &'a str) -> Result<&'a str> {
    let bad = name.is_empty() || name == "." || name == ".." || name.contains(['/', '\\', '\0']);
    if bad {
        return Err(Error::Input(format!(
            "{what} `{}` is not a plain name (no path separators, not `.` or `..`, not empty)",
            name.escape_debug()
        )));
    }
    Ok(name)
}

/// The numbers of a file name in order, each a run of digits, or two joined by a `.`
/// (`1318.05`, a `<sec>.<nsec>` stamp) as (integer part, fraction digits without trailing
/// zeros), so they compare as the decimal numbers do; with the name's text around them
/// (each number replaced by `#`). `None` when the name has no digit or a number longer
/// than a `u128` (not a frame number or a stamp).
pub fn name_numbers(stem: &str) -> Option<(Vec<(u128, String)>, String)> {
    let b = stem.as_bytes();
    let (mut nums, mut text) = (Vec::new(), String::new());
    let mut i = 0;
    let digits = |from: usize| from + b[from..].iter().take_while(|c| c.is_ascii_digit()).count();
    while i < b.len() {
        if !b[i].is_ascii_digit() {
            // Multi-byte characters are copied whole: only ASCII digits split the name.
            let next = stem[i..].chars().next().map_or(1, char::len_utf8);
            text.push_str(&stem[i..i + next]);
            i += next;
            continue;
        }
        let end = digits(i);
        let (int, frac, next) =
            if end + 1 < b.len() && b[end] == b'.' && b[end + 1].is_ascii_digit() {
                let fend = digits(end + 1);
                (&stem[i..end], &stem[end + 1..fend], fend)
            } else {
                (&stem[i..end], "", end)
            };
        let int = int.trim_start_matches('0');
        let int = if int.is_empty() { 0 } else { int.parse().ok()? };
        nums.push((int, frac.trim_end_matches('0').to_string()));
        text.push('#');
        i = next;
    }
    (!nums.is_empty()).then_some((nums, text))
}

/// The files of `dir` with extension `ext` (any case), ordered by the numbers in their
/// names (every number, in order, compared as numbers: `9` before `10`, `run1_5` before
/// `run2_1`; see [`name_numbers`]). `kind` names them in errors ("PCD sweeps"). Refused,
/// naming the files: a name without a number; two names with the same numbers (`1.pcd`
/// and `01.pcd`); names that differ in more than their numbers (`a_1.pcd`, `b_2.pcd`),
/// since then which comes first is a guess.
pub fn numbered_files(dir: &Path, ext: &str, kind: &str) -> Result<Vec<std::path::PathBuf>> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut files = Vec::new();
    for entry in rd {
        let p = entry.map_err(|e| Error::io(dir, e))?.path();
        if !p.extension().is_some_and(|e| e.eq_ignore_ascii_case(ext)) {
            continue;
        }
        let stem = p
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let Some((nums, text)) = name_numbers(&stem) else {
            return Err(Error::format(
                &p,
                None,
                format!(
                    "no number in the file name ({kind} are ordered by the numbers in their names)"
                ),
            ));
        };
        files.push((nums, text, p));
    }
    if files.is_empty() {
        return Err(Error::format(
            dir,
            None,
            format!("no .{ext} {kind} in this directory"),
        ));
    }
    files.sort();
    for w in files.windows(2) {
        if w[0].0 == w[1].0 {
            return Err(Error::format(
                &w[1].2,
                None,
                format!(
                    "same number in its name as {} (the order of the {kind} is ambiguous)",
                    w[0].2.display()
                ),
            ));
        }
    }
    if let Some(other) = files.iter().find(|f| f.1 != files[0].1) {
        return Err(Error::format(
            &other.2,
            None,
            format!(
                "differs from {} in more than the numbers of its name (the order of the \
                 {kind} is ambiguous)",
                files[0].2.display()
            ),
        ));
    }
    Ok(files.into_iter().map(|(_, _, p)| p).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_that_would_leave_their_directory_are_refused() {
        for bad in ["", ".", "..", "../00", "a/b", "a\\b", "x\0"] {
            let e = plain_name("--seq", bad).unwrap_err().to_string();
            assert!(e.starts_with("--seq `"), "{e}");
        }
        for good in ["00", "seq_01", "..a", "a.b"] {
            assert_eq!(plain_name("--seq", good).unwrap(), good);
        }
    }

    #[test]
    fn directories_devices_and_oversized_files_are_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let e = open_regular(dir.path(), 10).unwrap_err().to_string();
        assert!(e.ends_with("is a directory"), "{e}");
        let e = open_regular(Path::new("/dev/zero"), 10)
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "/dev/zero: is not a regular file (a FIFO, socket or device)"
        );
        let f = dir.path().join("big.txt");
        std::fs::write(&f, "0123456789A").unwrap();
        let e = open_regular(&f, 10).unwrap_err().to_string();
        assert!(
            e.ends_with("11 bytes is more than the 10 this input may have"),
            "{e}"
        );
        assert_eq!(open_regular(&f, 11).unwrap().1, 11);
        let fifo = dir.path().join("fifo.bin");
        let made = std::process::Command::new("mkfifo").arg(&fifo).status();
        if made.is_ok_and(|s| s.success()) {
            let e = open_regular(&fifo, 10).unwrap_err().to_string();
            assert!(
                e.ends_with("is not a regular file (a FIFO, socket or device)"),
                "{e}"
            );
        }
    }
}
