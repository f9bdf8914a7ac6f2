//! Pong through the `Environment` trait, on the real emulator.

use pong_env::{
    ActionSet, EnvError, Environment, GameRules, Info, Observation, ObservationKind, Pong,
    PongConfig, Step,
};

/// Plays one episode with actions from `policy(step index)`; returns the steps.
fn play(
    env: &mut impl Environment,
    seed: Option<u64>,
    policy: impl Fn(usize) -> usize,
) -> Vec<Step> {
    play_from_reset(env, seed, policy).1
}

/// [`play`], also returning the reset's observation and info.
fn play_from_reset(
    env: &mut impl Environment,
    seed: Option<u64>,
    policy: impl Fn(usize) -> usize,
) -> ((Observation, Info), Vec<Step>) {
    let start = env.reset(seed).unwrap();
    let mut steps = Vec::new();
    loop {
        let step = env.step(policy(steps.len())).unwrap();
        let done = step.done();
        steps.push(step);
        if done {
            return (start, steps);
        }
    }
}

/// A fixed action sequence that is not trivially periodic.
fn scrambled(t: usize) -> usize {
    ((t * 2_654_435_761) >> 7) % 2
}

fn rewards(steps: &[Step]) -> Vec<f32> {
    steps.iter().map(|s| s.reward).collect()
}

fn observations(steps: &[Step]) -> Vec<&Observation> {
    steps.iter().map(|s| &s.observation).collect()
}

#[test]
fn a_whole_game_ends_at_21_and_its_reward_is_the_point_difference() {
    let mut pong = Pong::new(PongConfig::default()).unwrap();
    for seed in [1, 2] {
        let steps = play(&mut pong, Some(seed), scrambled);
        let last = steps.last().unwrap();
        assert!(last.terminated && !last.truncated);
        let info = last.info;
        assert_eq!(info.agent_points.max(info.computer_points), 21);
        let total: f32 = rewards(&steps).iter().sum();
        assert_eq!(
            total,
            info.agent_points as f32 - info.computer_points as f32
        );
        // frameskip 4: every step is 4 emulator frames.
        assert_eq!(info.episode_frames, 4 * steps.len() as u64);
        assert_eq!(info.episode_steps, steps.len() as u64);
        // Points are counted as they happen.
        let points: u32 = steps
            .iter()
            .filter(|s| s.reward != 0.0)
            .map(|s| s.reward.abs() as u32)
            .sum();
        assert_eq!(points, info.agent_points + info.computer_points);
        assert!(steps[..steps.len() - 1].iter().all(|s| !s.done()));
        assert!(matches!(pong.step(0), Err(EnvError::EpisodeOver)));
    }
}

#[test]
fn the_same_seed_and_actions_give_the_same_trajectory() {
    let mut a = Pong::new(PongConfig::default()).unwrap();
    let mut b = Pong::new(PongConfig {
        seed: 99,
        ..PongConfig::default()
    })
    .unwrap();
    let first = play(&mut a, Some(7), scrambled);
    let second = play(&mut b, Some(7), scrambled);
    assert_eq!(rewards(&first), rewards(&second));
    assert_eq!(observations(&first), observations(&second));
    // Re-seeding the same instance replays it too.
    let again = play(&mut a, Some(7), scrambled);
    assert_eq!(observations(&first), observations(&again));
}

#[test]
fn without_sticky_actions_the_trajectory_depends_on_the_actions_alone() {
    let config = |seed| PongConfig {
        rules: GameRules {
            sticky_action_probability: 0.0,
            ..GameRules::default()
        },
        max_steps: Some(1500),
        seed,
        ..PongConfig::default()
    };
    let mut a = Pong::new(config(1)).unwrap();
    let mut b = Pong::new(config(2)).unwrap();
    let first = play(&mut a, Some(11), scrambled);
    let second = play(&mut b, Some(12), scrambled);
    assert_eq!(observations(&first), observations(&second));
    assert_eq!(rewards(&first), rewards(&second));
}

