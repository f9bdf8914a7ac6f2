//! `report`: the paper's results regenerated from a user's own runs: Table I, the reward and
//! loss curves (Figures 2, 4, 5), the first-layer weight images (Figure 3) and the win rates,
//! with the paper's numbers beside them in `report.md`.
//!
//! Each section has its module: `statistics` (Table I), `curves`, `weights` (Figure 3),
//! `win_rates` (whole games), `episode_wins` (the training episodes won, the paper's measure
//! most likely), `milestones` (times to the targets, snapshots evaluated at the same training
//! times), `markdown` (the rest of `report.md`), and `runs` finds what to report on. A
//! sweep (`DIR/<agent>/seed-<S>/`) gets its own report (`sweep`, `sweep_curves`), made with
//! the statistics across seeds in `seeds`.

mod conclusions;
mod curves;
mod episode_wins;
mod markdown;
mod milestones;
mod protocols;
mod runs;
mod seeds;
mod statistics;
mod sweep;
mod sweep_curves;
mod weights;
mod win_rates;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use crate::eval::SavedPolicy;
use crate::files::write_atomically;
use pong_env::{Protocol, RulesOverride};

pub use statistics::{smooth, summarize, Summary};
pub use weights::structure;
pub use win_rates::model_digest;

/// Options of `report`.
pub struct ReportOptions {
    /// Games per agent for the win rate, when no evaluation is saved.
    pub games: u64,
    pub seed: u64,
    pub threads: usize,
    /// Evaluate again even if an evaluation of the current model is saved.
    pub fresh_eval: bool,
    /// The rules of the evaluations in place of each run's own; a report under other rules
    /// than the runs' goes to a folder of its own (`report-sticky-0`, say).
    pub rules: RulesOverride,
    /// Protocols to score every model under besides (`--protocols`), each over the same games.
    pub protocols: Vec<Protocol>,
}

/// Writes the report of the runs, or of the sweep, at `target`; returns the report folder.
pub fn write_report(target: &str, options: &ReportOptions) -> Result<PathBuf> {
    let found = runs::find(target)?;
    let root = match &found {
        runs::Found::Runs(root, _) | runs::Found::Sweep(root, ..) => root,
        runs::Found::Model(run) => &run.dir,
    };
    let out = root.join(format!("report{}", options.rules.suffix()));
    std::fs::create_dir_all(&out).with_context(|| format!("could not create {}", out.display()))?;
    weights::remove_old_images(&out)?;
    curves::register_font()?;
    match &found {
        runs::Found::Runs(root, runs) => write_runs_report(root, runs, &out, options)?,
        runs::Found::Sweep(root, agents, left_out) => {
            sweep::write_sweep_report(root, agents, left_out, &out, options)?
        }
        runs::Found::Model(run) => write_model_report(run, &out, options)?,
    }
    Ok(out)
}

/// The report of a run or a folder of runs, into `out`.
fn write_runs_report(
    root: &Path,
    runs: &[runs::AgentRun],
    out: &Path,
    options: &ReportOptions,
) -> Result<()> {
    let mut md = String::new();
    markdown::write_header(&mut md, root, &options.rules)?;
    statistics::write_table_i(&mut md, runs, out)?;
    curves::write_learning_curves(&mut md, runs, out)?;
    curves::write_training_evaluations(&mut md, runs, out)?;
    markdown::write_progress_table(&mut md, runs)?;

    // Figure 3 and the win rates need the models.
    weights::write_intro(&mut md)?;
    let mut win_rows = Vec::new();
    for run in runs {
        let policy = match SavedPolicy::load(&run.dir) {
            Ok(p) => p,
            Err(e) => {
                writeln!(md, "{}: no model to draw or evaluate ({e}).\n", run.name)?;
                continue;
            }
        };
        weights::write_policy_weights(&mut md, run, &policy, out)?;
        win_rows.push((run, win_rates::win_rate(run, &policy, options)?));
    }
    win_rates::write_win_rate_table(&mut md, &win_rows)?;
    let runs_with_models: Vec<_> = win_rows.iter().map(|(run, _)| *run).collect();
    protocols::write_runs(&mut md, &runs_with_models, out, options)?;
    let wins = episode_wins::write_runs(&mut md, runs, win_rates::paper_win_rate)?;
    let path = out.join(episode_wins::FILE);
    write_atomically(&path, serde_json::to_string_pretty(&wins)?.as_bytes())?;
    let milestone_runs: milestones::Runs =
        runs.iter().map(|r| (r.name.as_str(), None, r)).collect();
    milestones::write_milestones(&mut md, &milestone_runs, out, options)?;
    markdown::save(&md, out)
}

