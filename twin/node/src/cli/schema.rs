//! `laser schema`: the JSON Schemas of the bus payloads.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use laser_bus::schema;
use laser_kit::outln;

/// Arguments of `laser schema`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Schema names (`laser.TwinState`) or keys (`laser/gm6/twin/state`);
    /// all names are listed when left out.
    pub which: Vec<String>,
    /// Write every schema to DIR/<name>.json instead.
    #[arg(long, value_name = "DIR", conflicts_with = "which")]
    pub write: Option<PathBuf>,
}

/// Runs `laser schema`.
pub fn run(args: &Args) -> Result<()> {
    let all = schema::all();
    if let Some(dir) = &args.write {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        for s in &all {
            let path = dir.join(format!("{}.json", s.name));
            std::fs::write(&path, format!("{}\n", s.json))
                .with_context(|| format!("cannot write {}", path.display()))?;
        }
        return Ok(());
    }
    if args.which.is_empty() {
        for s in &all {
            outln!("{}", s.name)?;
        }
        return Ok(());
    }
    for which in &args.which {
        let found = all
            .iter()
            .find(|s| s.name == which)
            .cloned()
            .or_else(|| schema::for_key(which));
        match found {
            Some(s) => outln!("{}", s.json)?,
            None => bail!("no schema named or published on `{which}` (see `laser schema`)"),
        }
    }
    Ok(())
}