#[test]
fn with_sticky_actions_the_seed_changes_outcomes() {
    let config = PongConfig {
        max_steps: Some(1500),
        ..PongConfig::default()
    };
    let mut pong = Pong::new(config).unwrap();
    let first = play(&mut pong, Some(11), scrambled);
    let second = play(&mut pong, Some(12), scrambled);
    assert_ne!(observations(&first), observations(&second));
}

#[test]
fn the_step_cap_truncates() {
    let mut pong = Pong::new(PongConfig {
        max_steps: Some(100),
        ..PongConfig::default()
    })
    .unwrap();
    let steps = play(&mut pong, Some(3), scrambled);
    assert_eq!(steps.len(), 100);
    let last = steps.last().unwrap();
    assert!(last.truncated && !last.terminated);
    assert!(steps[..99].iter().all(|s| !s.done()));
    // A reset after truncation starts a fresh game.
    let (_, info) = pong.reset(None).unwrap();
    assert_eq!(
        (info.agent_points, info.computer_points, info.episode_steps),
        (0, 0, 0)
    );
}

#[test]
fn the_emulator_frame_cap_truncates() {
    let mut pong = Pong::new(PongConfig {
        max_frames_per_episode: 200,
        ..PongConfig::default()
    })
    .unwrap();
    let steps = play(&mut pong, Some(3), scrambled);
    assert!(steps.last().unwrap().truncated);
    assert_eq!(steps.len(), 50);
}

#[test]
fn actions_outside_the_set_are_errors() {
    let mut pong = Pong::new(PongConfig::default()).unwrap();
    assert_eq!(pong.num_actions(), 2);
    pong.reset(Some(1)).unwrap();
    match pong.step(2) {
        Err(EnvError::InvalidAction {
            action: 2,
            num_actions: 2,
        }) => {}
        other => panic!("expected an invalid action error, got {other:?}"),
    }
    // NOOP first, then the paper's two in their order.
    assert_eq!(ActionSet::PaperNoop.ale_actions(), [0, 3, 4]);
    for (action_set, count) in [(ActionSet::Minimal, 6), (ActionSet::PaperNoop, 3)] {
        let mut env = Pong::new(PongConfig {
            action_set,
            ..PongConfig::default()
        })
        .unwrap();
        assert_eq!(env.num_actions(), count);
        env.reset(Some(1)).unwrap();
        env.step(count - 1).unwrap();
        assert!(env.step(count).is_err());
    }
}

#[test]
fn impossible_settings_are_refused() {
    for config in [
        PongConfig {
            rules: GameRules {
                frameskip: 0,
                ..GameRules::default()
            },
            ..PongConfig::default()
        },
        PongConfig {
            rules: GameRules {
                sticky_action_probability: 1.5,
                ..GameRules::default()
            },
            ..PongConfig::default()
        },
        PongConfig {
            max_steps: Some(0),
            ..PongConfig::default()
        },
        PongConfig {
            rules: GameRules {
                noop_max: pong_env::MAX_NOOP + 1,
                ..GameRules::default()
            },
            ..PongConfig::default()
        },
    ] {
        assert!(matches!(Pong::new(config), Err(EnvError::InvalidConfig(_))));
    }
}

/// Pong without sticky actions, keeping the raw frames, reset with seed 1: the start the two
/// real-frame preprocessing tests work by hand.
fn seed_1_with_frames() -> (Pong, Observation) {
    let config = PongConfig {
        rules: GameRules {
            sticky_action_probability: 0.0,
            ..GameRules::default()
        },
        keep_frame: true,
        ..PongConfig::default()
    };
    let mut pong = Pong::new(config).unwrap();
    let (first, _) = pong.reset(Some(1)).unwrap();
    (pong, first)
}

