//! `bench`: where the time of training goes, measured in one process, each figure set
//! beside the raw emulator's frames/s measured in the same run.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Result;
use burn::tensor::backend::AutodiffBackend;
use model::PolicyConfig;
use pong_env::{raw_emulator_frames_per_second, Environment, Pong, PongConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::agent::PolicyAgent;
use crate::config::{Algorithm, Baseline, GradientPath, TrainingConfig};
use crate::eval::evaluate;
use crate::metrics::{read_rows, UpdateRecord};
use crate::play::{sample_trajectory, ActionChoice, Keep};
use crate::progress::ProgressBoard;
use crate::reinforce::{advantages, reward_to_go, update, update_autodiff};
use crate::run_dir::{StartMode, METRICS_FILE, UPDATES_FILE};
use crate::train::train;
use pong_env::GameRules;

mod table;

pub use table::print;

/// Every figure `bench` measures.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub backend: String,
    pub cores: usize,
    pub seconds_per_figure: f64,
    /// ALE's act loop alone, one thread.
    pub emulator_frames_per_s: f64,
    /// Environment steps with the screen read and preprocessed, one thread.
    pub environment_frames_per_s: f64,
    /// The policy's forward pass for one observation (sampling an action), microseconds.
    pub policy_forward_us: f64,
    /// Gradient and Adam step for a 1,000-step and a 5,000-step episode, milliseconds.
    pub update_1000_steps_ms: f64,
    pub update_5000_steps_ms: f64,
    /// The same with the gradient by Burn's autodiff through the policy module.
    pub autodiff_update_1000_steps_ms: f64,
    pub autodiff_update_5000_steps_ms: f64,
    /// Training frames/s of one agent, for each of the paper's configs.
    pub training: Vec<TrainingFigure>,
    /// Training frames/s of the first config (agent 1's), the headline figure.
    pub training_frames_per_s: f64,
    /// Training frames/s of A2C and PPO (the built-in `ppo` experiment's settings; PPO on both
    /// gradient paths), whose emulators play on every core, from the end of a run's first
    /// update to the end of its last (rollouts and updates, the emulators' start excluded);
    /// each ratio is to raw emulators on every core.
    pub actor_critic: Vec<TrainingFigure>,
    /// Training frames/s of PPO with the convolutional network (the built-in `ppo-conv`
    /// experiment's settings on shorter rollouts), one measurement; its ratio is to raw
    /// emulators on every core.
    pub conv_training: TrainingFigure,
    /// Two agents (agents 1 and 2's configs, experiment 1) trained at once, frames/s together.
    pub parallel_training_frames_per_s: f64,
    /// That, over the mean of the same two agents trained alone in the same rounds.
    pub parallel_over_one_agent: f64,
    /// One agent (agent 1's config) with two trajectories per update on two threads.
    pub batched_training_frames_per_s: f64,
    /// That, over one trajectory per update in the same rounds.
    pub batched_over_one_trajectory: f64,
    /// Raw emulators on every core at once, frames/s together.
    pub parallel_emulator_frames_per_s: f64,
    /// Games of each `eval` measured (100 at the default `--seconds`).
    pub eval_games: u64,
    /// `eval` on every core, frames/s together, emulator start-up included.
    pub eval_frames_per_s: f64,
    /// `eval`'s frames/s per core over the raw emulator's per core, with emulators running
    /// on every core just before and after it.
    pub eval_per_core_ratio: f64,
    /// Paired rounds behind each ratio (its median is reported).
    pub rounds: usize,
    /// Peak resident memory of this process after a 5,000-step episode and its update, MB.
    pub peak_resident_mb: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct TrainingFigure {
    pub config: String,
    pub frames_per_s: f64,
    /// To the raw emulator measured around this figure.
    pub ratio_to_emulator: f64,
}

/// The paper's agent configs, by name.
fn paper_configs() -> Vec<(&'static str, TrainingConfig)> {
    let capped = |steps, baseline| {
        TrainingConfig::new()
            .with_max_steps(Some(steps))
            .with_baseline(baseline)
            .with_checkpoint_every(1_000_000)
    };
    vec![
        (
            "agent1: 1,000 steps, no baseline",
            capped(1000, Baseline::None),
        ),
        (
            "agent2: 5,000 steps, no baseline",
            capped(5000, Baseline::None),
        ),
        (
            "agent3: 5,000 steps, mean baseline",
            capped(5000, Baseline::Mean),
        ),
    ]
}

/// A2C and PPO with the built-in `ppo` experiment's settings.
fn actor_critic_configs() -> Result<Vec<(&'static str, TrainingConfig)>> {
    let ppo = crate::experiment::load("ppo", std::path::Path::new("/nonexistent"))?
        .configs(&[], &Default::default())?
        .remove(0)
        .1
        .with_checkpoint_every(1_000_000)
        .with_eval_every(None);
    let a2c = ppo.clone().with_algorithm(Algorithm::A2c);
    let autodiff = ppo.clone().with_gradient(GradientPath::Autodiff);
    Ok(vec![
        ("ppo: the ppo experiment", ppo),
        ("a2c: the same, one epoch of one minibatch", a2c),
        ("ppo, gradient by Burn's autodiff", autodiff),
    ])
}

/// The built-in `ppo-conv` experiment with 16-step rollouts (its updates are 8 times shorter)
/// and episodes cut at 16 steps, one ending in each rollout, so that a figure sees whole
/// episodes after one update even where the network is slow.
fn conv_config() -> Result<(&'static str, TrainingConfig)> {
    let conv = crate::experiment::load("ppo-conv", std::path::Path::new("/nonexistent"))?
        .configs(&[], &Default::default())?
        .remove(0)
        .1
        .with_rollout_steps(16)
        .with_max_steps(Some(16))
        .with_checkpoint_every(1_000_000);
    Ok(("ppo-conv, 8 x 16 steps an update", conv))
}

/// Trains `config` in Pong in a fresh run directory until `done` (polled every 20 ms with
/// the directory and the time since training began) says so; returns how it ended and the
/// directory, to read what the run wrote.
fn train_until<B: AutodiffBackend>(
    config: &TrainingConfig,
    device: &B::Device,
    done: impl Fn(&std::path::Path, Duration) -> bool + Sync,
) -> Result<(crate::train::TrainingSummary, tempfile::TempDir)> {
    let dir = tempfile::tempdir()?;
    let stop = AtomicBool::new(false);
    let pong = config.pong();
    let make_env = || Pong::new(pong.clone());
    let config = config.clone().with_episodes(u64::MAX / 2);
    let summary = std::thread::scope(|scope| {
        scope.spawn(|| {
            let start = Instant::now();
            while !stop.load(Ordering::Relaxed) && !done(dir.path(), start.elapsed()) {
                std::thread::sleep(Duration::from_millis(20));
            }
            stop.store(true, Ordering::SeqCst);
        });
        let mut progress = ProgressBoard::hidden().agent("bench", 0, config.episodes);
        let summary = train::<B, _>(
            &config,
            &make_env,
            dir.path(),
            StartMode::New,
            &mut progress,
            &stop,
            device,
        );
        stop.store(true, Ordering::SeqCst);
        summary
    })?;
    Ok((summary, dir))
}

/// Trains `config` in Pong for about `seconds`; returns frames/s of the run.
fn training_frames_per_s<B: AutodiffBackend>(
    config: &TrainingConfig,
    seconds: f64,
    device: &B::Device,
) -> Result<f64> {
    // Stop after `seconds`, but not before an episode is done (on a busy machine the
    // emulator's start can take longer than a short figure).
    let has_episode = |dir: &std::path::Path| {
        std::fs::read_to_string(dir.join(METRICS_FILE)).is_ok_and(|t| t.lines().count() >= 2)
    };
    let (summary, _dir) = train_until::<B>(config, device, |dir, elapsed| {
        elapsed.as_secs_f64() >= seconds && has_episode(dir)
    })?;
    if summary.counters.episodes == 0 || summary.counters.elapsed_s <= 0.0 {
        anyhow::bail!("no episode finished in {seconds:.2} s: give bench more --seconds");
    }
    Ok(summary.counters.total_frames as f64 / summary.counters.elapsed_s)
}

/// Trains A2C or PPO `config` in Pong until at least `seconds` and three updates have passed
/// since its first update; returns the frames/s its emulators played from the end of the first
/// update to the end of the last, rollouts and updates together: the speed of a run once its
/// emulators have started (which takes about 80 ms each, once a run), whole episodes or not.
fn rollout_training_frames_per_s<B: AutodiffBackend>(
    config: &TrainingConfig,
    seconds: f64,
    device: &B::Device,
) -> Result<f64> {
    let updates = |dir: &std::path::Path| {
        std::fs::read_to_string(dir.join(UPDATES_FILE))
            .map_or(0, |text| text.lines().count().max(1) - 1)
    };
    let first_at = std::sync::Mutex::new(None);
    let (_, dir) = train_until::<B>(config, device, |dir, _| {
        let done = updates(dir);
        if done == 0 {
            return false;
        }
        let mut first_at = first_at.lock().expect("the bench's clock");
        let since = *first_at.get_or_insert_with(Instant::now);
        done >= 4 && since.elapsed().as_secs_f64() >= seconds
    })?;
    let times: Vec<f64> = read_rows::<UpdateRecord>(&dir.path().join(UPDATES_FILE))?
        .iter()
        .map(|u| u.wall_clock_s)
        .collect();
    let (Some(first), Some(last)) = (times.first(), times.last()) else {
        anyhow::bail!("no update finished in {seconds:.2} s: give bench more --seconds");
    };
    if times.len() < 2 || last <= first {
        anyhow::bail!("fewer than two updates in {seconds:.2} s: give bench more --seconds");
    }
    let frames_per_update = config.num_envs * config.rollout_steps * config.frameskip as usize;
    Ok(((times.len() - 1) * frames_per_update) as f64 / (last - first))
}

fn environment_frames_per_s(seconds: f64) -> Result<f64> {
    let mut env = Pong::new(PongConfig::default())?;
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    env.reset(Some(1))?;
    let start = Instant::now();
    let mut frames = 0;
    while start.elapsed().as_secs_f64() < seconds {
        let step = env.step(rng.random_range(0..2))?;
        if step.done() {
            frames += step.info.episode_frames;
            env.reset(None)?;
        }
    }
    frames += env_info_frames(&env);
    Ok(frames as f64 / start.elapsed().as_secs_f64())
}

/// `figure` of each item, all on threads of their own at once, summed.
fn sum_at_once<T: Sync>(items: &[T], figure: impl Fn(&T) -> Result<f64> + Sync) -> Result<f64> {
    std::thread::scope(|scope| {
        let handles: Vec<_> = items
            .iter()
            .map(|item| scope.spawn(|| figure(item)))
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("bench thread"))
            .sum()
    })
}

