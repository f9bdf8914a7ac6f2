//! `import --from FILE --config config.json --out DIR`: a PyTorch state dict (safetensors or
//! `.pt`) as a run directory that `eval`, `record` and `report` read like any other.

use std::path::PathBuf;

use anyhow::{bail, Result};
use pixel_perfect::export::import;

#[derive(clap::Args)]
pub struct Args {
    /// The state dict: a .safetensors file, or a .pt/.pth file saved by `torch.save`.
    #[arg(long, value_name = "FILE")]
    from: PathBuf,
    /// The exported-style config.json describing the network (see docs/exporting.md)
    /// [default: the config.json beside --from].
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// The run directory to write.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

pub fn run(args: Args) -> Result<()> {
    let config = args.config.clone().unwrap_or_else(|| {
        args.from
            .parent()
            .unwrap_or(std::path::Path::new("."))
            .join("config.json")
    });
    if args.out.join("model.mpk").exists() || args.out.join("metrics.csv").exists() {
        bail!(
            "{} already holds a run: give a new folder for the imported policy",
            args.out.display()
        );
    }
    let imported = import(&args.from, &config, &args.out)?;
    println!(
        "{}: the {} network on the {} observation, actions {}; try `pixel-perfect eval --model {}`",
        args.out.display(),
        serde_json::to_value(imported.network)?
            .as_str()
            .unwrap_or("?"),
        serde_json::to_value(imported.observation)?
            .as_str()
            .unwrap_or("?"),
        imported.actions.join(", "),
        args.out.display()
    );
    Ok(())
}
