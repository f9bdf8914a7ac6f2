//! `export --model PATH --out DIR`: a trained agent as a folder in the Hugging Face layout
//! (`model.safetensors`, `config.json`, a model card, `replay.gif`), or with `--record` as a
//! run's Burn record (`model.mpk`), either at half precision with `--half`.

use std::path::PathBuf;

use anyhow::{bail, Result};
use model::portable::Precision;
use pixel_perfect::export::{export, export_record, protocol_name, ExportOptions};
use pong_env::{Protocol, RulesOverride};

use super::{checked, cores, rules};

#[derive(clap::Args)]
pub struct Args {
    /// A model record (.mpk) or a run directory holding model.mpk.
    #[arg(long, value_name = "PATH")]
    model: PathBuf,
    /// The folder to write (made if missing; its files of these names are replaced).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Store the weights as 16-bit floats (half the size).
    #[arg(long)]
    half: bool,
    /// Write the model as a run's Burn record instead (model.mpk, model.json, value.mpk for a
    /// value head), which eval, record and report read as any run's; no card, no games.
    #[arg(long, conflicts_with_all = ["games", "protocols", "threads"])]
    record: bool,
    /// Games of the model card's evaluation.
    #[arg(long, default_value_t = 100)]
    games: u64,
    /// Seed of the evaluation's and the replay's games.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Emulators to run at once [default: the number of cores].
    #[arg(long)]
    threads: Option<usize>,
    /// Score it under these protocols too, each over the same games: v4 (PongNoFrameskip-v4),
    /// v5 (ALE/Pong-v5), v5-noop, comma-separated.
    #[arg(long, value_delimiter = ',', value_name = "LIST")]
    protocols: Vec<Protocol>,
    /// The rules of config.json and of the card's first evaluation [default: the run's].
    #[command(flatten)]
    rules: RulesOverride,
}

pub fn run(args: Args) -> Result<()> {
    if args.games == 0 {
        bail!("--games must be at least 1");
    }
    if args.out.is_file() {
        bail!("--out {} is a file: give a folder", args.out.display());
    }
    let precision = if args.half {
        Precision::F16
    } else {
        Precision::F32
    };
    if args.record {
        let bytes = export_record(&args.model, &args.out, precision)?;
        println!(
            "{}: model.mpk ({:.1} MB, {precision:?}), model.json",
            args.out.display(),
            bytes as f64 / 1e6
        );
        return Ok(());
    }
    let overrides = checked(args.rules)?;
    let (rules, _) = rules(overrides, &args.model)?;
    let options = ExportOptions {
        precision,
        rules,
        protocols: args.protocols,
        games: args.games,
        seed: args.seed,
        threads: args.threads.unwrap_or_else(cores),
    };
    let exported = export(&args.model, &args.out, &options)?;
    println!(
        "{}: model.safetensors ({:.1} MB, {:?}), config.json, README.md, replay.gif",
        args.out.display(),
        exported.safetensors_bytes as f64 / 1e6,
        exported.config.precision
    );
    for (rules, e) in &exported.evaluations {
        println!(
            "{}: mean score {:+.2} (95% CI {:+.2} to {:+.2}), {:.0}% wins over {} games",
            protocol_name(rules),
            e.mean_score,
            e.mean_score_low,
            e.mean_score_high,
            100.0 * e.win_rate,
            e.games
        );
    }
    Ok(())
}
