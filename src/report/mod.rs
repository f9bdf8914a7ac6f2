//! `report`: the paper's results regenerated from a user's own runs: Table I, the reward and
//! loss curves (Figures 2, 4, 5), the first-layer weight images (Figure 3) and the win rates,
//! with the paper's numbers beside them in `report.md`.
//!
//! Each section has its module: `statistics` (Table I), `curves`, `weights` (Figure 3),
//! `win_rates`, `markdown` (the rest of `report.md`), and `runs` finds what to report on.

mod curves;
mod markdown;
mod runs;
mod statistics;
mod weights;
mod win_rates;

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{Context, Result};
use model::Policy;

use crate::backend::{self, Compute};

pub use statistics::{smooth, summarize, Summary};
pub use weights::structure;

/// Options of `report`.
pub struct ReportOptions {
    /// Games per agent for the win rate, when no evaluation is saved.
    pub games: u64,
    pub seed: u64,
    pub threads: usize,
    /// Evaluate again even if an evaluation of the current model is saved.
    pub fresh_eval: bool,
}

/// Writes the report of the runs at `target`; returns the report folder.
pub fn write_report(target: &str, options: &ReportOptions) -> Result<PathBuf> {
    let (root, runs) = runs::find_runs(target)?;
    let out = root.join("report");
    std::fs::create_dir_all(&out).with_context(|| format!("could not create {}", out.display()))?;
    weights::remove_old_images(&out)?;
    curves::register_font()?;

    let mut md = String::new();
    markdown::write_header(&mut md, &root)?;
    statistics::write_table_i(&mut md, &runs, &out)?;
    curves::write_learning_curves(&mut md, &runs, &out)?;
    curves::write_training_win_rates(&mut md, &runs, &out)?;
    markdown::write_progress_table(&mut md, &runs)?;

    // Figure 3 and the win rates need the models.
    weights::write_intro(&mut md)?;
    let mut win_rows = Vec::new();
    for run in &runs {
        let policy = match Policy::<Compute>::load(&run.dir, &backend::device()) {
            Ok(p) => p.snapshot(),
            Err(e) => {
                writeln!(md, "{}: no model to draw or evaluate ({e}).\n", run.name)?;
                continue;
            }
        };
        weights::write_run_weights(&mut md, run, &policy, &out)?;
        win_rows.push((run, win_rates::win_rate(run, &policy, options)?));
    }
    win_rates::write_win_rate_table(&mut md, &win_rows)?;
    markdown::save(&md, &out)?;
    Ok(out)
}
