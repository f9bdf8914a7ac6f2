//! `list`: the experiments available, with their descriptions.

use anyhow::Result;
use pixel_perfect::experiment;

use super::experiments_dir;

pub fn run() -> Result<()> {
    let names = experiment::available(experiments_dir());
    // Wide enough for the longest name, and at least the 10 columns it always had.
    let width = names.iter().map(String::len).max().unwrap_or(0).max(10);
    for name in names {
        let e = experiment::load(&name, experiments_dir())?;
        println!("{name:width$} {}", e.description);
    }
    Ok(())
}
