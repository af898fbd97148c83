//! The command lines of README.md, BENCHMARKS.md and docs/*.md parse: every line of a ```sh
//! block that runs `houghlo ...`, `cargo run --release -- ...` or the built binary
//! (`target/release/houghlo ...`, `$B ...` where `B=target/release/houghlo`) is given to
//! the built binary with
//! `--help` appended. clap reads the subcommand, every flag and every value it checks at
//! parse time (numbers, ranges, enum names) before it reaches `--help`, so a renamed or
//! made-up flag, an unknown subcommand or a value out of range fails here; required flags
//! and files are not checked (`--help` ends the parse first). A synopsis's optional
//! groups (`[--json]`, `[--gt-topic T | --gt POSES]`) are checked as if given, the first
//! of their alternatives.
#![cfg(feature = "cli")]

use std::path::{Path, PathBuf};

/// One command line of a doc page: where it is, and its arguments after `houghlo`.
struct DocCommand {
    file: String,
    line: usize,
    args: Vec<String>,
}

fn doc_pages() -> Vec<PathBuf> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let mut pages = vec![root.join("README.md"), root.join("BENCHMARKS.md")];
    let mut docs: Vec<PathBuf> = std::fs::read_dir(root.join("docs"))
        .expect("docs/ is readable")
        .map(|e| e.expect("docs/ entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    docs.sort();
    pages.extend(docs);
    pages
}

/// Splits a shell command into words: single and double quotes group, a backslash escapes
/// the next character outside single quotes. Variables are left as written.
fn shell_words(s: &str) -> Vec<String> {
    let mut words = Vec::new();
    let mut word = String::new();
    let mut in_word = false;
    let mut chars = s.chars();
    let mut quote: Option<char> = None;
    while let Some(c) = chars.next() {
        match (quote, c) {
            (Some(q), c) if c == q => quote = None,
            (Some('"'), '\\') | (None, '\\') => {
                if let Some(n) = chars.next() {
                    word.push(n);
                }
            }
            (Some(_), c) => word.push(c),
            (None, '\'' | '"') => {
                quote = Some(c);
                in_word = true;
            }
            (None, c) if c.is_whitespace() => {
                if in_word {
                    words.push(std::mem::take(&mut word));
                    in_word = false;
                }
            }
            (None, c) => {
                word.push(c);
                in_word = true;
            }
        }
        if quote.is_some() {
            in_word = true;
        }
    }
    if in_word {
        words.push(word);
    }
    words
}

/// The part of a shell line that is the command itself: cut at a pipe, a redirection, a
/// `&&`/`;` chain or a trailing comment.
fn command_part(line: &str) -> &str {
    let mut end = line.len();
    let mut quote: Option<char> = None;
    // Inside a synopsis's `[...]` a `|` separates alternatives.
    let mut group = 0usize;
    for (i, c) in line.char_indices() {
        match (quote, c) {
            (Some(q), c) if c == q => quote = None,
            (Some(_), _) => {}
            (None, '\'' | '"') => quote = Some(c),
            (None, '[') => group += 1,
            (None, ']') => group = group.saturating_sub(1),
            (None, '|') if group > 0 => {}
            (None, '|' | '>' | '<' | ';' | '&' | '#') => {
                // `#` starts a comment only at the start of a word.
                if c == '#' && i > 0 && !line[..i].ends_with(char::is_whitespace) {
                    continue;
                }
                end = i;
                break;
            }
            _ => {}
        }
    }
    line[..end].trim_end()
}

/// A synopsis's optional groups as given: `[--step K]` becomes `--step K`, and of
/// `[--gt-topic T | --gt POSES]` the first alternative is kept.
fn optional_groups(words: Vec<String>) -> Vec<String> {
    let mut out = Vec::new();
    let mut depth = 0usize;
    // Inside a group after its `|`: the other alternatives, dropped.
    let mut skipping = false;
    for w in words {
        let mut w = w.as_str();
        while let Some(rest) = w.strip_prefix('[') {
            depth += 1;
            w = rest;
        }
        let mut closes = 0;
        while let Some(rest) = w.strip_suffix(']') {
            closes += 1;
            w = rest;
        }
        if depth > 0 && w == "|" {
            skipping = true;
        } else if !skipping && !w.is_empty() {
            out.push(w.to_string());
        }
        depth = depth.saturating_sub(closes);
        if depth == 0 {
            skipping = false;
        }
    }
    out
}

/// The houghlo command lines of one page's ```sh blocks, `\` continuations joined.
fn commands_of(file: &str, text: &str) -> Vec<DocCommand> {
    let mut out = Vec::new();
    let mut in_sh = false;
    let mut pending: Option<(usize, String)> = None;
    for (i, raw) in text.lines().enumerate() {
        let trimmed = raw.trim();
        if let Some(lang) = trimmed.strip_prefix("```") {
            in_sh = !in_sh && (lang == "sh" || lang == "bash" || lang == "shell");
            if !in_sh && lang.is_empty() {
                pending = None;
            }
            continue;
        }
        if !in_sh {
            continue;
        }
        let (start, mut joined) = match pending.take() {
            Some((start, s)) => (start, s + " " + trimmed),
            None => (i + 1, trimmed.to_string()),
        };
        if joined.ends_with('\\') {
            joined.pop();
            pending = Some((start, joined));
            continue;
        }
        let line = joined.trim();
        // An environment assignment before the command (`RUST_LOG=info houghlo ...`).
        let line = line
            .split_whitespace()
            .skip_while(|w| w.contains('=') && !w.starts_with('-'))
            .collect::<Vec<_>>()
            .join(" ");
        let Some(rest) = [
            "houghlo ",
            "cargo run --release -- ",
            "target/release/houghlo ",
            "$B ",
        ]
        .iter()
        .find_map(|p| line.strip_prefix(p)) else {
            continue;
        };
        out.push(DocCommand {
            file: file.to_string(),
            line: start,
            args: optional_groups(shell_words(command_part(rest))),
        });
    }
    out
}

/// Runs `houghlo ARGS --help`; `Err` with clap's message when it does not parse.
fn parses(args: &[String]) -> Result<(), String> {
    let out = std::process::Command::new(crate::common::houghlo_bin())
        .args(args)
        .arg("--help")
        .output()
        .expect("running houghlo");
    let stdout = String::from_utf8_lossy(&out.stdout);
    if out.status.success() && stdout.contains("Usage:") {
        Ok(())
    } else {
        Err(format!(
            "{}{}",
            String::from_utf8_lossy(&out.stderr).trim(),
            stdout.trim()
        ))
    }
}

fn all_commands() -> Vec<DocCommand> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let mut all = Vec::new();
    for page in doc_pages() {
        let text = std::fs::read_to_string(&page).expect("doc page is readable");
        let name = page.strip_prefix(&root).unwrap_or(Path::new("?"));
        all.extend(commands_of(&name.display().to_string(), &text));
    }
    all
}