/// One raw emulator (ALE's act loop alone) for `duration`, frames/s.
fn raw_alone(duration: Duration) -> Result<f64> {
    Ok(raw_emulator_frames_per_second(
        &PongConfig::default(),
        duration,
    )?)
}

/// Raw emulators on every core at once for `duration`, frames/s together.
fn raw_on_every_core(cores: usize, duration: Duration) -> Result<f64> {
    let threads: Vec<usize> = (0..cores).collect();
    sum_at_once(&threads, |_| raw_alone(duration))
}

/// `figure`, and it over the mean of `reference` measured just before and just after it.
fn against(
    reference: impl Fn() -> Result<f64>,
    figure: impl FnOnce() -> Result<f64>,
) -> Result<(f64, f64)> {
    let before = reference()?;
    let value = figure()?;
    let after = reference()?;
    Ok((value, value / ((before + after) / 2.0)))
}

fn env_info_frames(env: &Pong) -> u64 {
    env.info().episode_frames
}

/// Peak resident set size of this process (Linux), MB.
fn peak_resident_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1024.0)
}

/// Rounds of each paired measurement. The machine's speed drifts by 10-20% within a minute, so
/// each ratio is taken within a round, between figures measured seconds apart, and the median
/// over rounds is reported.
const ROUNDS: usize = 3;

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

