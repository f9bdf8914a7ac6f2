//! Statistics of a series, the smoothing of the curves, and Table I: the loss and total reward
//! of every run beside the paper's values.

use crate::files::write_atomically;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;
use serde::Serialize;

use super::runs::AgentRun;

/// Mean, sample variance (dividing by n - 1, as the paper), standard deviation and standard
/// error of the mean (std / sqrt(n)) of a series.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Summary {
    pub n: usize,
    pub mean: f64,
    pub variance: f64,
    pub std: f64,
    pub sem: f64,
}

pub fn summarize(values: &[f64]) -> Summary {
    let n = values.len();
    let mean = values.iter().sum::<f64>() / n.max(1) as f64;
    let variance = if n > 1 {
        values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64
    } else {
        0.0
    };
    let std = variance.sqrt();
    Summary {
        n,
        mean,
        variance,
        std,
        sem: std / (n.max(1) as f64).sqrt(),
    }
}

/// The trailing mean over `window` values (over fewer at the start), as the paper's curves.
pub fn smooth(values: &[f64], window: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(values.len());
    let mut sum = 0.0;
    for (i, v) in values.iter().enumerate() {
        sum += v;
        if i >= window {
            sum -= values[i - window];
        }
        out.push(sum / (i + 1).min(window) as f64);
    }
    out
}

/// The paper's Table I: (agent, loss mean, variance, std, SEM, reward mean, variance, std, SEM).
const PAPER_TABLE_I: [(&str, [f64; 4], [f64; 4]); 3] = [
    (
        "agent1",
        [-130.51, 64041.91, 253.07, 1.79],
        [-3.95, 21.45, 4.63, 0.03],
    ),
    (
        "agent2",
        [-231.95, 165097.00, 406.32, 2.87],
        [-3.54, 119.93, 10.95, 0.08],
    ),
    (
        "agent3",
        [-9.52, 263.11, 16.22, 0.11],
        [0.19, 80.65, 8.98, 0.06],
    ),
];

/// The two metrics of Table I.
pub(super) const METRICS: [&str; 2] = ["loss", "total reward"];

/// The values of `metric` (one of `METRICS`) over `run`'s episodes.
pub(super) fn metric_values(run: &AgentRun, metric: &str) -> Vec<f64> {
    run.metrics
        .iter()
        .map(|r| {
            if metric == "loss" {
                r.loss as f64
            } else {
                r.total_reward as f64
            }
        })
        .collect()
}

/// Writes Table I into `md` and, as `table1.json`, into `out`: the loss and total reward of
/// every run over all its episodes, beside the paper's values for an agent of the same name.
pub(super) fn write_table_i(md: &mut String, runs: &[AgentRun], out: &Path) -> Result<()> {
    writeln!(md, "## Table I\n")?;
    writeln!(md, "| agent | metric | episodes | mean | variance | std | SEM | paper: mean | variance | std | SEM |")?;
    writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|")?;
    let mut table = Vec::new();
    for metric in METRICS {
        for run in runs {
            let s = summarize(&metric_values(run, metric));
            writeln!(
                md,
                "| {} | {metric} | {} | {:.2} | {:.2} | {:.2} | {:.2} {} |",
                run.name,
                s.n,
                s.mean,
                s.variance,
                s.std,
                s.sem,
                paper_columns(&run.name, metric)
            )?;
            table.push((run.name.clone(), metric, s));
        }
    }
    let path = out.join("table1.json");
    write_atomically(&path, serde_json::to_string_pretty(&table)?.as_bytes())
}

/// The paper's mean, variance, std and SEM of `agent`'s `metric`, if the paper has the agent.
pub(super) fn paper_values(agent: &str, metric: &str) -> Option<[f64; 4]> {
    PAPER_TABLE_I
        .iter()
        .find(|(a, _, _)| *a == agent)
        .map(|(_, loss, reward)| if metric == "loss" { *loss } else { *reward })
}

/// A cell of Table I beside the paper's: `ours (paper, +x.x%)`, the difference relative to
/// the paper's magnitude (so a negative one is lower, whatever the sign of the values).
pub(super) fn against_paper(ours: f64, paper: f64) -> String {
    format!(
        "{ours:.2} ({paper:.2}, {:+.1}%)",
        100.0 * (ours - paper) / paper.abs()
    )
}

/// The paper's columns of Table I for `agent`'s `metric`, dashes if the paper has no such agent.
pub(super) fn paper_columns(agent: &str, metric: &str) -> String {
    paper_values(agent, metric).map_or("| - | - | - | -".to_string(), |p| {
        format!("| {:.2} | {:.2} | {:.2} | {:.2}", p[0], p[1], p[2], p[3])
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_by_hand() {
        // 2, 4, 4, 4, 5, 5, 7, 9: mean 5, squared deviations sum to 32, sample variance 32/7.
        let s = summarize(&[2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]);
        assert_eq!(s.n, 8);
        assert!((s.mean - 5.0).abs() < 1e-12);
        assert!((s.variance - 32.0 / 7.0).abs() < 1e-12);
        assert!((s.std - (32.0f64 / 7.0).sqrt()).abs() < 1e-12);
        assert!((s.sem - (32.0f64 / 7.0).sqrt() / 8f64.sqrt()).abs() < 1e-12);
        assert_eq!(summarize(&[3.0]).variance, 0.0);
    }

    #[test]
    fn smoothing_is_a_trailing_mean() {
        assert_eq!(smooth(&[1.0, 3.0, 5.0, 7.0], 2), vec![1.0, 2.0, 4.0, 6.0]);
        assert_eq!(smooth(&[1.0, 3.0, 5.0], 100), vec![1.0, 2.0, 3.0]);
    }

    #[test]
    fn a_difference_from_the_paper_is_relative_to_its_magnitude() {
        // (-155.18 + 130.51) / 130.51 = -18.90%: lower, though both are negative.
        assert_eq!(against_paper(-155.18, -130.51), "-155.18 (-130.51, -18.9%)");
        assert_eq!(against_paper(21.45 * 1.1, 21.45), "23.60 (21.45, +10.0%)");
    }
}
