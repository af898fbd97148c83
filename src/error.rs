//! Crate-wide error type. Every variant that concerns a file names it, and where it makes
//! sense the line, so a user can find and fix the bad input.

use std::path::PathBuf;

/// Every error of the crate.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The message carries the io error's text; it is deliberately not also the error's
    /// `source`, which chain printers (anyhow's `{:#}`) would print a second time.
    #[error("{}: {err}", path.display())]
    Io {
        /// The file or directory of the failed operation.
        path: PathBuf,
        /// The operating system's error.
        err: std::io::Error,
    },
    /// A file whose content does not have the expected shape.
    #[error("{}{}: {msg}", path.display(), line.map(|l| format!(":{l}")).unwrap_or_default())]
    Format {
        /// The file.
        path: PathBuf,
        /// 1-based line number, when the format is line oriented.
        line: Option<usize>,
        /// What is wrong with the content.
        msg: String,
    },
    /// A configuration key that is unknown, missing or out of range.
    #[error("{}: config key `{key}`: {msg}", path.display())]
    Config {
        /// The configuration file (or the origin named for the built-in defaults).
        path: PathBuf,
        /// The dotted key (`icp.map.max_distance`).
        key: String,
        /// What is wrong with the key's value.
        msg: String,
    },
    /// Two inputs that must agree do not (e.g. pose counts in `eval`).
    #[error("{0}")]
    Mismatch(String),
    /// Bad input that is not tied to a file (an empty sweep, wrong arguments).
    #[error("{0}")]
    Input(String),
    /// Shared-memory transport failures.
    #[error("ipc: {0}")]
    Ipc(String),
}

impl Error {
    /// An [`Error::Io`] on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            err: source,
        }
    }
    /// An [`Error::Format`] in `path`, at the 1-based `line` when given.
    pub fn format(path: impl Into<PathBuf>, line: Option<usize>, msg: impl Into<String>) -> Self {
        Error::Format {
            path: path.into(),
            line,
            msg: msg.into(),
        }
    }
}

/// The crate's result type, with [`Error`] by default.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// `text` from an input (a key, a value, a parser's message) made safe for a one-line
/// error: control characters and Unicode line separators are escaped (`\n`, `\u{2028}`),
/// so a quoted TOML key with a newline cannot split the message or drive a terminal.
pub fn one_line(text: &str) -> String {
    let mut s = String::with_capacity(text.len());
    for c in text.chars() {
        if c.is_control() || matches!(c, '\u{2028}' | '\u{2029}') {
            s.extend(c.escape_default());
        } else {
            s.push(c);
        }
    }
    s
}
