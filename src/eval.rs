//! Evaluation: how often a trained policy wins whole games of Pong, and its mean score over
//! them (points for minus points against, the field's measure of Pong).

use std::sync::atomic::{AtomicU64, Ordering};

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use model::{ConvPolicy, Policy, PolicyError, PolicyWeights};
use pong_env::{ActionSet, GameRules, Observation, ObservationKind, Pong, PongConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::backend::{self, Compute};
use crate::config::TrainingConfig;
use crate::conv::ConvSampler;
use crate::run_dir::CONFIG_FILE;

use crate::play::{
    episode_seeds, sample_trajectory, ActionChoice, EmulatorThreads, GamePolicy, Keep,
};

/// A policy saved by a run: the paper's network, or the convolutional one.
pub enum SavedPolicy {
    Mlp(PolicyWeights),
    /// Boxed: a Burn module is kilobytes of parameter handles.
    Conv(Box<ConvSampler<Compute>>),
}

impl SavedPolicy {
    /// The policy saved at `path` (a record, or a folder holding `model.mpk`), of whichever
    /// network its config beside it describes.
    pub fn load(path: &Path) -> Result<Self> {
        if let Some((weights, config)) = crate::export::portable_files(path, None) {
            return Self::load_portable(&weights, &config);
        }
        match Self::load_record(path) {
            Err(PolicyError::Missing { .. }) => anyhow::bail!(
                "no model at {}: {}; give a record (.mpk) saved by this program, a run \
                 directory holding model.mpk, or an exported folder holding model.safetensors \
                 and config.json (or a .safetensors or .pt file with config.json beside it)",
                path.display(),
                if path.exists() {
                    "it holds none of these"
                } else {
                    "no such file or folder"
                }
            ),
            loaded => Ok(loaded?),
        }
    }

    /// The policy of a state dict (an exported `model.safetensors`, or PyTorch's `.pt`) with
    /// the exported `config.json` that describes it.
    pub fn load_portable(weights: &Path, config: &Path) -> Result<Self> {
        use crate::export::{PortableConfig, PortablePolicy};
        if !config.is_file() {
            anyhow::bail!(
                "{} has no config.json beside it: an exported policy's weights need the \
                 config.json `export` wrote with them",
                weights.display()
            );
        }
        let config = PortableConfig::read(config)?;
        Ok(match PortablePolicy::load_state_dict(weights, &config)? {
            PortablePolicy::Mlp { policy, .. } => Self::Mlp(policy.weights()),
            PortablePolicy::Conv(network) => Self::Conv(Box::new(ConvSampler::new(*network))),
        })
    }

    /// The policy of a Burn record saved by a run.
    fn load_record(path: &Path) -> Result<Self, PolicyError> {
        let device = backend::device();
        let config = model::record_stem(path).with_extension("json");
        let conv = std::fs::read_to_string(&config).is_ok_and(|text| text.contains("\"side\""));
        Ok(if conv {
            Self::Conv(Box::new(ConvSampler::new(ConvPolicy::load(path, &device)?)))
        } else {
            Self::Mlp(Policy::<Compute>::load(path, &device)?.weights())
        })
    }

    /// Whichever network it holds, as what plays games.
    fn game(&self) -> &(dyn GamePolicy + Sync) {
        match self {
            Self::Mlp(policy) => policy,
            Self::Conv(sampler) => sampler.as_ref(),
        }
    }
}

impl GamePolicy for SavedPolicy {
    fn num_actions(&self) -> usize {
        self.game().num_actions()
    }

    fn input_size(&self) -> usize {
        self.game().input_size()
    }

    fn kept_hidden(&self) -> usize {
        self.game().kept_hidden()
    }

    fn forward(&self, observation: &Observation, hidden: &mut [f32], probabilities: &mut [f32]) {
        self.game().forward(observation, hidden, probabilities);
    }
}

/// The folder a model path names: a run directory itself, or the folder of a record.
pub fn model_folder(path: &Path) -> &Path {
    if path.is_dir() {
        path
    } else {
        path.parent().unwrap_or(Path::new("."))
    }
}

/// The `config.json` that describes the model at `path` (a record, a run directory or an
/// exported folder): beside it, or two folders up for a checkpoint's. `None` when there is
/// none (a record copied elsewhere).
pub fn config_beside(path: &Path) -> Option<PathBuf> {
    let folder = model_folder(path);
    [
        folder.join(CONFIG_FILE),
        folder.join("../..").join(CONFIG_FILE),
    ]
    .into_iter()
    .find(|candidate| candidate.is_file())
}

/// The rules the model at `path` (as `eval --model` takes it) was trained under, from its
/// run's or its export's `config.json` (see [`config_beside`]).
pub fn rules_of_model(path: &Path) -> Result<Option<(GameRules, PathBuf)>> {
    let Some(config) = config_beside(path) else {
        return Ok(None);
    };
    let rules = if crate::export::PortableConfig::is_portable(&config) {
        crate::export::PortableConfig::read(&config)?.rules
    } else {
        TrainingConfig::read(&config)?.rules()
    };
    Ok(Some((rules, config)))
}

/// What `eval` reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    /// The rules the games were played under.
    #[serde(flatten)]
    pub rules: GameRules,
    pub games: u64,
    /// Games where the agent reached 21 points.
    pub wins: u64,
    /// Games where the computer reached 21 points.
    pub losses: u64,
    pub win_rate: f64,
    /// 95% Wilson score interval of the win rate.
    pub win_rate_low: f64,
    pub win_rate_high: f64,
    pub mean_points_for: f64,
    pub mean_points_against: f64,
    /// Points for minus points against, averaged over the games: the score Pong is reported
    /// by, in [-21, 21].
    pub mean_score: f64,
    /// 95% Student-t interval of the mean score (see [`mean_score`]).
    pub mean_score_low: f64,
    pub mean_score_high: f64,
    /// Emulator frames played.
    pub frames: u64,
    /// Games whose first point was lost; points that followed a lost point in the same game,
    /// and how many of them were lost too; likewise after a won point. Where the lost points
    /// fall shows where a policy plays badly: the game's opening serve, the rally after a
    /// lost point.
    #[serde(flatten)]
    pub streaks: PointStreaks,
}

