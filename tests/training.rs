//! The training loop end to end: it learns an environment with a known best policy, and a
//! resumed run writes exactly the metrics of an uninterrupted one.

mod common;

use std::path::Path;

use burn::backend::NdArray;
use common::{train_in, without_wall_clock, Lights};
use pixel_perfect::config::TrainingConfig;
use pixel_perfect::metrics::{read_metrics, EpisodeRecord};
use pixel_perfect::run_dir::StartMode;
use pong_env::{EnvError, Environment, Pong};

fn run<E: Environment>(
    config: &TrainingConfig,
    make_env: &(dyn Fn() -> Result<E, EnvError> + Sync),
    out: &Path,
    mode: StartMode,
) {
    train_in(config, make_env, out, mode).unwrap();
}

#[test]
fn learns_an_environment_with_a_known_best_policy() {
    let dir = tempfile::tempdir().unwrap();
    let config = TrainingConfig::new()
        .with_episodes(150)
        .with_learning_rate(1e-2)
        .with_hidden_size(16)
        .with_gamma(0.0)
        .with_checkpoint_every(50);
    run(&config, &|| Ok(Lights::new()), dir.path(), StartMode::New);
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
fn a_resumed_pong_run_writes_the_metrics_of_an_uninterrupted_one() {
    resumed_equals_uninterrupted(1);
}

#[test]
fn with_two_trajectories_per_update_too() {
    resumed_equals_uninterrupted(2);
}

fn resumed_equals_uninterrupted(trajectories_per_update: usize) {
    let config = TrainingConfig::new()
        .with_trajectories_per_update(trajectories_per_update)
        .with_episodes(6)
        .with_max_steps(Some(120))
        .with_checkpoint_every(2)
        .with_seed(5);
    let pong = || Pong::new(config.pong());

    let whole = tempfile::tempdir().unwrap();
    run(&config, &pong, whole.path(), StartMode::New);
    let expected = without_wall_clock(read_metrics(&whole.path().join("metrics.csv")).unwrap());
    assert_eq!(expected.len(), 6);

    // Stop after 5 episodes, then lose the last checkpoint (as a crash between the metrics row
    // and the checkpoint would): the resumed run goes back to episode 4 and replays 5 and 6.
    let parts = tempfile::tempdir().unwrap();
    run(
        &config.clone().with_episodes(5),
        &pong,
        parts.path(),
        StartMode::New,
    );
    std::fs::remove_dir_all(parts.path().join("checkpoints/episode-00000005")).unwrap();
    assert_eq!(
        read_metrics(&parts.path().join("metrics.csv"))
            .unwrap()
            .len(),
        5
    );
    run(&config, &pong, parts.path(), StartMode::Resume);
    let resumed = without_wall_clock(read_metrics(&parts.path().join("metrics.csv")).unwrap());
    assert_eq!(resumed, expected);

    // The final models agree too, weight for weight.
    let load = |dir: &Path| {
        model::Policy::<NdArray>::load(dir, &Default::default())
            .unwrap()
            .snapshot()
    };
    assert_eq!(load(whole.path()), load(parts.path()));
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