/// Runs `round` [`ROUNDS`] times; each gives (a figure, a ratio); returns their medians.
fn paired(mut round: impl FnMut() -> Result<(f64, f64)>) -> Result<(f64, f64)> {
    let (mut figures, mut ratios) = (Vec::new(), Vec::new());
    for _ in 0..ROUNDS {
        let (figure, ratio) = round()?;
        figures.push(figure);
        ratios.push(ratio);
    }
    Ok((median(figures), median(ratios)))
}

/// The policy's own costs: a forward pass and updates of two lengths, both ways.
struct PolicyFigures {
    forward_us: f64,
    update_1000: f64,
    update_5000: f64,
    autodiff_1000: f64,
    autodiff_5000: f64,
}

/// A step's forward pass and an update of 1,000 and 5,000 steps, written out and by Burn's
/// autodiff, about `duration` / 4 each; with the agent they were measured on.
fn policy_figures<B: AutodiffBackend>(
    duration: Duration,
    device: &B::Device,
) -> Result<(PolicyAgent<B>, PolicyFigures)> {
    let policy = PolicyConfig::new().init::<B>(0, device);
    let mut agent = PolicyAgent::new(policy, 1e-4);
    let mut env = Pong::new(PongConfig {
        max_steps: Some(5000),
        ..PongConfig::default()
    })?;
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let trajectory = sample_trajectory(
        &mut env,
        agent.weights(),
        ActionChoice::Sample,
        &mut rng,
        Some(2),
        Keep::Trajectory,
    )?;
    let forward_us = {
        let (mut hidden, mut probs) = (vec![0.0; 200], vec![0.0; 2]);
        let start = Instant::now();
        let mut calls = 0u64;
        while start.elapsed() < duration / 4 {
            for s in &trajectory.observations {
                agent
                    .weights()
                    .forward_into(s.active(), &mut hidden, &mut probs);
            }
            calls += trajectory.observations.len() as u64;
        }
        start.elapsed().as_secs_f64() * 1e6 / calls as f64
    };
    let mut update_ms = |steps: usize, path: GradientPath| {
        let mut part = trajectory.clone();
        part.observations.truncate(steps);
        part.actions.truncate(steps);
        part.rewards.truncate(steps);
        part.hidden.truncate(steps * 200);
        part.probabilities.truncate(steps * 2);
        let adv = advantages(&reward_to_go(&part.rewards, 0.99), Baseline::None);
        let start = Instant::now();
        let mut n = 0;
        while n < 3 || start.elapsed() < duration / 4 {
            // Each update changes the policy; the activations kept in `part` are from the
            // first, which does not change the work done.
            let batch = [(&part, adv.as_slice())];
            match path {
                GradientPath::Written => update(&mut agent, &batch),
                GradientPath::Autodiff => update_autodiff(&mut agent, &batch),
            }
            .expect("an untrained policy's update is finite");
            n += 1;
        }
        start.elapsed().as_secs_f64() * 1e3 / n as f64
    };
    let update_1000 = update_ms(1000, GradientPath::Written);
    let update_5000 = update_ms(5000, GradientPath::Written);
    eprintln!("bench: update by Burn's autodiff");
    let autodiff_1000 = update_ms(1000, GradientPath::Autodiff);
    let autodiff_5000 = update_ms(5000, GradientPath::Autodiff);

    Ok((
        agent,
        PolicyFigures {
            forward_us,
            update_1000,
            update_5000,
            autodiff_1000,
            autodiff_5000,
        },
    ))
}

