//! `eval --model PATH`: how often a trained agent wins whole games, and its mean score.

use std::path::PathBuf;

use anyhow::{bail, Result};
use pixel_perfect::eval::{evaluate, SavedPolicy};
use pong_env::RulesOverride;

use super::{action_choice, checked, cores, rules};

#[derive(clap::Args)]
pub struct Args {
    /// A model record (.mpk), a run directory holding model.mpk, or an exported folder or
    /// .safetensors file (with its config.json beside it).
    #[arg(long, value_name = "PATH")]
    model: PathBuf,
    /// Games to play.
    #[arg(long, default_value_t = 100)]
    games: u64,
    /// Seed of the games (emulator and action sampling).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Take the most likely action instead of sampling from the policy.
    #[arg(long)]
    greedy: bool,
    /// Emulators to run at once [default: the number of cores].
    #[arg(long)]
    threads: Option<usize>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    rules: RulesOverride,
}

pub fn run(args: Args) -> Result<()> {
    if args.games == 0 {
        bail!("--games must be at least 1");
    }
    let overrides = checked(args.rules)?;
    let policy = SavedPolicy::load(&args.model)?;
    let (rules, rules_source) = rules(overrides, &args.model)?;
    let threads = args.threads.unwrap_or_else(cores);
    let result = evaluate(
        &policy,
        rules,
        args.games,
        args.seed,
        action_choice(args.greedy),
        threads,
    )?;
    if args.json {
        println!("{}", serde_json::to_string(&result)?);
        return Ok(());
    }
    println!("model          {}", args.model.display());
    println!("rules          {} ({rules_source})", rules.describe());
    println!("games          {}", result.games);
    println!("wins           {}", result.wins);
    println!("losses         {}", result.losses);
    println!(
        "win rate       {:.1}% (95% CI {:.1}%-{:.1}%)",
        100.0 * result.win_rate,
        100.0 * result.win_rate_low,
        100.0 * result.win_rate_high
    );
    println!(
        "mean score     {:+.1} (95% CI {:+.1} to {:+.1}, Student-t over the games)",
        result.mean_score, result.mean_score_low, result.mean_score_high
    );
    println!(
        "mean points    {:.2} for, {:.2} against",
        result.mean_points_for, result.mean_points_against
    );
    let s = result.streaks;
    println!(
        "points lost    the first in {} games, then {} after a lost point, {} after a won one",
        share(s.first_points_lost, result.games),
        share(s.lost_after_lost, s.points_after_lost),
        share(s.lost_after_won, s.points_after_won)
    );
    Ok(())
}

/// `part` of `whole` as "part of whole (percent)".
fn share(part: u64, whole: u64) -> String {
    match whole {
        0 => format!("{part} of {whole}"),
        _ => format!(
            "{part} of {whole} ({:.1}%)",
            100.0 * part as f64 / whole as f64
        ),
    }
}
