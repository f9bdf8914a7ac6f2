//! The training loop end to end: it learns an environment with a known best policy, and a
//! resumed run writes exactly the metrics of an uninterrupted one; with the paper's network and
//! with the convolutional one.

use std::path::Path;
use std::sync::atomic::AtomicBool;

use crate::common::{
    assert_resumed_from, conv_weights, train_in, train_until, without_wall_clock, Lights,
    PixelLights,
};
use burn::backend::NdArray;
use pixel_perfect::config::{GradientPath, Network, TrainingConfig};
use pixel_perfect::metrics::{read_metrics, EpisodeRecord};
use pixel_perfect::run_dir::StartMode;
use pixel_perfect::train::StopAfter;
use pong_env::{EnvError, Environment, ObservationKind, Pong};

fn run<E: Environment>(
    config: &TrainingConfig,
    make_env: &(dyn Fn() -> Result<E, EnvError> + Sync),
    out: &Path,
    mode: StartMode,
) {
    train_in(config, make_env, out, mode).unwrap();
}

/// REINFORCE with the paper's loss on the lights: 150 episodes of 20 steps, one an update.
fn lights_config() -> TrainingConfig {
    TrainingConfig::new()
        .with_episodes(150)
        .with_learning_rate(1e-2)
        .with_hidden_size(16)
        .with_gamma(0.0)
        .with_checkpoint_every(50)
}

/// The convolutional network on pixels, its gradient by Burn's autodiff.
fn conv(config: TrainingConfig) -> TrainingConfig {
    config
        .with_network(Network::Conv)
        .with_observation(ObservationKind::Atari)
        .with_gradient(GradientPath::Autodiff)
}

/// Trains `config` on the lights that `make_env` makes and checks that it learned them.
fn learns<E: Environment>(
    config: &TrainingConfig,
    make_env: &(dyn Fn() -> Result<E, EnvError> + Sync),
) {
    let dir = tempfile::tempdir().unwrap();
    run(config, make_env, dir.path(), StartMode::New);
    let rows = read_metrics(&dir.path().join("metrics.csv")).unwrap();
    assert_eq!(rows.len(), 150);
    let mean = |rows: &[EpisodeRecord]| {
        rows.iter().map(|r| r.total_reward).sum::<f32>() / rows.len() as f32
    };
    let (first, last) = (mean(&rows[..20]), mean(&rows[130..]));
    // Random play scores about 0; the best policy scores 20.
    assert!(first < 8.0, "started too well: {first}");
    assert!(
        last > 16.0,
        "did not learn: mean of the last 20 episodes {last}"
    );
}

#[test]
fn learns_an_environment_with_a_known_best_policy() {
    learns(&lights_config(), &|| Ok(Lights::new()));
}

#[test]
#[ignore = "long: learns the pixel lights to a score, about 1 minute"]
fn reinforce_trains_the_convolutional_network_on_pixels_through_autodiff() {
    learns(&conv(lights_config()).with_learning_rate(2e-4), &|| {
        Ok(PixelLights::new())
    });
}

#[test]
fn a_resumed_pong_run_writes_the_metrics_of_an_uninterrupted_one() {
    resumed_pong_run_equals_uninterrupted(1);
}

#[test]
fn with_two_trajectories_per_update_too() {
    resumed_pong_run_equals_uninterrupted(2);
}

fn resumed_pong_run_equals_uninterrupted(trajectories_per_update: usize) {
    let config = TrainingConfig::new()
        .with_trajectories_per_update(trajectories_per_update)
        .with_max_steps(Some(120));
    let pong = || Pong::new(config.pong());
    // The final models agree too, weight for weight.
    let load = |dir: &Path| {
        let policy = model::Policy::<NdArray>::load(dir, &Default::default()).unwrap();
        format!("{:?}", policy.weights())
    };
    resumes_exactly(config.clone(), &pong, &load);
}

#[test]
fn a_resumed_run_of_the_convolutional_network_is_exact_too() {
    let config = conv(lights_config()).with_trajectories_per_update(2);
    resumes_exactly(config, &|| Ok(PixelLights::new()), &conv_weights);
}

/// A run of `config` (6 episodes) stopped after 5, its last checkpoint lost, and resumed,
/// writes the metrics of an uninterrupted one and ends with the same network (as `load`
/// reads it).
fn resumes_exactly<E: Environment>(
    config: TrainingConfig,
    make_env: &(dyn Fn() -> Result<E, EnvError> + Sync),
    load: &dyn Fn(&Path) -> String,
) {
    let config = config
        .with_episodes(6)
        .with_checkpoint_every(2)
        .with_seed(5);
    let whole = tempfile::tempdir().unwrap();
    run(&config, make_env, whole.path(), StartMode::New);
    let expected = without_wall_clock(read_metrics(&whole.path().join("metrics.csv")).unwrap());
    assert_eq!(expected.len(), 6);

    // Stop after 5 episodes, then lose the last checkpoint (as a crash between the metrics row
    // and the checkpoint would): the resumed run goes back to episode 4 and replays 5 and 6.
    let parts = tempfile::tempdir().unwrap();
    run(
        &config.clone().with_episodes(5),
        make_env,
        parts.path(),
        StartMode::New,
    );
    std::fs::remove_dir_all(parts.path().join("checkpoints/episode-00000005")).unwrap();
    let stopped = read_metrics(&parts.path().join("metrics.csv")).unwrap();
    assert_eq!(stopped.len(), 5);
    run(&config, make_env, parts.path(), StartMode::Resume);
    let resumed = read_metrics(&parts.path().join("metrics.csv")).unwrap();
    assert_eq!(without_wall_clock(resumed.clone()), expected);
    assert_eq!(load(whole.path()), load(parts.path()));
    // It went on from the checkpoint: the rows it kept are the first process's, to the wall
    // clock (a run started over would have written them again, at times of its own), and its
    // own rows continue that clock.
    assert_resumed_from(parts.path(), &stopped, 4);
    assert!(resumed[4].wall_clock_s >= stopped[3].wall_clock_s);
}