/// Training's frames/s of each config, each against the emulator measured just before and
/// after it: the paper's agents, A2C and PPO, and the convolutional network.
fn training_figures<B: AutodiffBackend>(
    cores: usize,
    reference: Duration,
    round_seconds: f64,
    device: &B::Device,
) -> Result<(Vec<TrainingFigure>, Vec<TrainingFigure>, TrainingFigure)> {
    let say = |what: &str| eprintln!("bench: {what}");
    let mut training = Vec::new();
    for (name, config) in paper_configs() {
        say(&format!("training, {name}"));
        // Each round sets the figure against the emulator measured just before and after it.
        let (fps, ratio) = paired(|| {
            against(
                || raw_alone(reference),
                || training_frames_per_s::<B>(&config, round_seconds, device),
            )
        })?;
        training.push(TrainingFigure {
            config: name.to_string(),
            frames_per_s: fps,
            ratio_to_emulator: ratio,
        });
    }

    let mut actor_critic = Vec::new();
    for (name, config) in actor_critic_configs()? {
        say(&format!("training, {name}"));
        // Against emulators on every core, as these play on every core.
        let (fps, ratio) = paired(|| {
            against(
                || raw_on_every_core(cores, reference),
                || rollout_training_frames_per_s::<B>(&config, round_seconds, device),
            )
        })?;
        actor_critic.push(TrainingFigure {
            config: name.to_string(),
            frames_per_s: fps,
            ratio_to_emulator: ratio,
        });
    }

    let (name, config) = conv_config()?;
    say(&format!("training, {name}"));
    let (fps, ratio) = against(
        || raw_on_every_core(cores, reference),
        || training_frames_per_s::<B>(&config, round_seconds, device),
    )?;
    let conv_training = TrainingFigure {
        config: name.to_string(),
        frames_per_s: fps,
        ratio_to_emulator: ratio,
    };

    Ok((training, actor_critic, conv_training))
}