/// Hand-worked from the screen: after a reset with seed 1 and no sticky actions, the agent's
/// paddle (screen columns 140-143, 16 rows) is the only object on the playfield: 8 preprocessed
/// rows x 2 columns at columns 70-71. After 30 steps up, the agent's paddle is cut by the top of
/// the crop (3 rows left), the computer's paddle (screen columns 16-19) has come in at columns
/// 8-9, and the ball, screen rows 170-173 and columns 21-22, shows on kept rows 171 and 173 and
/// kept column 22: inputs (68, 11) and (69, 11).
#[test]
fn preprocessing_of_real_frames() {
    let (mut pong, first) = seed_1_with_frames();
    let at = |row: u32, col: u32| row * 80 + col;
    let agent_paddle: Vec<u32> = (31..=38).flat_map(|r| [at(r, 70), at(r, 71)]).collect();
    assert!(agent_paddle.iter().all(|i| first.active().contains(i)));
    assert_eq!(first.active().len(), 18);

    let mut last = None;
    for _ in 0..30 {
        last = Some(pong.step(0).unwrap());
    }
    let obs = last.unwrap().observation;
    let mut expected: Vec<u32> = (0..=2).flat_map(|r| [at(r, 70), at(r, 71)]).collect();
    expected.extend((67..=74).flat_map(|r| [at(r, 8), at(r, 9)]));
    expected.extend([at(68, 11), at(69, 11)]);
    expected.sort_unstable();
    assert_eq!(obs.active(), expected.as_slice());

    // The raw frame is there on request, and preprocessing it again gives the same inputs.
    let frame = obs.frame().unwrap();
    assert_eq!(frame.len(), 210 * 160 * 3);
    assert_eq!(pong_env::preprocess(frame), expected);
    let ball = |y: usize, x: usize| &frame[(y * 160 + x) * 3..(y * 160 + x) * 3 + 3];
    assert_eq!(ball(171, 22), [236, 236, 236]);
    assert_eq!(
        obs.to_dense().iter().filter(|&&v| v == 1.0).count(),
        expected.len()
    );
}

/// The Atari papers' preprocessing of the same two real frames, hand-worked from the screen
/// (an output pixel covers 2.5 screen rows and 1.905 columns). At the reset the game shows its
/// start colours: output column 74 (screen columns 140.95-142.86) lies inside the agent's
/// paddle (101, 111, 228: luminance 30.19 + 65.16 + 25.99 = 121.3), rows 39-43 (screen rows
/// 97.5-110) too; the playfield (109, 118, 43) is 106.75, so 107. After 30 steps the playfield
/// is (144, 72, 17), 87.24, and the ball (236, 236, 236, screen rows 170-173, columns 21-22)
/// fills output pixel (68, 11) but for a sliver of playfield: 2.5 x (0.048 x 87 + 1.857 x
/// 236) / 4.762 = 232.3.
#[test]
fn atari_preprocessing_of_real_frames() {
    use pong_env::atari::{grayscale, resize_84, FrameStack, ATARI_INPUT_SIZE, ATARI_SIDE};
    let (mut pong, first) = seed_1_with_frames();
    let image = |obs: &Observation| resize_84(&grayscale(obs.frame().unwrap()), 210, 160);
    let at = |row: usize, col: usize| row * ATARI_SIDE + col;
    let start = image(&first);
    for row in 39..=43 {
        assert_eq!(start[at(row, 74)], 121, "paddle, row {row}");
    }
    assert_eq!(start[at(40, 40)], 107, "playfield");
    let mut stack = FrameStack::default();
    stack.reset(start.clone());
    let mut last = None;
    for _ in 0..30 {
        last = Some(pong.step(0).unwrap());
    }
    let later = image(&last.unwrap().observation);
    assert_eq!(later[at(68, 11)], 232, "ball");
    assert_eq!(later[at(40, 40)], 87, "playfield");
    stack.push(later.clone());
    let stacked = stack.stacked();
    assert_eq!(stacked.len(), ATARI_INPUT_SIZE);
    assert_eq!(&stacked[..ATARI_SIDE * ATARI_SIDE], start.as_slice());
    assert_eq!(&stacked[3 * ATARI_SIDE * ATARI_SIDE..], later.as_slice());
}