#[test]
fn docs_command_lines_parse_against_the_cli() {
    let commands = all_commands();
    assert!(
        commands.len() >= 20,
        "only {} command lines found in README.md and docs/: is the extraction broken?",
        commands.len()
    );
    assert!(commands.iter().any(|c| c.file == "README.md"));
    let mut failures = Vec::new();
    for c in &commands {
        assert!(!c.args.is_empty(), "{}:{}: empty command", c.file, c.line);
        if let Err(e) = parses(&c.args) {
            failures.push(format!(
                "{}:{}: houghlo {}\n    {}",
                c.file,
                c.line,
                c.args.join(" "),
                e.lines().next().unwrap_or("")
            ));
        }
    }
    eprintln!("{} doc command lines checked", commands.len());
    assert!(
        failures.is_empty(),
        "{} of {} doc command lines do not parse:\n{}",
        failures.len(),
        commands.len(),
        failures.join("\n")
    );
}

#[test]
fn docs_command_check_catches_a_made_up_flag_and_subcommand() {
    let page = "```sh\nhoughlo replay --kitti ../shared/data/kitti-mini --seq 00 \\\n  --out r/ --no-such-flag 3 | tail -n 3\ncargo run --release -- no-such-command --json\n```\n";
    let cmds = commands_of("test.md", page);
    assert_eq!(cmds.len(), 2);
    assert_eq!(cmds[0].line, 2);
    assert_eq!(
        cmds[0].args,
        [
            "replay",
            "--kitti",
            "../shared/data/kitti-mini",
            "--seq",
            "00",
            "--out",
            "r/",
            "--no-such-flag",
            "3"
        ]
    );
    let e = parses(&cmds[0].args).expect_err("a made-up flag must not parse");
    assert!(e.contains("--no-such-flag"), "{e}");
    assert!(parses(&cmds[1].args).is_err());
    // The same line without the made-up flag parses.
    assert!(parses(&cmds[0].args[..7]).is_ok());
}

#[test]
fn docs_command_extraction_reads_quotes_and_cuts_at_pipes() {
    assert_eq!(
        shell_words(r#"eval --plot "a b.png" 'c d' e\ f"#),
        ["eval", "--plot", "a b.png", "c d", "e f"]
    );
    assert_eq!(command_part("demo --json | jq .drift"), "demo --json");
    assert_eq!(command_part("demo > out.txt 2>&1"), "demo");
    assert_eq!(command_part("demo && ls results"), "demo");
    assert_eq!(command_part("demo --out r # a comment"), "demo --out r");
    assert_eq!(command_part("demo --out r#1"), "demo --out r#1");
    assert_eq!(
        optional_groups(shell_words(command_part(
            "replay --mcap d.mcap [--gt-topic /gt | --gt p.txt] [--json] | tail"
        ))),
        ["replay", "--mcap", "d.mcap", "--gt-topic", "/gt", "--json"]
    );
    let page = "```toml\nhoughlo = 1\n```\n```sh\n# houghlo demo\nRUST_LOG=info houghlo bench --json\n$B recall --json\n```\n";
    let cmds = commands_of("t.md", page);
    assert_eq!(cmds.len(), 2);
    assert_eq!(cmds[0].args, ["bench", "--json"]);
    assert_eq!(cmds[1].args, ["recall", "--json"]);
}