/// How a game's points follow one another: its first point, and each point after it counted
/// by how the point before it went. (Evaluations saved before these were counted read them as
/// zeros.)
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct PointStreaks {
    pub first_points_lost: u64,
    pub points_after_lost: u64,
    pub lost_after_lost: u64,
    pub points_after_won: u64,
    pub lost_after_won: u64,
}

impl PointStreaks {
    /// The streaks of one game from its rewards in order (+1 a point won, -1 a point lost,
    /// 0 no point).
    pub fn of_game(rewards: &[f32]) -> Self {
        let mut streaks = Self::default();
        let points = rewards.iter().filter(|&&r| r != 0.0).map(|&r| r < 0.0);
        let lost: Vec<bool> = points.collect();
        streaks.first_points_lost = u64::from(lost.first() == Some(&true));
        for pair in lost.windows(2) {
            let (before, now) = (pair[0], pair[1]);
            if before {
                streaks.points_after_lost += 1;
                streaks.lost_after_lost += u64::from(now);
            } else {
                streaks.points_after_won += 1;
                streaks.lost_after_won += u64::from(now);
            }
        }
        streaks
    }

    fn add(self, other: Self) -> Self {
        Self {
            first_points_lost: self.first_points_lost + other.first_points_lost,
            points_after_lost: self.points_after_lost + other.points_after_lost,
            lost_after_lost: self.lost_after_lost + other.lost_after_lost,
            points_after_won: self.points_after_won + other.points_after_won,
            lost_after_won: self.lost_after_won + other.lost_after_won,
        }
    }
}

/// The 95% Wilson score interval of `successes` out of `n`.
pub fn wilson_interval(successes: u64, n: u64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    const Z: f64 = 1.959_963_984_540_054;
    let n = n as f64;
    let p = successes as f64 / n;
    let z2 = Z * Z;
    let denominator = 1.0 + z2 / n;
    let centre = (p + z2 / (2.0 * n)) / denominator;
    let half = Z * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt() / denominator;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// The most a side can lead by at the end of a game: a game ends when one side reaches 21.
pub const MAX_SCORE: f64 = 21.0;

/// The mean of the games' scores and its 95% confidence interval.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeanScore {
    pub mean: f64,
    pub low: f64,
    pub high: f64,
}