/// Two agents at once against each alone, and two trajectories per update against one:
/// (both agents' frames/s, its ratio, two trajectories' frames/s, its ratio).
fn several_at_once<B: AutodiffBackend>(
    round_seconds: f64,
    device: &B::Device,
) -> Result<(f64, f64, f64, f64)> {
    let say = |what: &str| eprintln!("bench: {what}");
    say("two agents at once");
    let configs = paper_configs();
    let (parallel, parallel_over_one_agent) = paired(|| {
        let alone: f64 = configs[..2]
            .iter()
            .map(|(_, c)| training_frames_per_s::<B>(c, round_seconds / 2.0, device))
            .sum::<Result<f64>>()?
            / 2.0;
        let together = sum_at_once(&configs[..2], |(_, c)| {
            training_frames_per_s::<B>(c, round_seconds, device)
        })?;
        Ok((together, together / alone))
    })?;
    say("one agent, two trajectories per update");
    let (batched, batched_over_one_trajectory) = paired(|| {
        let one = training_frames_per_s::<B>(&configs[0].1, round_seconds, device)?;
        let two = training_frames_per_s::<B>(
            &configs[0].1.clone().with_trajectories_per_update(2),
            round_seconds,
            device,
        )?;
        Ok((two, two / one))
    })?;
    Ok((
        parallel,
        parallel_over_one_agent,
        batched,
        batched_over_one_trajectory,
    ))
}

/// Runs every measurement, about `seconds` each.
pub fn run<B: AutodiffBackend>(
    seconds: f64,
    backend: &str,
    device: &B::Device,
) -> Result<BenchReport> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let duration = Duration::from_secs_f64(seconds);
    let say = |what: &str| eprintln!("bench: {what}");

    say("raw emulator");
    let emulator = raw_alone(duration)?;
    say("environment with preprocessing");
    let environment = environment_frames_per_s(seconds)?;

    say("policy forward and update");
    let (agent, policy) = policy_figures::<B>(duration, device)?;
    let peak = peak_resident_mb();

    let reference = duration / (2 * ROUNDS as u32);
    // Long enough for a few of agent 2's 5,000-step episodes.
    let round_seconds = seconds / 2.0;
    let (training, actor_critic, conv_training) =
        training_figures::<B>(cores, reference, round_seconds, device)?;
    let (parallel, parallel_over_one_agent, batched, batched_over_one_trajectory) =
        several_at_once::<B>(round_seconds, device)?;
    say("emulators on every core");
    let parallel_emulator = raw_on_every_core(cores, duration)?;
    say("eval on every core");
    // The target is an `eval` of 100 games; shorter figures play fewer.
    let eval_games = ((100.0 * seconds / 5.0).round() as u64).clamp(4 * cores as u64, 100);
    let (eval_fps, eval_per_core_ratio) = paired(|| {
        // Against emulators on every core just before and after: what each core does
        // when all of them play, so the ratio is eval's own cost, emulator start-up included.
        against(
            || raw_on_every_core(cores, reference),
            || {
                let start = Instant::now();
                let result = evaluate(
                    agent.weights(),
                    GameRules::default(),
                    eval_games,
                    0,
                    ActionChoice::Sample,
                    cores,
                )?;
                Ok(result.frames as f64 / start.elapsed().as_secs_f64())
            },
        )
    })?;

    Ok(BenchReport {
        backend: backend.to_string(),
        cores,
        seconds_per_figure: seconds,
        emulator_frames_per_s: emulator,
        environment_frames_per_s: environment,
        policy_forward_us: policy.forward_us,
        update_1000_steps_ms: policy.update_1000,
        update_5000_steps_ms: policy.update_5000,
        autodiff_update_1000_steps_ms: policy.autodiff_1000,
        autodiff_update_5000_steps_ms: policy.autodiff_5000,
        training_frames_per_s: training[0].frames_per_s,
        training,
        actor_critic,
        conv_training,
        parallel_training_frames_per_s: parallel,
        parallel_over_one_agent,
        batched_training_frames_per_s: batched,
        batched_over_one_trajectory,
        parallel_emulator_frames_per_s: parallel_emulator,
        eval_games,
        eval_frames_per_s: eval_fps,
        eval_per_core_ratio,
        rounds: ROUNDS,
        peak_resident_mb: peak,
    })
}