/// `--max-minutes` is the run's budget, not the process's: resumed under the same limit, a run
/// that used it up trains no further; under a larger one it goes on to that total.
#[test]
fn the_minutes_limit_counts_the_minutes_of_earlier_processes() {
    let config = lights_config()
        .with_episodes(100_000_000)
        .with_checkpoint_every(1_000_000);
    let lights = || Ok(Lights::new());
    let dir = tempfile::tempdir().unwrap();
    let flag = AtomicBool::new(false);
    let limit = |seconds: f64| StopAfter::new(&flag, Some(seconds / 60.0));
    let train = |mode, seconds| train_until(&config, &lights, dir.path(), mode, &limit(seconds));

    let first = train(StartMode::New, 0.5).unwrap();
    assert!(first.stopped);
    assert!(first.counters.elapsed_s >= 0.5, "{:?}", first.counters);
    let played = first.counters.episodes;
    assert!(played > 0);

    let again = train(StartMode::Resume, 0.5).unwrap();
    assert_eq!(
        again.counters, first.counters,
        "no more training under the same limit"
    );
    assert_eq!(
        read_metrics(&dir.path().join("metrics.csv")).unwrap().len() as u64,
        played
    );

    let longer = train(StartMode::Resume, 1.0).unwrap();
    assert!(longer.counters.episodes > played, "{:?}", longer.counters);
    assert!(longer.counters.elapsed_s >= 1.0, "{:?}", longer.counters);
}

/// Two short Pong runs from the same seed, one with `change` applied to its config: each run's
/// directory and metrics.
fn two_runs(
    change: impl Fn(TrainingConfig) -> TrainingConfig,
) -> [(tempfile::TempDir, Vec<EpisodeRecord>); 2] {
    let base = TrainingConfig::new()
        .with_episodes(2)
        .with_max_steps(Some(150))
        .with_seed(3);
    [base.clone(), change(base)].map(|config| {
        let dir = tempfile::tempdir().unwrap();
        let pong = || Pong::new(config.pong());
        run(&config, &pong, dir.path(), StartMode::New);
        let rows = without_wall_clock(read_metrics(&dir.path().join("metrics.csv")).unwrap());
        (dir, rows)
    })
}

/// The metrics of [`two_runs`].
fn first_rows(
    change: impl Fn(TrainingConfig) -> TrainingConfig,
) -> (Vec<EpisodeRecord>, Vec<EpisodeRecord>) {
    let [(_, plain), (_, changed)] = two_runs(change);
    (plain, changed)
}

/// The first episode is played by the same initial policy: everything but the loss agrees.
fn same_first_episode_but_the_loss(a: &EpisodeRecord, b: &EpisodeRecord) {
    assert_eq!(
        EpisodeRecord {
            loss: 0.0,
            ..a.clone()
        },
        EpisodeRecord {
            loss: 0.0,
            ..b.clone()
        }
    );
}

#[test]
fn each_option_changes_what_it_claims_and_nothing_else() {
    // Normalised advantages and per-point returns change the loss of the very first update.
    for change in [
        (|c: TrainingConfig| c.with_normalize_advantages(true))
            as fn(TrainingConfig) -> TrainingConfig,
        |c| c.with_restart_return_at_point(true),
        |c| c.with_baseline(pixel_perfect::config::Baseline::Mean),
    ] {
        let (plain, changed) = first_rows(change);
        same_first_episode_but_the_loss(&plain[0], &changed[0]);
        assert_ne!(plain[0].loss, changed[0].loss);
    }
    // The optimizer, the learning rate and clipping act on the update: the first episode and
    // its loss are the same, the second episode (played after the update) differs. A second
    // trajectory per update is played before the update: the first episode is the same, the
    // second is played by the initial policy instead of the updated one.
    for change in [
        (|c: TrainingConfig| c.with_optimizer(pixel_perfect::config::OptimizerKind::Rmsprop))
            as fn(TrainingConfig) -> TrainingConfig,
        |c| c.with_learning_rate(1e-2),
        // Far below the gradient's norm, so that Adam's step shrinks (its epsilon is 1e-8).
        |c| c.with_max_grad_norm(Some(1e-9)),
        |c| c.with_trajectories_per_update(2),
    ] {
        let (plain, changed) = first_rows(change);
        assert_eq!(plain[0], changed[0]);
        assert_ne!(plain[1], changed[1]);
    }
    // Evaluation during training plays games of its own: training is unchanged, and every
    // evaluation is in evaluations.csv (a sampled and a greedy row per evaluation).
    let [(_, plain), (dir, changed)] = two_runs(|c| c.with_eval_every(Some(1)).with_eval_games(1));
    assert_eq!(plain, changed);
    let evaluations = std::fs::read_to_string(dir.path().join("evaluations.csv")).unwrap();
    assert_eq!(evaluations.lines().count(), 1 + 2 * 2, "{evaluations}");
    // Difference observations: the policy sees 2 x 6,400 inputs, so it is another network and
    // plays other episodes from the same seeds.
    let [(plain_dir, plain), (changed_dir, changed)] =
        two_runs(|c| c.with_observation(pixel_perfect::config::ObservationKind::Difference));
    let inputs = |dir: &Path| {
        model::Policy::<NdArray>::load(dir, &Default::default())
            .unwrap()
            .config()
            .input_size
    };
    assert_eq!(inputs(plain_dir.path()), 6400);
    assert_eq!(inputs(changed_dir.path()), 12800);
    assert_ne!(plain, changed);
}
