//! Generalised advantage estimation (Schulman et al. 2016), as CleanRL's `ppo_atari.py` computes
//! it, over one emulator's rollout of T steps:
//!
//!   delta_t = r_t + gamma V(s_{t+1}) - V(s_t)
//!   A_t     = delta_t + gamma lambda A_{t+1}
//!
//! where an episode that goes on past the rollout's last step bootstraps from V of the
//! observation the next rollout starts from. Episodes may end inside the rollout: after a game's
//! end no value follows (V(s_{t+1}) = 0), after a cut (a step cap) V of the episode's last
//! observation does, and in both cases the advantage does not run on into the next episode.

/// How step t of a rollout ended, for the value that follows it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Next {
    /// The episode goes on: V(s_{t+1}) is the next step's value, or after the rollout's last
    /// step the bootstrap value.
    Continues,
    /// The game ended: nothing follows.
    Terminated,
    /// The episode was cut off: V of its last observation, bootstrapped.
    Truncated(f32),
}

/// The advantages A_t of one emulator's rollout: `rewards[t]` = r_t, the reward after a_t,
/// `values[t]` = V(s_t), `nexts[t]` how step t ended, and `bootstrap` V of the observation
/// after the last step (used when that step [`Next::Continues`]).
pub fn advantages(
    rewards: &[f32],
    values: &[f32],
    nexts: &[Next],
    bootstrap: f32,
    gamma: f32,
    lambda: f32,
) -> Vec<f32> {
    assert_eq!(rewards.len(), values.len(), "a value per step");
    assert_eq!(rewards.len(), nexts.len(), "an ending per step");
    let n = rewards.len();
    let mut advantages = vec![0.0; n];
    // A_{t+1}, within the same episode.
    let mut running = 0.0;
    for t in (0..n).rev() {
        let (next_value, continues) = match nexts[t] {
            Next::Continues if t + 1 < n => (values[t + 1], true),
            Next::Continues => (bootstrap, false),
            Next::Terminated => (0.0, false),
            Next::Truncated(value) => (value, false),
        };
        let delta = rewards[t] + gamma * next_value - values[t];
        running = if continues {
            delta + gamma * lambda * running
        } else {
            delta
        };
        advantages[t] = running;
    }
    advantages
}

/// The value targets: returns = A + V.
pub fn returns(advantages: &[f32], values: &[f32]) -> Vec<f32> {
    advantages.iter().zip(values).map(|(a, v)| a + v).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reinforce::reward_to_go;

    fn assert_close(a: &[f32], b: &[f32]) {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < 1e-5, "{a:?} vs {b:?}");
        }
    }

    /// Two episodes in a rollout of 5 steps, gamma 0.5: the first ends with the game at step 1,
    /// the second is cut off at step 3 (its last observation worth 4), and a third starts at
    /// step 4 and goes on past the rollout (the next observation worth 8).
    const REWARDS: [f32; 5] = [1.0, 0.0, 2.0, 0.0, 1.0];
    const VALUES: [f32; 5] = [0.5, 1.0, 0.25, 2.0, 1.0];
    const NEXTS: [Next; 5] = [
        Next::Continues,
        Next::Terminated,
        Next::Continues,
        Next::Truncated(4.0),
        Next::Continues,
    ];

    #[test]
    fn lambda_one_is_the_discounted_return_minus_the_value() {
        // By hand, from the last step back: G4 = 1 + 0.5 * 8 = 5; G3 = 0 + 0.5 * 4 = 2 (the cut
        // bootstraps from V of its last observation, not from the next episode); G2 = 2 + 0.5 *
        // G3 = 3; G1 = 0 (the game ended: nothing follows); G0 = 1 + 0.5 * G1 = 1. A = G - V.
        let a = advantages(&REWARDS, &VALUES, &NEXTS, 8.0, 0.5, 1.0);
        assert_close(&a, &[0.5, -1.0, 2.75, 0.0, 4.0]);
        assert_close(&returns(&a, &VALUES), &[1.0, 0.0, 3.0, 2.0, 5.0]);
    }

    #[test]
    fn lambda_one_over_a_whole_game_is_reinforces_reward_to_go_minus_the_value() {
        let rewards = [0.0, 1.0, 0.0, 0.0, -1.0, 1.0, 0.0];
        let values = [0.3, -0.2, 0.9, 0.0, 1.5, -0.7, 0.1];
        let mut nexts = [Next::Continues; 7];
        nexts[6] = Next::Terminated;
        // The bootstrap is never read: the game ended at the last step.
        let a = advantages(&rewards, &values, &nexts, f32::NAN, 0.99, 1.0);
        let expected: Vec<f32> = reward_to_go(&rewards, 0.99)
            .iter()
            .zip(&values)
            .map(|(g, v)| g - v)
            .collect();
        assert_close(&a, &expected);
    }

    #[test]
    fn lambda_zero_is_the_one_step_td_error() {
        // delta_t = r_t + 0.5 V(s_{t+1}) - V(s_t), V(s_{t+1}) = 0 after the game's end, 4 after
        // the cut, 8 past the rollout.
        let a = advantages(&REWARDS, &VALUES, &NEXTS, 8.0, 0.5, 0.0);
        let deltas = [
            1.0 + 0.5 * 1.0 - 0.5,
            0.0 - 1.0,
            2.0 + 0.5 * 2.0 - 0.25,
            0.0 + 0.5 * 4.0 - 2.0,
            1.0 + 0.5 * 8.0 - 1.0,
        ];
        assert_close(&a, &deltas);
    }

    #[test]
    fn lambda_between_weighs_the_td_errors_within_each_episode_only() {
        // gamma lambda = 0.25: A4 = 4; A3 = 0 (cut: A4 belongs to the next episode); A2 = 2.75
        // + 0.25 * 0; A1 = -1 (game end); A0 = 1 + 0.25 * -1.
        let a = advantages(&REWARDS, &VALUES, &NEXTS, 8.0, 0.5, 0.5);
        assert_close(&a, &[0.75, -1.0, 2.75, 0.0, 4.0]);
    }

    #[test]
    fn truncation_bootstraps_from_v_and_a_game_end_does_not() {
        let rewards = [1.0];
        let values = [0.0];
        let cut = advantages(&rewards, &values, &[Next::Truncated(10.0)], 0.0, 0.9, 0.95);
        assert_close(&cut, &[1.0 + 0.9 * 10.0]);
        let ended = advantages(&rewards, &values, &[Next::Terminated], 10.0, 0.9, 0.95);
        assert_close(&ended, &[1.0]);
        let going_on = advantages(&rewards, &values, &[Next::Continues], 10.0, 0.9, 0.95);
        assert_close(&going_on, &[1.0 + 0.9 * 10.0]);
        assert!(advantages(&[], &[], &[], 1.0, 0.9, 0.95).is_empty());
    }
}