/// `ObservationKind::Atari` against the preprocessing done by hand on the frames of an
/// emulator playing one frame a step: each image is the 84 x 84 luminance of the maximum of a
/// step's last two frames, the stack shifts by one image a step, a reset fills it with the
/// first image, and the saved start gives back the first reset's stack.
#[test]
fn atari_observations_are_the_max_of_two_frames_resized_and_stacked() {
    use pong_env::atari::{grayscale, max_of, resize_84, ATARI_INPUT_SIZE, ATARI_SIDE};
    let image_size = ATARI_SIDE * ATARI_SIDE;
    let images = |obs: &Observation| -> Vec<Vec<u8>> {
        assert_eq!(obs.pixels().len(), ATARI_INPUT_SIZE);
        obs.pixels()
            .chunks(image_size)
            .map(<[u8]>::to_vec)
            .collect()
    };
    let still = PongConfig {
        rules: GameRules {
            sticky_action_probability: 0.0,
            ..GameRules::default()
        },
        ..PongConfig::default()
    };
    let mut atari = Pong::new(PongConfig {
        observation: ObservationKind::Atari,
        ..still.clone()
    })
    .unwrap();
    assert_eq!(atari.observation_size(), ATARI_INPUT_SIZE);
    let mut frames = Pong::new(PongConfig {
        rules: GameRules {
            frameskip: 1,
            ..still.rules
        },
        keep_frame: true,
        ..still
    })
    .unwrap();
    let (first, _) = atari.reset(Some(1)).unwrap();
    let (first_frame, _) = frames.reset(Some(1)).unwrap();
    let gray = |obs: &Observation| grayscale(obs.frame().unwrap());
    let start = resize_84(&gray(&first_frame), 210, 160);
    assert_eq!(
        images(&first),
        vec![start.clone(); 4],
        "a reset fills the stack"
    );
    let mut previous = images(&first);
    for t in 0..40 {
        let action = scrambled(t);
        let step = atari.step(action).unwrap();
        let mut last_two = Vec::new();
        for _ in 0..4 {
            last_two.push(gray(&frames.step(action).unwrap().observation));
        }
        let expected = resize_84(&max_of(&last_two[2], &last_two[3]), 210, 160);
        let now = images(&step.observation);
        assert_eq!(now[3], expected, "step {t}: the newest image");
        assert_eq!(now[..3], previous[1..], "step {t}: the stack shifts by one");
        previous = now;
    }
    // The ball and both paddles are in play: the images are not all one colour.
    assert!(previous[3].iter().any(|&p| p != previous[3][0]));
    let (again, _) = atari.reset(Some(1)).unwrap();
    assert_eq!(
        again, first,
        "a later reset starts from the first one's stack"
    );
}

#[test]
fn a_seeded_reset_replays_an_episode_whatever_came_before() {
    let config = PongConfig {
        max_steps: Some(800),
        ..PongConfig::default()
    };
    let mut fresh = Pong::new(config.clone()).unwrap();
    let expected = play(&mut fresh, Some(21), scrambled);
    // Another instance, after a whole game and a cut-off one, plays the same episode.
    let mut used = Pong::new(PongConfig { seed: 3, ..config }).unwrap();
    play(&mut used, None, |t| t % 2);
    play(&mut used, Some(4), scrambled);
    let again = play(&mut used, Some(21), scrambled);
    assert_eq!(observations(&expected), observations(&again));
    assert_eq!(rewards(&expected), rewards(&again));
}