/// The mean of `scores` (each a game's points for minus points against) and its 95% Student-t
/// interval: mean +- t(0.975, n - 1) s / sqrt(n), s the sample standard deviation, clamped to
/// the possible scores [-21, 21]. The t interval is the usual one for a mean of bounded values
/// at the tens of games evaluated here, where the bootstrap's intervals are too narrow. With
/// one game (or none) the spread is unknown and the interval is every possible score; when
/// every game has the same score it is that score alone, as the t interval (and a bootstrap)
/// makes it. The sums are of whole points, so the result does not depend on the games' order.
pub fn mean_score(scores: &[i64]) -> MeanScore {
    let n = scores.len() as i128;
    let sum: i128 = scores.iter().map(|&s| s as i128).sum();
    let mean = if n == 0 { 0.0 } else { sum as f64 / n as f64 };
    if n < 2 {
        return MeanScore {
            mean,
            low: -MAX_SCORE,
            high: MAX_SCORE,
        };
    }
    let squares: i128 = scores.iter().map(|&s| (s as i128) * (s as i128)).sum();
    // n (n - 1) s^2 = n sum(x^2) - sum(x)^2, exactly, in whole numbers.
    let variance = (n * squares - sum * sum) as f64 / (n * (n - 1)) as f64;
    let half = student_t_975(n as u64 - 1) * (variance / n as f64).sqrt();
    MeanScore {
        mean,
        low: (mean - half).max(-MAX_SCORE),
        high: (mean + half).min(MAX_SCORE),
    }
}

/// The 97.5% quantile of Student's t distribution with `df` (at least 1) degrees of freedom:
/// the t at which P(|T| < t) = 0.95, found by bisection on the exact distribution function.
pub fn student_t_975(df: u64) -> f64 {
    const Z: f64 = 1.959_963_984_540_054;
    if df > 100_000 {
        // Two terms of the expansion in 1 / df (Cornish-Fisher): within 1e-11 of the exact
        // value here, where the sums below would take df / 2 terms per step.
        let df = df as f64;
        return Z
            + (Z.powi(3) + Z) / (4.0 * df)
            + (5.0 * Z.powi(5) + 16.0 * Z.powi(3) + 3.0 * Z) / (96.0 * df * df);
    }
    let df = df.max(1);
    // In theta = atan(t / sqrt(df)), P(|T| < t) rises from 0 at theta = 0 to 1 at pi / 2.
    let (mut low, mut high) = (0.0, std::f64::consts::FRAC_PI_2);
    for _ in 0..100 {
        let middle = 0.5 * (low + high);
        if t_central_probability(middle, df) < 0.95 {
            low = middle;
        } else {
            high = middle;
        }
    }
    (df as f64).sqrt() * (0.5 * (low + high)).tan()
}

/// P(|T| < sqrt(df) tan(theta)) for Student's t with `df` degrees of freedom, by Abramowitz
/// and Stegun's sums 26.7.3 (df odd) and 26.7.4 (df even).
fn t_central_probability(theta: f64, df: u64) -> f64 {
    let (sin, cos) = theta.sin_cos();
    let cos2 = cos * cos;
    if df % 2 == 1 {
        // (2 / pi) (theta + sin cos (1 + 2/3 cos^2 + 2.4/3.5 cos^4 + ... to cos^(df-3))).
        let series = if df == 1 {
            0.0
        } else {
            sin * cos * cosine_series(cos2, (df - 3) / 2, |k| (2 * k) as f64 / (2 * k + 1) as f64)
        };
        std::f64::consts::FRAC_2_PI * (theta + series)
    } else {
        // sin (1 + 1/2 cos^2 + 1.3/2.4 cos^4 + ... to cos^(df-2)).
        sin * cosine_series(cos2, (df - 2) / 2, |k| (2 * k - 1) as f64 / (2 * k) as f64)
    }
}

/// 1 + the `terms` terms after it, each the one before times `cos2` and `ratio(k)`.
fn cosine_series(cos2: f64, terms: u64, ratio: fn(u64) -> f64) -> f64 {
    let (mut term, mut sum) = (1.0, 1.0);
    for k in 1..=terms {
        term *= cos2 * ratio(k);
        sum += term;
    }
    sum
}

/// The action set a policy with `num_actions` outputs plays with.
pub fn action_set_for(num_actions: usize) -> Result<ActionSet> {
    ActionSet::ALL
        .into_iter()
        .find(|set| set.ale_actions().len() == num_actions)
        .with_context(|| {
            format!(
                "the policy has {num_actions} actions; Pong is played with 2 (the paper's), 3 \
                 (and NOOP) or 6 (the minimal set)"
            )
        })
}

