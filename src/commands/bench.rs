//! `bench`: where training time goes, every figure beside the raw emulator.

use anyhow::{bail, Result};
use pixel_perfect::backend;
use pixel_perfect::bench;

#[derive(clap::Args)]
pub struct Args {
    /// Seconds per measurement (at least 1).
    #[arg(long, default_value_t = 5.0)]
    seconds: f64,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> Result<()> {
    if !(args.seconds >= 1.0 && args.seconds.is_finite()) {
        bail!("--seconds must be a number of seconds, at least 1 (each training figure needs whole episodes)");
    }
    let report = bench::run::<backend::Training>(args.seconds, backend::NAME, &backend::device())?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        bench::print(&report);
    }
    Ok(())
}