#[test]
#[ignore = "long: plays many whole games, about 1 minute"]
fn later_resets_start_the_game_that_ales_reset_starts() {
    // The first reset of an instance is ALE's own; later ones return to the state it left.
    // The reference is an emulator that has played the same and is then reset by ALE
    // (`reset_through_ale`): not the saved state, but what a reset of a played machine gives.
    // Played before: a whole game, then a cut-off episode with points in it (which leaves
    // another screen and other counters behind). Then a whole game with sticky actions: every
    // observation, the reset's included, reward and info must agree.
    for observation in [
        ObservationKind::Frame,
        ObservationKind::Difference,
        ObservationKind::FrameAndDifference,
    ] {
        for keep_frame in [false, true] {
            let config = PongConfig {
                observation,
                keep_frame,
                ..PongConfig::default()
            };
            let case = format!("{observation:?}, keep_frame {keep_frame}");
            let mut restored = Pong::new(config.clone()).unwrap();
            let mut reference = Pong::new(config).unwrap();
            for pong in [&mut restored, &mut reference] {
                let game = play(pong, Some(2), |t| t % 2);
                assert!(game.last().unwrap().terminated, "{case}");
                pong.reset(Some(3)).unwrap();
                for t in 0..600 {
                    assert!(!pong.step(scrambled(t)).unwrap().done(), "{case}");
                }
                let info = pong.info();
                assert!(info.agent_points + info.computer_points > 0, "{case}");
            }
            assert_eq!(restored.info(), reference.info(), "{case}");

            let restored_start = restored.reset(Some(8)).unwrap();
            let reference_start = reference.reset_through_ale(Some(8)).unwrap();
            assert_eq!(restored_start, reference_start, "{case}");
            let mut steps = 0;
            loop {
                let action = scrambled(steps);
                let (a, b) = (
                    restored.step(action).unwrap(),
                    reference.step(action).unwrap(),
                );
                steps += 1;
                assert_eq!(a.observation, b.observation, "{case}, step {steps}");
                assert_eq!(
                    (a.reward, a.terminated, a.truncated, a.info),
                    (b.reward, b.terminated, b.truncated, b.info),
                    "{case}, step {steps}"
                );
                if a.done() {
                    assert!(a.terminated, "{case}: a whole game");
                    break;
                }
            }
        }
    }
}

#[test]
fn total_frames_keep_counting_across_restored_resets() {
    let mut pong = Pong::new(PongConfig {
        max_steps: Some(200),
        ..PongConfig::default()
    })
    .unwrap();
    let first = play(&mut pong, Some(1), scrambled);
    let second = play(&mut pong, Some(2), scrambled);
    let (first, second) = (first.last().unwrap().info, second.last().unwrap().info);
    assert_eq!(first.total_frames, first.episode_frames);
    assert_eq!(
        second.total_frames,
        first.episode_frames + second.episode_frames
    );
}

#[test]
fn difference_observations_are_the_change_between_frames() {
    use pong_env::{frame_difference, ObservationKind, INPUT_SIZE};
    let config = PongConfig {
        max_steps: Some(200),
        ..PongConfig::default()
    };
    let mut frames = Pong::new(config.clone()).unwrap();
    let mut differences = Pong::new(PongConfig {
        observation: ObservationKind::Difference,
        ..config
    })
    .unwrap();
    assert_eq!(differences.observation_size(), 2 * INPUT_SIZE);
    let (first_frame, _) = frames.reset(Some(5)).unwrap();
    let (first_difference, _) = differences.reset(Some(5)).unwrap();
    assert!(
        first_difference.active().is_empty(),
        "nothing has moved yet"
    );
    let mut previous = first_frame.active().to_vec();
    let mut moving = 0;
    for t in 0..200 {
        let f = frames.step(scrambled(t)).unwrap();
        let d = differences.step(scrambled(t)).unwrap();
        assert_eq!(
            d.observation.active(),
            frame_difference(&previous, f.observation.active())
        );
        moving += usize::from(!d.observation.active().is_empty());
        previous = f.observation.active().to_vec();
    }
    assert!(
        moving > 100,
        "the ball and paddles move in most steps ({moving})"
    );
}

#[test]
fn frame_and_difference_observations_are_the_frame_then_its_difference() {
    use pong_env::{ObservationKind, INPUT_SIZE};
    let config = PongConfig {
        max_steps: Some(200),
        ..PongConfig::default()
    };
    let mut differences = Pong::new(PongConfig {
        observation: ObservationKind::Difference,
        ..config.clone()
    })
    .unwrap();
    let mut both = Pong::new(PongConfig {
        observation: ObservationKind::FrameAndDifference,
        ..config.clone()
    })
    .unwrap();
    let mut frames = Pong::new(config).unwrap();
    assert_eq!(both.observation_size(), 3 * INPUT_SIZE);
    let expected = |frame: &[u32], difference: &[u32]| -> Vec<u32> {
        let shifted = difference.iter().map(|&i| i + INPUT_SIZE as u32);
        frame.iter().copied().chain(shifted).collect()
    };
    let (f, _) = frames.reset(Some(5)).unwrap();
    let (d, _) = differences.reset(Some(5)).unwrap();
    let (b, _) = both.reset(Some(5)).unwrap();
    assert!(!f.active().is_empty() && d.active().is_empty());
    assert_eq!(b.active(), expected(f.active(), d.active()));
    for t in 0..200 {
        let f = frames.step(scrambled(t)).unwrap().observation;
        let d = differences.step(scrambled(t)).unwrap().observation;
        let b = both.step(scrambled(t)).unwrap().observation;
        assert_eq!(b.active(), expected(f.active(), d.active()), "step {t}");
        assert_eq!(b.size(), 3 * INPUT_SIZE);
    }
}

