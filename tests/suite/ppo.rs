//! A2C and PPO end to end: they learn the lights, a short Pong run writes its metrics, updates
//! and checkpoints, and a resumed run (its emulators stopped mid-episode) writes exactly what
//! an uninterrupted one does.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

use crate::common::{conv_weights, train_in, train_until, without_wall_clock, Lights, PixelLights};
use burn::backend::NdArray;
use pixel_perfect::checkpoint::EmulatorState;
use pixel_perfect::config::{
    Algorithm, GradientPath, Network, ObservationKind, TrainingConfig, ValueHead,
};
use pixel_perfect::eval::SavedPolicy;
use pixel_perfect::metrics::{read_metrics, read_rows, EpisodeRecord, UpdateRecord};
use pixel_perfect::ppo::Emulators;
use pixel_perfect::run_dir::StartMode;
use pixel_perfect::snapshots;
use pixel_perfect::train::{StopAfter, StopRequest};
use pong_env::{EnvError, Environment, Pong};

fn mean_reward(rows: &[EpisodeRecord]) -> f32 {
    rows.iter().map(|r| r.total_reward).sum::<f32>() / rows.len() as f32
}

/// The lights (20 steps an episode) on 4 emulators, 32 steps each per update: episodes run
/// across rollouts, so GAE bootstraps at every rollout's end.
fn lights_config(algorithm: Algorithm) -> TrainingConfig {
    TrainingConfig::new()
        .with_algorithm(algorithm)
        .with_episodes(200)
        .with_learning_rate(1e-2)
        .with_hidden_size(16)
        .with_gamma(0.5)
        .with_num_envs(4)
        .with_rollout_steps(32)
        .with_normalize_advantages(true)
        .with_max_grad_norm(Some(0.5))
        .with_checkpoint_every(50)
}

/// [`lights_config`] for the convolutional network, on [`PixelLights`].
fn pixel_lights_config(algorithm: Algorithm) -> TrainingConfig {
    lights_config(algorithm)
        .with_network(Network::Conv)
        .with_observation(ObservationKind::Atari)
        .with_gradient(GradientPath::Autodiff)
        .with_learning_rate(2e-3)
}

fn learns_the_lights(config: TrainingConfig) {
    learns(config, &|| Ok(Lights::new()));
}

fn learns<E: Environment>(
    config: TrainingConfig,
    make_env: &(dyn Fn() -> Result<E, EnvError> + Sync),
) {
    let dir = tempfile::tempdir().unwrap();
    train_in(&config, make_env, dir.path(), StartMode::New).unwrap();
    let rows = read_metrics(&dir.path().join("metrics.csv")).unwrap();
    assert!(rows.len() >= 200, "{} episodes", rows.len());
    // The first episode of each emulator is played by the initial policy, before any update.
    let (first, last) = (
        mean_reward(&rows[..4]),
        mean_reward(&rows[rows.len() - 20..]),
    );
    // Random play scores about 0; the best policy scores 20.
    assert!(first < 8.0, "started too well: {first}");
    assert!(
        last > 16.0,
        "did not learn: mean of the last 20 episodes {last}"
    );
    // A row per update, numbered, with the losses finite and the learning rate annealed.
    let updates: Vec<UpdateRecord> = read_rows(&dir.path().join("updates.csv")).unwrap();
    assert!(!updates.is_empty());
    for (i, u) in updates.iter().enumerate() {
        assert_eq!(u.update, i as u64 + 1);
        assert!(u.policy_loss.is_finite() && u.value_loss.is_finite() && u.entropy >= 0.0);
        assert!(u.clip_fraction >= 0.0 && u.clip_fraction <= 1.0);
    }
    assert_eq!(updates[0].learning_rate, config.learning_rate);
    assert!(updates.last().unwrap().learning_rate < 0.1 * config.learning_rate);
    assert_eq!(updates.last().unwrap().episodes, rows.len() as u64);
}

#[test]
fn ppo_learns_an_environment_with_a_known_best_policy() {
    learns_the_lights(lights_config(Algorithm::Ppo));
}

