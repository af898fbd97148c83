//! Inputs are never outputs: every command that writes files names its inputs and its
//! outputs here first, and an output that is one of the inputs, or lies inside an input
//! directory, is refused before any work and before anything is created. Paths are
//! compared resolved (symbolic links, `.` and `..` followed; a path that does not exist
//! yet is its deepest existing ancestor, canonicalised, with the rest joined on).

use std::path::{Component, Path, PathBuf};

/// The inputs and outputs of one command.
#[derive(Default)]
pub struct Paths {
    inputs: Vec<Named>,
    outputs: Vec<Named>,
}

/// A path as given, with its flag and its resolved form.
struct Named {
    flag: String,
    given: PathBuf,
    resolved: PathBuf,
    dir: bool,
}

impl Paths {
    pub fn new() -> Paths {
        Paths::default()
    }

    /// An input file or directory given with `flag` (`None`: not given). An input that does
    /// not exist is not recorded (reading it fails later, with its own message).
    pub fn input(&mut self, flag: &str, path: Option<&Path>) -> &mut Paths {
        if let Some(p) = path
            && let Ok(resolved) = std::fs::canonicalize(p)
        {
            self.inputs.push(Named {
                flag: flag.to_string(),
                given: p.to_path_buf(),
                dir: resolved.is_dir(),
                resolved,
            });
        }
        self
    }

    /// An output file given with `flag` (`--plot`, `--mcap-out`, ...): refused when it is an
    /// input file, lies inside an input directory, or is another output.
    pub fn file(&mut self, flag: &str, path: &Path) -> anyhow::Result<&mut Paths> {
        let out = Named {
            flag: flag.to_string(),
            given: path.to_path_buf(),
            resolved: resolve(path),
            dir: false,
        };
        self.check(&out)?;
        self.outputs.push(out);
        Ok(self)
    }

    /// An output directory given with `flag` and the files the command writes in it
    /// (relative to it): the directory is refused inside an input directory (or being an
    /// input file), each file as in [`Paths::file`].
    pub fn dir<S: AsRef<Path>>(
        &mut self,
        flag: &str,
        dir: &Path,
        files: &[S],
    ) -> anyhow::Result<&mut Paths> {
        let out = Named {
            flag: flag.to_string(),
            given: dir.to_path_buf(),
            resolved: resolve(dir),
            dir: true,
        };
        self.check(&out)?;
        for f in files {
            self.file(flag, &dir.join(f))?;
        }
        Ok(self)
    }

    fn check(&self, out: &Named) -> anyhow::Result<()> {
        // Input files first: "is the input file X" says more than the directory around it.
        let files = self.inputs.iter().filter(|i| !i.dir);
        for i in files.chain(self.inputs.iter().filter(|i| i.dir)) {
            let refused = if i.dir {
                out.resolved.starts_with(&i.resolved)
            } else {
                out.resolved == i.resolved
            };
            if refused {
                let what = match (i.dir, out.resolved == i.resolved) {
                    (true, true) => "is the input directory",
                    (true, false) => "lies inside the input directory",
                    (false, _) => "is the input file",
                };
                anyhow::bail!(
                    "{} {}: refused: it {what} {} (given with {}); an output never \
                     overwrites or goes into an input: choose a path outside it",
                    out.flag,
                    out.given.display(),
                    i.given.display(),
                    i.flag
                );
            }
        }
        if !out.dir
            && let Some(o) = self
                .outputs
                .iter()
                .find(|o| !o.dir && o.resolved == out.resolved)
        {
            anyhow::bail!(
                "{} {}: refused: it is also the output {} of {}: give each output its own path",
                out.flag,
                out.given.display(),
                o.given.display(),
                o.flag
            );
        }
        Ok(())
    }
}

/// Whether creating the directory `dir` (with its parents) makes the directory of `file`,
/// which does not exist yet: `--plot results/00.png` with `--out results/` on a first run.
pub fn created_with(dir: &Path, file: &Path) -> bool {
    let parent = match file.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    !parent.exists() && resolve(dir).starts_with(resolve(parent))
}

/// `path` made absolute and resolved: its deepest existing ancestor canonicalised (links
/// followed), the components below it joined on with `.` dropped and `..` applied.
pub fn resolve(path: &Path) -> PathBuf {
    if let Ok(p) = std::fs::canonicalize(path) {
        return p;
    }
    let abs = if path.is_absolute() {
        path.to_path_buf()
    } else {
        std::env::current_dir()
            .unwrap_or_else(|_| PathBuf::from("/"))
            .join(path)
    };
    // The deepest ancestor that exists; the rest is applied lexically (it has no links).
    let comps: Vec<Component> = abs.components().collect();
    for k in (0..comps.len()).rev() {
        let head: PathBuf = comps[..k].iter().collect();
        if let Ok(mut p) = std::fs::canonicalize(&head) {
            for c in &comps[k..] {
                match c {
                    Component::CurDir => {}
                    Component::ParentDir => {
                        p.pop();
                    }
                    c => p.push(c),
                }
            }
            return p;
        }
    }
    abs
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_that_do_not_exist_resolve_through_their_existing_ancestor() {
        let d = tempfile::tempdir().unwrap();
        let root = std::fs::canonicalize(d.path()).unwrap();
        std::fs::create_dir(root.join("a")).unwrap();
        assert_eq!(resolve(&d.path().join("a/x.png")), root.join("a/x.png"));
        assert_eq!(
            resolve(&d.path().join("a/new/../b/./x.png")),
            root.join("a/b/x.png")
        );
    }

    #[test]
    fn an_output_inside_an_input_directory_or_equal_to_an_input_file_is_refused() {
        let d = tempfile::tempdir().unwrap();
        let root = d.path().join("kitti");
        std::fs::create_dir_all(root.join("poses")).unwrap();
        let gt = d.path().join("gt.txt");
        std::fs::write(&gt, "x").unwrap();
        let mut p = Paths::new();
        p.input("--kitti", Some(&root)).input("--gt", Some(&gt));
        let e = p.dir("--out", &root.join("poses"), &["00.txt"]).err();
        let e = e.unwrap().to_string();
        assert!(
            e.contains("inside the input directory") && e.contains("--kitti"),
            "{e}"
        );
        let e = p.file("--plot", &gt).err().unwrap().to_string();
        assert!(e.contains("is the input file") && e.contains("--gt"), "{e}");
        p.dir("--out", &d.path().join("out"), &["00.txt"]).unwrap();
        let e = p.file("--plot", &d.path().join("out/00.txt")).err();
        assert!(e.unwrap().to_string().contains("also the output"));
    }
}