#[test]
fn frame_difference_and_action_observations_end_with_the_agents_previous_choice() {
    use pong_env::INPUT_SIZE;
    // Paper-noop actions are NOOP (ALE 0), up (RIGHT, ALE 3) and down (LEFT, ALE 4). Under
    // sticky probability 1 the emulator plays NOOP forever, yet the input is the agent's choice.
    for sticky_action_probability in [0.25, 1.0] {
        let config = PongConfig {
            rules: GameRules {
                sticky_action_probability,
                ..GameRules::default()
            },
            action_set: ActionSet::PaperNoop,
            max_steps: Some(150),
            ..PongConfig::default()
        };
        let mut both = Pong::new(PongConfig {
            observation: ObservationKind::FrameAndDifference,
            ..config.clone()
        })
        .unwrap();
        let mut with_action = Pong::new(PongConfig {
            observation: ObservationKind::FrameDifferenceAndAction,
            ..config
        })
        .unwrap();
        assert_eq!(with_action.observation_size(), 3 * INPUT_SIZE + 18);
        let with_choice = |b: &Observation, ale_action: u32| -> Vec<u32> {
            let mut inputs = b.active().to_vec();
            inputs.push(3 * INPUT_SIZE as u32 + ale_action);
            inputs
        };
        for episode in 0..2 {
            let (b, _) = both.reset(Some(episode)).unwrap();
            let (a, _) = with_action.reset(Some(episode)).unwrap();
            // An episode starts after a NOOP, whatever the last one ended with.
            assert_eq!(
                a.active(),
                with_choice(&b, 0),
                "p {sticky_action_probability}"
            );
            assert_eq!(a.size(), 3 * INPUT_SIZE + 18);
            for t in 0..150 {
                let action = (t * 7 + t / 5) % 3;
                let b = both.step(action).unwrap().observation;
                let a = with_action.step(action).unwrap().observation;
                let ale_action = [0, 3, 4][action];
                let case = format!("p {sticky_action_probability}, step {t}");
                assert_eq!(a.active(), with_choice(&b, ale_action), "{case}");
            }
            if sticky_action_probability == 1.0 {
                assert_eq!(
                    with_action.last_frame_action(),
                    0,
                    "the emulator played NOOP"
                );
            }
        }
    }
}

#[test]
fn observations_are_the_same_whether_or_not_the_rgb_frame_is_kept() {
    // Without the frame, the screen is preprocessed from ALE's palette indices.
    let config = PongConfig {
        max_steps: Some(600),
        ..PongConfig::default()
    };
    let mut plain = Pong::new(config.clone()).unwrap();
    let mut with_frames = Pong::new(PongConfig {
        keep_frame: true,
        ..config
    })
    .unwrap();
    let a = play(&mut plain, Some(8), scrambled);
    let b = play(&mut with_frames, Some(8), scrambled);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.observation.active(), y.observation.active());
        assert_eq!(
            pong_env::preprocess(y.observation.frame().unwrap()),
            x.observation.active()
        );
    }
}