#[test]
fn ppo_with_a_value_of_its_own_learns_it_too() {
    learns_the_lights(lights_config(Algorithm::Ppo).with_value_head(ValueHead::Separate));
}

#[test]
#[ignore = "long: learns the pixel lights to a score, about 2 minutes"]
fn ppo_trains_the_convolutional_network_on_pixels_through_autodiff() {
    learns(pixel_lights_config(Algorithm::Ppo), &|| {
        Ok(PixelLights::new())
    });
}

#[test]
fn a2c_learns_it_too() {
    learns_the_lights(lights_config(Algorithm::A2c).with_episodes(1000));
}

/// Asks to stop once `after` updates have started.
struct StopAfterUpdates {
    after: u64,
    asked: AtomicU64,
}

impl StopRequest for StopAfterUpdates {
    fn requested(&self, _trained_s: f64) -> bool {
        self.asked.fetch_add(1, Ordering::SeqCst) >= self.after
    }
}

fn updates_without_wall_clock(dir: &Path) -> Vec<UpdateRecord> {
    read_rows::<UpdateRecord>(&dir.join("updates.csv"))
        .unwrap()
        .into_iter()
        .map(|u| UpdateRecord {
            wall_clock_s: 0.0,
            // NaN (returns that do not vary) is never equal to itself.
            explained_variance: if u.explained_variance.is_nan() {
                -1e9
            } else {
                u.explained_variance
            },
            ..u
        })
        .collect()
}

#[test]
fn a_resumed_ppo_run_writes_the_metrics_of_an_uninterrupted_one() {
    let load = |dir: &Path| {
        let policy = model::Policy::<NdArray>::load(dir, &Default::default()).unwrap();
        format!("{:?}", policy.weights())
    };
    resumes_exactly(lights_config(Algorithm::Ppo), &|| Ok(Lights::new()), &load);
}

#[test]
#[ignore = "long: the convolutional network trained twice, about 1 minute"]
fn a_resumed_run_of_the_convolutional_network_is_exact_too() {
    resumes_exactly(
        pixel_lights_config(Algorithm::Ppo),
        &|| Ok(PixelLights::new()),
        &conv_weights,
    );
}

/// A run of `config` stopped, its last checkpoint lost, and resumed, writes what an
/// uninterrupted one does and ends with the same network (as `load` reads it).
fn resumes_exactly<E: Environment>(
    config: TrainingConfig,
    lights: &(dyn Fn() -> Result<E, EnvError> + Sync),
    load: &dyn Fn(&Path) -> String,
) {
    // 3 emulators, 7 steps each per update: every checkpoint falls inside episodes, which the
    // resumed run replays.
    let config = config
        .with_episodes(12)
        .with_num_envs(3)
        .with_rollout_steps(7)
        .with_checkpoint_every(2)
        .with_seed(5);

    let whole = tempfile::tempdir().unwrap();
    train_in(&config, lights, whole.path(), StartMode::New).unwrap();
    let expected = without_wall_clock(read_metrics(&whole.path().join("metrics.csv")).unwrap());
    assert!(expected.len() >= 12);

    // Stop after 6 updates, then lose the last checkpoint (as a crash before it would): the
    // resumed run goes back to the one before and plays on from there.
    let parts = tempfile::tempdir().unwrap();
    let stop = StopAfterUpdates {
        after: 6,
        asked: AtomicU64::new(0),
    };
    let summary = train_until(&config, lights, parts.path(), StartMode::New, &stop).unwrap();
    assert!(summary.stopped);
    assert_eq!(summary.counters.updates, 6);
    let mut checkpoints = crate::common::checkpoint_names(parts.path());
    let last = checkpoints.pop().unwrap();
    let holds = |file: &str| {
        parts
            .path()
            .join("checkpoints")
            .join(&last)
            .join(file)
            .is_file()
    };
    assert!(holds("optimizer.mpk"));
    assert_eq!(holds("value.mpk"), config.network == Network::Mlp);
    std::fs::remove_dir_all(parts.path().join("checkpoints").join(&last)).unwrap();
    let stopped = read_metrics(&parts.path().join("metrics.csv")).unwrap();
    let kept = crate::common::newest_checkpoint(parts.path()) as usize;
    train_in(&config, lights, parts.path(), StartMode::Resume).unwrap();

    let resumed = without_wall_clock(read_metrics(&parts.path().join("metrics.csv")).unwrap());
    assert_eq!(resumed, expected);
    // It went on from the checkpoint before, not from the start.
    assert!(kept > 0, "{checkpoints:?}");
    crate::common::assert_resumed_from(parts.path(), &stopped, kept as u64);
    assert_eq!(
        updates_without_wall_clock(parts.path()),
        updates_without_wall_clock(whole.path())
    );
    assert_eq!(load(whole.path()), load(parts.path()));
}

