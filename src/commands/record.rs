//! `record --model PATH --out FILE.gif`: a GIF of a trained agent playing.

use std::path::PathBuf;

use anyhow::{bail, Result};
use pixel_perfect::eval::SavedPolicy;
use pixel_perfect::video::{record, RecordOptions};
use pong_env::RulesOverride;

use super::{action_choice, checked, rules};

#[derive(clap::Args)]
pub struct Args {
    /// A model record (.mpk), a run directory holding model.mpk, or an exported folder or
    /// .safetensors file (with its config.json beside it).
    #[arg(long, value_name = "PATH")]
    model: PathBuf,
    /// The GIF to write.
    #[arg(long, value_name = "FILE.gif")]
    out: PathBuf,
    /// Games to play.
    #[arg(long, default_value_t = 1)]
    games: u64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Take the most likely action instead of sampling.
    #[arg(long)]
    greedy: bool,
    /// Pixels per screen pixel.
    #[arg(long, default_value_t = 2)]
    scale: u16,
    /// Keep one step in N (a step is 4 frames): 2 halves the file.
    #[arg(long, default_value_t = 1)]
    stride: u32,
    /// Stop after this many steps in all.
    #[arg(long, default_value_t = 6000)]
    max_steps: u64,
    #[command(flatten)]
    rules: RulesOverride,
}

pub fn run(args: Args) -> Result<()> {
    if args.games == 0 || args.scale == 0 || args.stride == 0 || args.max_steps == 0 {
        bail!("--games, --scale, --stride and --max-steps must be at least 1");
    }
    if args.scale > 8 {
        bail!("--scale must be at most 8");
    }
    if args.out.extension().is_none_or(|e| e != "gif") {
        bail!("--out must name a .gif file (got {})", args.out.display());
    }
    let overrides = checked(args.rules)?;
    let policy = SavedPolicy::load(&args.model)?;
    let (rules, _) = rules(overrides, &args.model)?;
    let options = RecordOptions {
        rules,
        games: args.games,
        seed: args.seed,
        choice: action_choice(args.greedy),
        scale: args.scale,
        stride: args.stride,
        max_steps: args.max_steps,
    };
    let r = record(&policy, &args.out, &options)?;
    println!(
        "{}: {} frames of {} x {}, {:.1} MB",
        args.out.display(),
        r.frames,
        r.width,
        r.height,
        r.bytes as f64 / 1e6
    );
    Ok(())
}