#[test]
#[ignore = "long: many emulators on many threads, about 30 s"]
fn emulators_made_and_dropped_on_many_threads_at_once_play_correctly() {
    // ALE's construction writes state shared between instances (a static string); the crate
    // serialises it. Unserialised, emulators made at once on four threads corrupted the heap.
    let expected = {
        let mut pong = Pong::new(PongConfig::default()).unwrap();
        play(&mut pong, Some(3), scrambled)
    };
    std::thread::scope(|scope| {
        for _ in 0..8 {
            scope.spawn(|| {
                for _ in 0..8 {
                    let mut pong = Pong::new(PongConfig::default()).unwrap();
                    pong.reset(Some(1)).unwrap();
                    pong.step(0).unwrap();
                }
            });
        }
    });
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..8)
            .map(|_| {
                scope.spawn(|| {
                    let mut pong = Pong::new(PongConfig::default()).unwrap();
                    play(&mut pong, Some(3), scrambled)
                })
            })
            .collect();
        for h in handles {
            let steps = h.join().unwrap();
            assert_eq!(observations(&steps), observations(&expected));
            assert_eq!(rewards(&steps), rewards(&expected));
        }
    });
}

/// From a reset with the configured seed: steps, one frame each, alternating the two actions, resetting when an episode ends; calls
/// `frame(previous, requested, played)` with the raw ALE actions of the step's last frame.
fn play_frames(pong: &mut Pong, steps: usize, mut frame: impl FnMut(i32, i32, i32)) {
    let actions = pong.config().action_set.ale_actions();
    pong.reset(None).unwrap();
    assert_eq!(pong.last_frame_action(), NOOP, "a reset's first action");
    for t in 0..steps {
        let previous = pong.last_frame_action();
        let step = pong.step(t % 2).unwrap();
        frame(previous, actions[t % 2], pong.last_frame_action());
        if step.done() {
            pong.reset(None).unwrap();
            assert_eq!(pong.last_frame_action(), NOOP, "a reset's first action");
        }
    }
}

/// ALE's no-op, the action of an episode before its first frame.
const NOOP: i32 = 0;

#[test]
fn with_sticky_probability_1_the_emulator_plays_the_episodes_first_action_forever() {
    // An episode starts as if a no-op had been played (as in ALE's reset); with p = 1 every
    // frame repeats it, whatever the agent asks for: the paddle never moves.
    let mut sticky = Pong::new(PongConfig {
        rules: GameRules {
            sticky_action_probability: 1.0,
            ..GameRules::default()
        },
        ..PongConfig::default()
    })
    .unwrap();
    let mut noop = Pong::new(PongConfig {
        rules: GameRules {
            sticky_action_probability: 0.0,
            ..GameRules::default()
        },
        action_set: ActionSet::Minimal,
        ..PongConfig::default()
    })
    .unwrap();
    let mut moving = Pong::new(PongConfig {
        rules: GameRules {
            sticky_action_probability: 0.0,
            ..GameRules::default()
        },
        ..PongConfig::default()
    })
    .unwrap();
    for (episode, seed) in [Some(1), None].into_iter().enumerate() {
        let start = sticky.reset(seed).unwrap();
        assert_eq!(sticky.last_frame_action(), NOOP);
        let mut steps = Vec::new();
        loop {
            // Both of the paper's actions, neither a no-op.
            let step = sticky.step(scrambled(steps.len())).unwrap();
            assert_eq!(sticky.last_frame_action(), NOOP, "step {}", steps.len());
            let done = step.done();
            steps.push(step);
            if done {
                break;
            }
        }
        assert!(steps.last().unwrap().terminated, "a whole game");
        // The same as choosing the no-op every step with no sticky actions.
        let (noop_start, noop_steps) = play_from_reset(&mut noop, seed, |_| 0);
        assert_eq!(start, noop_start);
        assert_eq!(observations(&steps), observations(&noop_steps));
        assert_eq!(rewards(&steps), rewards(&noop_steps));
        // And not what the actions asked for would have given.
        if episode == 0 {
            let asked = play(&mut moving, seed, scrambled);
            let n = asked.len().min(steps.len()).min(100);
            assert_ne!(observations(&steps[..n]), observations(&asked[..n]));
        }
    }
}