#[test]
fn a_run_with_more_emulators_than_cores_is_reproducible() {
    // More emulators than cores: each thread holds several, and the rollouts come back in
    // emulator order whichever thread finishes first.
    let config = lights_config(Algorithm::Ppo)
        .with_episodes(10)
        .with_num_envs(5)
        .with_rollout_steps(6);
    let runs: Vec<Vec<EpisodeRecord>> = (0..2)
        .map(|_| {
            let dir = tempfile::tempdir().unwrap();
            train_in(&config, &|| Ok(Lights::new()), dir.path(), StartMode::New).unwrap();
            without_wall_clock(read_metrics(&dir.path().join("metrics.csv")).unwrap())
        })
        .collect();
    assert_eq!(runs[0], runs[1]);
}

#[test]
fn a_nan_reward_stops_training_with_the_last_good_checkpoint_kept() {
    // Each of the 4 emulators turns NaN from its 7th episode on. The updates end at episodes
    // 4, 12 and 16, the 4th meets the NaN: the checkpoint of episode 12 is the last, and the
    // good update after it (to 16) must not reach model.mpk either.
    let config = lights_config(Algorithm::Ppo)
        .with_episodes(100)
        .with_checkpoint_every(12);
    let dir = tempfile::tempdir().unwrap();
    let err = train_in(
        &config,
        &|| Ok(Lights::poisoned_after(6)),
        dir.path(),
        StartMode::New,
    )
    .unwrap_err();
    let message = format!("{err:#}");
    assert!(message.contains("Training stopped"), "{message}");
    assert!(message.contains("not a finite number"), "{message}");
    let kept = crate::common::newest_checkpoint(dir.path());
    assert!(
        kept >= 12 && crate::common::episodes_done(dir.path()) as u64 > kept,
        "a good update after the last checkpoint; checkpoints {:?}",
        crate::common::checkpoint_names(dir.path())
    );
    assert!(
        message.contains(&format!(
            "the last good checkpoint, of episode {kept}, is kept"
        )),
        "{message}"
    );
    // No NaN reached the logs or the model, and the kept checkpoint is one to go on from.
    let rows = read_metrics(&dir.path().join("metrics.csv")).unwrap();
    assert!(rows.len() as u64 >= kept);
    assert!(rows
        .iter()
        .all(|r| r.total_reward.is_finite() && r.loss.is_finite()));
    let policy = |path: PathBuf| match SavedPolicy::load(&path) {
        Ok(SavedPolicy::Mlp(weights)) => weights,
        Ok(SavedPolicy::Conv(_)) => panic!("{}: not the paper's network", path.display()),
        Err(e) => panic!("{}: {e}", path.display()),
    };
    assert!(
        policy(dir.path().join("model.mpk"))
            == policy(
                dir.path()
                    .join(format!("checkpoints/episode-{kept:08}/model.mpk"))
            ),
        "model.mpk is the last good checkpoint's policy"
    );
    let sane = config.with_episodes(kept + 8);
    train_in(&sane, &|| Ok(Lights::new()), dir.path(), StartMode::Resume).unwrap();
    crate::common::assert_resumed_from(dir.path(), &rows, kept);
    assert!(crate::common::episodes_done(dir.path()) as u64 >= kept + 8);
}

