//! `houghlo eval` (work in progress).

#[derive(clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`houghlo eval` is not implemented yet")
}