/// What a policy with `inputs` inputs was trained to see.
pub fn observation_for(inputs: usize) -> Result<ObservationKind> {
    [
        ObservationKind::Frame,
        ObservationKind::Difference,
        ObservationKind::FrameAndDifference,
        ObservationKind::FrameDifferenceAndAction,
        ObservationKind::Atari,
    ]
    .into_iter()
    .find(|kind| kind.size() == inputs)
    .with_context(|| {
        format!(
            "the policy has {inputs} inputs; Pong's observations have 6400 (a frame), 12800 \
             (a frame difference), 19200 (a frame and its difference), 19218 (and the previous action) \
             or 28224 (4 x 84 x 84 pixels)"
        )
    })
}

/// A game's points for and against, its frames, and how its points followed one another.
type Outcome = (u32, u32, u64, PointStreaks);

/// Plays `games` whole games with `policy` under `rules` on `threads` emulators (one per
/// thread). Game `i` is seeded from `seed` and `i` alone, so the result does not depend on the
/// thread count.
pub fn evaluate(
    policy: &(impl GamePolicy + Sync + ?Sized),
    rules: GameRules,
    games: u64,
    seed: u64,
    choice: ActionChoice,
    threads: usize,
) -> Result<Evaluation> {
    let config = PongConfig {
        rules,
        action_set: action_set_for(policy.num_actions())?,
        observation: observation_for(policy.input_size())?,
        ..PongConfig::default()
    };
    // Each thread plays the next game not yet taken until none are left.
    let next = AtomicU64::new(0);
    let play_games = |env: &mut Pong, ()| -> Result<Vec<Outcome>> {
        let mut outcomes = Vec::new();
        loop {
            let game = next.fetch_add(1, Ordering::Relaxed);
            if game >= games {
                return Ok(outcomes);
            }
            let (sampling_seed, env_seed) = episode_seeds(seed, game);
            let mut rng = ChaCha8Rng::seed_from_u64(sampling_seed);
            let game =
                sample_trajectory(env, policy, choice, &mut rng, Some(env_seed), Keep::Outcome)?;
            let info = game.info;
            outcomes.push((
                info.agent_points,
                info.computer_points,
                info.episode_frames,
                PointStreaks::of_game(&game.rewards),
            ));
        }
    };
    let count = threads.clamp(1, games.max(1) as usize);
    let outcomes: Vec<Outcome> = std::thread::scope(|scope| {
        let make = |_| Ok(Pong::new(config.clone())?);
        EmulatorThreads::start(scope, count, make, play_games).run(vec![(); count])
    })?
    .into_iter()
    .flatten()
    .collect();
    let wins = outcomes.iter().filter(|o| o.0 >= 21).count() as u64;
    let losses = outcomes.iter().filter(|o| o.1 >= 21).count() as u64;
    let n = games.max(1) as f64;
    let (low, high) = wilson_interval(wins, games);
    let scores: Vec<i64> = outcomes
        .iter()
        .map(|o| i64::from(o.0) - i64::from(o.1))
        .collect();
    let score = mean_score(&scores);
    Ok(Evaluation {
        rules,
        games,
        wins,
        losses,
        win_rate: wins as f64 / n,
        win_rate_low: low,
        win_rate_high: high,
        mean_points_for: outcomes.iter().map(|o| o.0 as f64).sum::<f64>() / n,
        mean_points_against: outcomes.iter().map(|o| o.1 as f64).sum::<f64>() / n,
        mean_score: score.mean,
        mean_score_low: score.low,
        mean_score_high: score.high,
        frames: outcomes.iter().map(|o| o.2).sum(),
        streaks: outcomes
            .iter()
            .fold(PointStreaks::default(), |all, o| all.add(o.3)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn point_streaks_by_hand() {
        // Points lost, lost, won, won, lost: the first lost; after a lost point one lost (of
        // two), after a won point one lost (of two).
        let rewards = [0.0, -1.0, 0.0, -1.0, 1.0, 0.0, 0.0, 1.0, -1.0, 0.0];
        let streaks = PointStreaks::of_game(&rewards);
        let expected = PointStreaks {
            first_points_lost: 1,
            points_after_lost: 2,
            lost_after_lost: 1,
            points_after_won: 2,
            lost_after_won: 1,
        };
        assert_eq!(streaks, expected);
        assert_eq!(
            PointStreaks::of_game(&[0.0, 1.0, 0.0]),
            PointStreaks::default()
        );
        assert_eq!(
            streaks.add(PointStreaks::of_game(&[1.0, 1.0, 1.0])),
            PointStreaks {
                points_after_won: 4,
                ..expected
            }
        );
    }

    #[test]
    fn wilson_interval_by_hand() {
        // 95 of 100: p = 0.95, z = 1.96: centre 0.9370, half-width 0.0454.
        let (low, high) = wilson_interval(95, 100);
        assert!(
            (low - 0.8882).abs() < 1e-3 && (high - 0.9785).abs() < 1e-3,
            "{low} {high}"
        );
        // 0 of 10: [0, z^2 / (n + z^2)] = [0, 0.2775].
        let (low, high) = wilson_interval(0, 10);
        assert!(low == 0.0 && (high - 0.2775).abs() < 1e-3, "{high}");
        let (low, high) = wilson_interval(10, 10);
        assert!((low - 0.7225).abs() < 1e-3 && (high - 1.0).abs() < 1e-12);
    }

    fn close(a: f64, b: f64, tolerance: f64) -> bool {
        (a - b).abs() < tolerance
    }

    #[test]
    fn student_t_quantiles_match_the_tables() {
        // t(0.975, df) from the tables; df = 2 also in closed form: P(|T| < t) = t / sqrt(2 +
        // t^2) = 0.95 gives t^2 = 2 x 0.9025 / 0.0975.
        assert!(close(student_t_975(2), (1.805f64 / 0.0975).sqrt(), 1e-9));
        for (df, t) in [
            (1, 12.7062),
            (3, 3.1824),
            (4, 2.7764),
            (9, 2.2622),
            (10, 2.2281),
            (29, 2.0452),
            (99, 1.9842),
            (1000, 1.9623),
        ] {
            assert!(
                close(student_t_975(df), t, 1e-4),
                "df {df}: {}",
                student_t_975(df)
            );
        }
        // The expansion beyond 100,000 degrees of freedom meets the exact sums.
        assert!(close(student_t_975(100_000), student_t_975(100_001), 1e-9));
        assert!(student_t_975(100_001) > 1.959_963_98);
    }

    #[test]
    fn mean_score_interval_by_hand() {
        // 3, 5, 7: mean 5, sample variance (4 + 0 + 4) / 2 = 4, standard error 2 / sqrt(3) =
        // 1.1547; t(0.975, 2) = 4.3027: 5 -+ 4.9683.
        let s = mean_score(&[3, 5, 7]);
        assert!(close(s.mean, 5.0, 1e-12), "{s:?}");
        assert!(
            close(s.low, 0.0317, 1e-4) && close(s.high, 9.9683, 1e-4),
            "{s:?}"
        );
        // Ten games, -21 five times and -19 five times: mean -20, s^2 = 10 / 9, standard
        // error 1/3; t(0.975, 9) = 2.2622: -20 -+ 0.7541. The order does not matter.
        let mut scores = vec![-21; 5];
        scores.extend([-19; 5]);
        let s = mean_score(&scores);
        assert!(close(s.mean, -20.0, 1e-12), "{s:?}");
        assert!(
            close(s.low, -20.7541, 1e-4) && close(s.high, -19.2459, 1e-4),
            "{s:?}"
        );
        scores.reverse();
        assert_eq!(mean_score(&scores), s);
    }

    #[test]
    fn mean_score_interval_at_its_edges() {
        // Every game the same score: no spread, the interval is that score.
        let s = mean_score(&[-21, -21, -21]);
        assert_eq!((s.mean, s.low, s.high), (-21.0, -21.0, -21.0));
        // One game: the spread is unknown, every score is possible.
        let s = mean_score(&[6]);
        assert_eq!((s.mean, s.low, s.high), (6.0, -21.0, 21.0));
        assert_eq!(mean_score(&[]).low, -21.0);
        // 21 and -21: mean 0, standard error 21, t(0.975, 1) = 12.7: clamped to the scores.
        let s = mean_score(&[21, -21]);
        assert_eq!((s.mean, s.low, s.high), (0.0, -21.0, 21.0));
        // Clamped on one side only: 21, 21, 18: mean 20, s^2 = (1 + 1 + 4) / 2 = 3, standard
        // error sqrt(3) / sqrt(3) = 1, half width 4.3027: 15.6973 to 21 (not 24.3027).
        let s = mean_score(&[21, 21, 18]);
        assert!(close(s.mean, 20.0, 1e-12));
        assert!(close(s.low, 15.6973, 1e-4), "{s:?}");
        assert_eq!(s.high, 21.0);
    }
}