/// The report of a model without training logs (an imported run, an exported folder): its
/// first-layer weights and its win rate; Table I and the curves need a run's `metrics.csv`.
fn write_model_report(run: &runs::AgentRun, out: &Path, options: &ReportOptions) -> Result<()> {
    let mut md = String::new();
    markdown::write_header(&mut md, &run.dir, &options.rules)?;
    writeln!(
        md,
        "{} is a model without training logs (no metrics.csv: imported, or exported): Table I \
         and the learning curves need a run's, so this report has its weights and its games.\n",
        run.dir.display()
    )?;
    weights::write_intro(&mut md)?;
    let policy = SavedPolicy::load(&run.dir)?;
    weights::write_policy_weights(&mut md, run, &policy, out)?;
    let row = (run, win_rates::win_rate(run, &policy, options)?);
    win_rates::write_win_rate_table(&mut md, &[row])?;
    protocols::write_runs(&mut md, &[run], out, options)?;
    markdown::save(&md, out)
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use burn::config::Config as _;
    use model::{ConvPolicyConfig, Policy, PolicyConfig};

    use super::*;
    use crate::backend::{self, Compute};
    use crate::config::{Algorithm, GradientPath, Network, ObservationKind, TrainingConfig};
    use crate::run_dir::{CONFIG_FILE, METRICS_FILE, MODEL_STEM};
    use win_rates::{model_digest, SavedEvaluation};

    const METRICS: &str = "episode,steps,episode_frames,total_frames,total_reward,mean_reward_per_step,loss,agent_points,computer_points,wall_clock_s
1,100,400,400,-21.0,-0.21,-10.0,0,21,1.5
2,100,400,800,-19.0,-0.19,-20.0,2,21,3.0
";

    /// A run made by hand: two episodes, its config, a model of `observation`'s inputs (drawn
    /// from another seed than the config's, so that training seems to have changed it), and an
    /// evaluation saved for it, so that the report plays no game.
    fn make_run(dir: &Path, observation: ObservationKind) {
        std::fs::create_dir_all(dir).unwrap();
        std::fs::write(dir.join(METRICS_FILE), METRICS).unwrap();
        let config = TrainingConfig::new()
            .with_seed(1)
            .with_observation(observation);
        let config = match observation {
            ObservationKind::Atari => config
                .with_network(Network::Conv)
                .with_algorithm(Algorithm::Ppo)
                .with_gradient(GradientPath::Autodiff),
            _ => config,
        };
        config.save(dir.join(CONFIG_FILE)).unwrap();
        let device = backend::device();
        let stem = dir.join(MODEL_STEM);
        let inputs = match observation {
            ObservationKind::Frame => 6400,
            ObservationKind::Difference => 12_800,
            ObservationKind::FrameAndDifference => 19_200,
            ObservationKind::FrameDifferenceAndAction => 19_218,
            ObservationKind::Atari => {
                let network = ConvPolicyConfig::new().with_hidden_size(8);
                network.init::<Compute>(7, &device).save(&stem).unwrap();
                0
            }
        };
        if inputs > 0 {
            let policy = PolicyConfig::new().with_input_size(inputs);
            policy.init::<Compute>(7, &device).save(&stem).unwrap();
        }
        let saved = SavedEvaluation {
            model_sha256: model_digest(dir).unwrap(),
            seed: 0,
            evaluation: crate::eval::Evaluation {
                rules: pong_env::GameRules::default(),
                games: 1,
                wins: 0,
                losses: 1,
                win_rate: 0.0,
                win_rate_low: 0.0,
                win_rate_high: 0.79,
                mean_points_for: 0.0,
                mean_points_against: 21.0,
                mean_score: -21.0,
                mean_score_low: -21.0,
                mean_score_high: 21.0,
                frames: 3000,
                streaks: Default::default(),
            },
        };
        std::fs::write(
            dir.join("eval.json"),
            serde_json::to_string_pretty(&saved).unwrap(),
        )
        .unwrap();
    }

    /// Report options of one evaluation game on one thread.
    fn one_game() -> ReportOptions {
        ReportOptions {
            games: 1,
            seed: 0,
            threads: 1,
            fresh_eval: false,
            rules: RulesOverride::default(),
            protocols: Vec::new(),
        }
    }

    #[test]
    fn a_saved_evaluation_reads_back_to_the_same_bits() {
        // A report read from saved evaluations must give the numbers of the one that played
        // the games, to the last digit: these floats (17 significant digits) are ones a JSON
        // parser that is not exact returns 1 ulp off.
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("run");
        make_run(&run, ObservationKind::Frame);
        let path = run.join("eval.json");
        let mut saved: SavedEvaluation =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let floats = [
            3.9014250179947347,
            13.664149934415143,
            -12.639731689362007,
            -10.747400146849225,
        ];
        let e = &mut saved.evaluation;
        [
            e.mean_score_low,
            e.mean_score,
            e.mean_score_high,
            e.win_rate_high,
        ] = floats;
        std::fs::write(&path, serde_json::to_string_pretty(&saved).unwrap()).unwrap();
        let policy = SavedPolicy::load(&run).unwrap();
        let read =
            win_rates::evaluate_saved("run", &run, &policy, &RulesOverride::default(), &one_game())
                .unwrap();
        let e = &read.evaluation;
        let read_back = [
            e.mean_score_low,
            e.mean_score,
            e.mean_score_high,
            e.win_rate_high,
        ];
        assert_eq!(read_back.map(f64::to_bits), floats.map(f64::to_bits));
    }

    #[test]
    fn a_convolutional_run_gets_its_filters_and_their_change_drawn() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("conv");
        make_run(&run, ObservationKind::Atari);
        let options = one_game();
        let out = write_report(run.to_str().unwrap(), &options).unwrap();
        let md = std::fs::read_to_string(out.join("report.md")).unwrap();
        assert!(md.contains("32 filters of its first convolution"), "{md}");
        let network = model::ConvPolicy::<Compute>::load(&run, &backend::device()).unwrap();
        let weights: Vec<f32> = network.conv1.weight.val().into_data().to_vec().unwrap();
        for (file, expected) in [
            ("weights_conv_filters.png", weights.clone()),
            ("change_conv_filters.png", {
                // Made from seed 7, the config says 1: the change is the difference of two
                // initialisations.
                let initial = ConvPolicyConfig::new()
                    .with_hidden_size(8)
                    .init::<Compute>(1, &backend::device());
                let w0: Vec<f32> = initial.conv1.weight.val().into_data().to_vec().unwrap();
                weights.iter().zip(w0).map(|(w, w0)| w - w0).collect()
            }),
        ] {
            assert!(
                md.contains(&format!("({file})")),
                "{file} is not linked: {md}"
            );
            let drawn = image::open(out.join(file)).unwrap().to_luma8();
            assert!(drawn == weights::filter_grid(&expected, 4, 8), "{file}");
            // 8 filters a row, 4 rows; each filter 4 images of 8 x 6 pixels.
            assert_eq!(drawn.dimensions(), (8 * (4 * 49 + 4), 4 * (48 + 4)));
        }
        // Filter 0's first weight is drawn at its sign: the largest magnitude of its filter is
        // pure black or white.
        let drawn = image::open(out.join("weights_conv_filters.png"))
            .unwrap()
            .to_luma8();
        let filter0 = &weights[..256];
        let max = filter0.iter().fold(0f32, |m, w| m.max(w.abs()));
        let at = filter0.iter().position(|w| w.abs() == max).unwrap();
        let (frame, row, column) = (at / 64, at / 8 % 8, at % 8);
        let pixel = drawn.get_pixel(
            2 + frame as u32 * 49 + column as u32 * 6,
            2 + row as u32 * 6,
        )[0];
        assert_eq!(pixel, if filter0[at] > 0.0 { 255 } else { 0 });
    }

    #[test]
    fn a_difference_run_gets_images_of_every_channel() {
        let cases = [
            ("diff", ObservationKind::Difference, &["on", "off"][..]),
            (
                "both",
                ObservationKind::FrameAndDifference,
                &["frame", "on", "off"][..],
            ),
        ];
        for (name, observation, channels) in cases {
            let dir = tempfile::tempdir().unwrap();
            let run = dir.path().join(name);
            make_run(&run, observation);
            let options = one_game();
            let out = write_report(run.to_str().unwrap(), &options).unwrap();
            let md = std::fs::read_to_string(out.join("report.md")).unwrap();
            let open = |file: &str| {
                image::open(out.join(file))
                    .unwrap_or_else(|e| panic!("{file}: {e}\n{md}"))
                    .to_luma8()
            };
            let mut images = Vec::new();
            for entry in std::fs::read_dir(&out).unwrap().flatten() {
                let file = entry.file_name().into_string().unwrap();
                if file.starts_with("weights_") || file.starts_with("change_") {
                    assert!(md.contains(&format!("({file})")), "{file} is not linked");
                    images.push(file);
                }
            }
            for channel in channels {
                let grid = open(&format!("weights_{name}_all_{channel}.png"));
                assert_eq!(grid.dimensions(), (20 * 82, 10 * 82));
                let units: Vec<_> = images
                    .iter()
                    .filter(|n| n.contains("_neuron") && n.ends_with(&format!("_{channel}.png")))
                    .collect();
                assert_eq!(units.len(), 2 * 2, "two units, raw and change: {images:?}");
                for file in units {
                    assert_eq!(open(file).dimensions(), (320, 320));
                }
            }
            let n = channels.len();
            assert_eq!(images.len(), 2 * 2 * n + n, "{images:?}");
            assert!(
                md.contains("turned on") && md.contains("turned off"),
                "{md}"
            );
            assert_eq!(md.contains("`_frame`"), n == 3, "{md}");

            // Each 6,400 inputs are a channel, in the order of `channels` (the frame first,
            // then the pixels turned on, then those turned off).
            let policy = Policy::<Compute>::load(&run, &backend::device())
                .unwrap()
                .weights();
            let prefix = format!("weights_{name}_neuron");
            let file = images
                .iter()
                .find(|n| n.starts_with(&prefix) && n.ends_with("_on.png"))
                .unwrap();
            let j: usize = file[prefix.len()..file.len() - "_on.png".len()]
                .parse()
                .unwrap();
            let weights = policy.input_weights(j);
            assert_eq!(weights.len(), 6400 * n);
            for (channel, part) in channels.iter().zip(weights.chunks(6400)) {
                let drawn = open(&format!("{prefix}{j}_{channel}.png"));
                assert!(
                    drawn == weights::weight_image(part, 4),
                    "{name}: {channel} of unit {j}"
                );
            }
        }
    }
}