#[test]
fn a_short_pong_run_trains_end_to_end() {
    // Episodes cut at 100 steps (bootstrapped from V), 2 emulators of 64 steps per update.
    let config = TrainingConfig::new()
        .with_algorithm(Algorithm::Ppo)
        .with_episodes(4)
        .with_max_steps(Some(100))
        .with_num_envs(2)
        .with_rollout_steps(64)
        .with_seed(2);
    let dir = tempfile::tempdir().unwrap();
    let pong = || Pong::new(config.pong());
    train_in(&config, &pong, dir.path(), StartMode::New).unwrap();
    let rows = read_metrics(&dir.path().join("metrics.csv")).unwrap();
    assert!(rows.len() >= 4);
    assert!(rows.iter().all(|r| r.steps == 100 && r.loss.is_finite()));
    let updates: Vec<UpdateRecord> = read_rows(&dir.path().join("updates.csv")).unwrap();
    // 4 episodes of 100 steps on 2 emulators of 64 steps a rollout: 4 updates.
    assert_eq!(updates.len(), 4);
    assert!(updates
        .iter()
        .all(|u| u.epochs == 4 && u.value_loss.is_finite()));
    // The run's model is the policy, which eval loads as it loads REINFORCE's.
    let policy = model::Policy::<NdArray>::load(dir.path(), &Default::default()).unwrap();
    assert_eq!(policy.config().input_size, 6400);
}

/// A fixed policy with a value head for the lights.
fn lights_policy() -> Arc<model::ActorCriticWeights> {
    let policy = model::PolicyConfig::new()
        .with_input_size(2)
        .with_hidden_size(8);
    Arc::new(
        model::ActorCriticConfig::new(policy)
            .init::<NdArray>(4, &Default::default())
            .weights(),
    )
}

#[test]
fn rollouts_do_not_depend_on_how_the_emulators_are_spread_over_threads() {
    let policy = lights_policy();
    let make = || -> Result<Lights, EnvError> { Ok(Lights::new()) };
    // Four rollouts of 7 steps on 5 emulators (20-step episodes end inside them), on 1, 2 and
    // 5 threads; the segments compared whole through their exact Debug form.
    let play = |threads: usize| -> Vec<String> {
        std::thread::scope(|scope| {
            let emulators = Emulators::start(scope, &make, 9, 5, threads, &[]);
            (0..4)
                .flat_map(|_| emulators.rollout(&policy, 7).unwrap())
                .map(|s| format!("{s:?}"))
                .collect()
        })
    };
    let one = play(1);
    assert_eq!(one.len(), 20);
    assert_eq!(play(2), one);
    assert_eq!(play(5), one);
}

#[test]
fn emulators_started_from_their_states_go_on_exactly() {
    let policy = lights_policy();
    let make = || -> Result<Lights, EnvError> { Ok(Lights::new()) };
    // Three rollouts of 9 steps, the states kept after the second (mid-episode)...
    let (states, third) = std::thread::scope(|scope| {
        let emulators = Emulators::start(scope, &make, 3, 3, 2, &[]);
        emulators.rollout(&policy, 9).unwrap();
        let second = emulators.rollout(&policy, 9).unwrap();
        let states: Vec<EmulatorState> = second.iter().map(|s| s.state.clone()).collect();
        (
            states,
            format!("{:?}", emulators.rollout(&policy, 9).unwrap()),
        )
    });
    assert!(states
        .iter()
        .all(|s| s.started == 1 && s.actions.len() == 18));
    // ...and new emulators started from them play the same third rollout.
    let resumed = std::thread::scope(|scope| {
        let emulators = Emulators::start(scope, &make, 3, 3, 1, &states);
        format!("{:?}", emulators.rollout(&policy, 9).unwrap())
    });
    assert_eq!(resumed, third);
}

