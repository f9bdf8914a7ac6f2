//! The adapter through burn-rl's own trait, on the real emulator.

use burn_rl::{Batchable, Environment};
use pong_burn_rl::{PongAction, PongActions, PongEnv, PongState, PongStates};
use pong_env::{ActionSet, PongConfig};

/// Plays until the episode ends with the actions of `policy(step)`; the steps' rewards and
/// whether it ended terminated (not truncated).
fn play(env: &mut PongEnv, policy: impl Fn(usize) -> PongAction) -> (Vec<f64>, bool) {
    let mut rewards = Vec::new();
    loop {
        let step = env.step(policy(rewards.len()));
        rewards.push(step.reward);
        assert_eq!(step.next_state, env.state());
        if step.done || step.truncated {
            return (rewards, step.done);
        }
    }
}

fn alternating(t: usize) -> PongAction {
    PongAction::from_index((t / 7) % 2)
}

#[test]
fn a_whole_game_through_burn_rl_ends_at_21_with_the_point_difference_as_its_return() {
    let mut env = PongEnv::new(PongConfig::default(), 3).unwrap();
    let (rewards, terminated) = play(&mut env, alternating);
    assert!(terminated);
    let info = env.state().info;
    assert_eq!(info.agent_points.max(info.computer_points), 21);
    let total: f64 = rewards.iter().sum();
    assert_eq!(
        total,
        f64::from(info.agent_points) - f64::from(info.computer_points)
    );
    // Stepping on begins the next episode, seeded anew.
    assert_eq!(env.episodes(), 1);
    env.step(PongAction::Up);
    assert_eq!(env.episodes(), 2);
    assert_eq!(env.state().info.episode_steps, 1);
}

#[test]
fn the_same_seed_plays_the_same_episodes_and_a_step_cap_truncates() {
    let config = PongConfig {
        max_steps: Some(300),
        ..PongConfig::default()
    };
    let mut a = PongEnv::new(config.clone(), 5).unwrap();
    let mut b = PongEnv::new(config.clone(), 5).unwrap();
    for _ in 0..2 {
        let (ra, terminated) = play(&mut a, alternating);
        let (rb, _) = play(&mut b, alternating);
        assert!(!terminated, "cut off by the step cap");
        assert_eq!(ra.len(), 300);
        assert_eq!(ra, rb);
        assert_eq!(a.state(), b.state());
        a.reset();
        b.reset();
    }
    let mut c = PongEnv::new(config, 6).unwrap();
    let first = |env: &mut PongEnv| -> Vec<PongState> {
        (0..200)
            .map(|t| env.step(alternating(t)).next_state)
            .collect()
    };
    a.reset();
    assert_ne!(first(&mut a), first(&mut c), "another seed, other episodes");
}

#[test]
fn only_the_papers_actions_are_taken_and_batches_round_trip() {
    let minimal = PongConfig {
        action_set: ActionSet::Minimal,
        ..PongConfig::default()
    };
    assert!(PongEnv::new(minimal, 0).is_err());
    assert_eq!(PongAction::from_index(0), PongAction::Up);
    assert_eq!(PongAction::from_index(1), PongAction::Down);
    assert_eq!(PongAction::Down.index(), 1);

    let env = PongEnv::new(PongConfig::default(), 0).unwrap();
    let states = PongStates::batch(vec![env.state().into(), env.state().into()]);
    assert_eq!(states.0.len(), 2);
    assert_eq!(states.clone().unbatch().len(), 2);
    let actions = PongActions::batch(vec![PongAction::Up.into(), PongAction::Down.into()]);
    let single: Vec<PongAction> = actions
        .unbatch()
        .into_iter()
        .map(PongAction::from)
        .collect();
    assert_eq!(single, vec![PongAction::Up, PongAction::Down]);
}
