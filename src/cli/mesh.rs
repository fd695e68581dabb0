//! `scene2nerf mesh` (being written; see its issue).

#[derive(clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`mesh` is not built yet")
}