#[test]
fn snapshots_are_kept_at_the_training_time_marks_and_change_nothing_else() {
    for algorithm in [Algorithm::Reinforce, Algorithm::Ppo] {
        let config = lights_config(algorithm).with_episodes(120);
        let (plain, snapshotted) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        train_in(&config, &|| Ok(Lights::new()), plain.path(), StartMode::New).unwrap();
        // A mark every 0.6 ms of training: one snapshot per update or nearly.
        let every = 1e-5;
        let with = config.clone().with_snapshot_every_minutes(Some(every));
        train_in(
            &with,
            &|| Ok(Lights::new()),
            snapshotted.path(),
            StartMode::New,
        )
        .unwrap();

        let metrics =
            |dir: &Path| without_wall_clock(read_metrics(&dir.join("metrics.csv")).unwrap());
        assert_eq!(
            metrics(plain.path()),
            metrics(snapshotted.path()),
            "{algorithm:?}"
        );
        assert!(!plain.path().join("snapshots").exists());

        let found = snapshots::find(&snapshotted.path().join("snapshots")).unwrap();
        assert!(found.len() >= 2, "{algorithm:?}: {} snapshots", found.len());
        let rounded = |m: f64| (m / every).round() * every;
        let last_elapsed = read_metrics(&snapshotted.path().join("metrics.csv"))
            .unwrap()
            .last()
            .unwrap()
            .wall_clock_s;
        for (i, s) in found.iter().enumerate() {
            // Each at an update past its mark, the latest mark passed, in order.
            assert!((s.info.minute - rounded(s.info.minute)).abs() < 1e-9);
            assert!(
                s.info.elapsed_s >= s.info.minute * 60.0 - 1e-9 && s.info.elapsed_s <= last_elapsed
            );
            assert!(s.info.elapsed_s < s.info.minute * 60.0 + every * 60.0);
            if i > 0 {
                assert!(s.info.minute > found[i - 1].info.minute);
                assert!(s.info.episodes > found[i - 1].info.episodes);
            }
            model::Policy::<NdArray>::load(&s.dir, &Default::default()).unwrap();
        }
    }
}

#[test]
fn a_time_limit_counts_training_time_and_keeps_the_snapshot_at_its_last_mark() {
    // `--max-minutes 30` with a snapshot every 10 minutes must leave one at minute 30: the
    // limit is read off the same clock as the marks, so the update that reaches it is past
    // the mark too.
    for algorithm in [Algorithm::Reinforce, Algorithm::Ppo] {
        let minutes = 0.004;
        let config = lights_config(algorithm)
            .with_episodes(1_000_000)
            .with_snapshot_every_minutes(Some(minutes));
        let dir = tempfile::tempdir().unwrap();
        let flag = AtomicBool::new(false);
        let stop = StopAfter::new(&flag, Some(minutes));
        let summary = train_until(
            &config,
            &|| Ok(Lights::new()),
            dir.path(),
            StartMode::New,
            &stop,
        )
        .unwrap();
        assert!(summary.stopped, "{algorithm:?}");
        assert!(
            summary.counters.elapsed_s >= minutes * 60.0,
            "{algorithm:?}"
        );
        let found = snapshots::find(&dir.path().join("snapshots")).unwrap();
        let last = found.last().expect("snapshots were kept");
        // The update past the limit is past its mark too (on a busy machine it may pass the
        // next as well, and keep that one, the latest).
        assert!(
            last.info.minute >= minutes - 1e-9,
            "{algorithm:?}: the last snapshot is of minute {}, before the limit",
            last.info.minute
        );
        // A flag raised (Ctrl-C) stops a run before any limit.
        flag.store(true, Ordering::SeqCst);
        assert!(stop.requested(0.0));
        let unlimited = StopAfter::new(&flag, None);
        assert!(unlimited.requested(1e9));
        flag.store(false, Ordering::SeqCst);
        assert!(!unlimited.requested(1e9));
        assert!(!stop.requested(minutes * 60.0 - 1e-3) && stop.requested(minutes * 60.0));
    }
}