#[test]
fn with_sticky_probability_a_quarter_a_quarter_of_changed_actions_are_not_played() {
    // One frame a step, so the last frame's action is every frame's. On a frame that asks
    // for another action than the previous frame played, the previous one is played again
    // with probability p; otherwise the one asked for is played.
    let p = 0.25;
    let mut pong = Pong::new(PongConfig {
        rules: GameRules {
            frameskip: 1,
            sticky_action_probability: p as f32,
            ..GameRules::default()
        },
        seed: 5,
        ..PongConfig::default()
    })
    .unwrap();
    let (mut changes, mut repeated) = (0u64, 0u64);
    play_frames(&mut pong, 100_000, |previous, requested, played| {
        if requested == previous {
            assert_eq!(played, requested);
        } else {
            changes += 1;
            repeated += u64::from(played == previous);
            assert!(played == previous || played == requested);
        }
    });
    let share = repeated as f64 / changes as f64;
    let standard_error = (p * (1.0 - p) / changes as f64).sqrt();
    assert!(changes > 70_000, "{changes} frames changed the action");
    assert!(
        (share - p).abs() < 5.0 * standard_error,
        "{share} of {changes} changes were not played, expected {p} +- {standard_error}"
    );
}

#[test]
#[ignore = "long: plays many whole games, about 1 minute"]
fn sticky_actions_are_decided_frame_by_frame() {
    // Four frames a step, each sticky with probability p: the step's last frame still plays
    // the previous step's action only if all four were sticky, with probability p^4.
    let p: f64 = 0.25;
    let mut pong = Pong::new(PongConfig {
        rules: GameRules {
            sticky_action_probability: p as f32,
            ..GameRules::default()
        },
        seed: 6,
        ..PongConfig::default()
    })
    .unwrap();
    let (mut changes, mut repeated) = (0u64, 0u64);
    play_frames(&mut pong, 40_000, |previous, requested, played| {
        if requested != previous {
            changes += 1;
            repeated += u64::from(played == previous);
        }
    });
    let expected = p.powi(4);
    let share = repeated as f64 / changes as f64;
    let standard_error = (expected * (1.0 - expected) / changes as f64).sqrt();
    assert!(changes > 35_000, "{changes} steps changed the action");
    assert!(
        (share - expected).abs() < 5.0 * standard_error,
        "{share} of {changes} changes were not played by the last frame, expected {expected} +- {standard_error}"
    );
}

#[test]
fn a_no_op_start_is_1_to_noop_max_noop_frames_drawn_from_the_episodes_seed() {
    let config = |noop_max, frameskip| PongConfig {
        rules: GameRules {
            sticky_action_probability: 0.0,
            noop_max,
            frameskip,
        },
        action_set: ActionSet::PaperNoop,
        max_steps: Some(300),
        ..PongConfig::default()
    };
    // Frames ALE plays in its own reset, before any no-op.
    let mut plain = Pong::new(config(0, 1)).unwrap();
    let ale_reset = plain.reset(Some(1)).unwrap().1.episode_frames;
    let mut pong = Pong::new(config(30, 4)).unwrap();
    let mut reference = Pong::new(config(30, 4)).unwrap();
    let mut noops = std::collections::BTreeSet::new();
    for seed in 0..60 {
        let (observation, info) = pong.reset(Some(seed)).unwrap();
        let k = info.episode_frames - ale_reset;
        assert!((1..=30).contains(&k), "seed {seed}: {k} no-ops");
        noops.insert(k);
        // The first observation is the frame after the k no-ops: that of an emulator without
        // no-op starts that played k NOOP frames.
        plain.reset(Some(1)).unwrap();
        let mut after = None;
        for _ in 0..k {
            after = Some(plain.step(0).unwrap().observation);
        }
        assert_eq!(Some(&observation), after.as_ref(), "seed {seed}");
        // ALE's own reset starts the same game, from the same seed.
        assert_eq!(
            (observation, info),
            reference.reset_through_ale(Some(seed)).unwrap(),
            "seed {seed}"
        );
    }
    assert!(
        noops.len() >= 20,
        "the no-ops spread over 1..=30: {noops:?}"
    );
    // An episode is a function of its seed and actions: replayed, the same trajectory.
    let first = play(&mut pong, Some(7), scrambled);
    play(&mut pong, Some(8), scrambled);
    assert_eq!(
        observations(&first),
        observations(&play(&mut pong, Some(7), scrambled))
    );
}
