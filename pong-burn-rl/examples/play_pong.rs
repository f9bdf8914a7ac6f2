//! A few games of Pong driven through Burn's RL interfaces: the environment is
//! `burn_rl::Environment` ([`PongEnv`]) and the agent a `burn_rl::Policy` over this project's
//! policy network, batched over several environments at once.
//!
//! ```sh
//! cargo run --release -p pong-burn-rl --example play_pong                # an untrained policy
//! cargo run --release -p pong-burn-rl --example play_pong -- artifacts/fast/fast/model.mpk
//! ```
//!
//! A trained model must see what it was trained on: this plays the paper's single-frame
//! observation, so give it a run that used `observation = "frame"` (exp1, exp2, agent4).

use std::path::PathBuf;

use burn::backend::NdArray;
use burn::module::Module;
use burn::prelude::Backend;
use burn_rl::{Batchable, Environment, Policy, PolicyState};
use model::{ActiveInputs, PolicyConfig};
use pong_burn_rl::{PongAction, PongActions, PongEnv, PongStates};
use pong_env::PongConfig;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Games to play, each on its own environment, stepped together as one batch.
const GAMES: usize = 3;

/// The paper's network as a burn-rl policy: softmax probabilities, actions sampled from them
/// (or the likelier one when deterministic).
#[derive(Clone)]
struct Sampler<B: Backend> {
    network: model::Policy<B>,
    rng: StdRng,
}

/// The probabilities of each state's actions.
#[derive(Clone)]
struct Probabilities(Vec<Vec<f32>>);

impl Batchable for Probabilities {
    fn batch(batches: Vec<Self>) -> Self {
        Probabilities(batches.into_iter().flat_map(|b| b.0).collect())
    }

    fn unbatch(self) -> Vec<Self> {
        self.0.into_iter().map(|p| Probabilities(vec![p])).collect()
    }
}

/// The network's parameters, what a learner hands its policy.
#[derive(Clone)]
struct Weights<B: Backend>(model::Policy<B>);

impl<B: Backend> PolicyState<B> for Weights<B> {
    type Record = <model::Policy<B> as Module<B>>::Record;

    fn into_record(self) -> Self::Record {
        self.0.into_record()
    }

    fn load_record(&self, record: Self::Record) -> Self {
        Weights(self.0.clone().load_record(record))
    }
}

impl<B: Backend> Policy<B> for Sampler<B> {
    type Observation = PongStates;
    type ActionDistribution = Probabilities;
    type Action = PongActions;
    type ActionContext = ();
    type PolicyState = Weights<B>;

    fn forward(&mut self, states: PongStates) -> Probabilities {
        let device = self.network.hidden.weight.device();
        let inputs = ActiveInputs::new(states.0.iter().map(|s| s.observation.active()), &device);
        let flat: Vec<f32> = self
            .network
            .probabilities_sparse(&inputs)
            .into_data()
            .convert::<f32>()
            .to_vec()
            .expect("probabilities as f32");
        Probabilities(flat.chunks(2).map(<[f32]>::to_vec).collect())
    }

    fn action(&mut self, states: PongStates, deterministic: bool) -> (PongActions, Vec<()>) {
        let n = states.0.len();
        let Probabilities(probabilities) = self.forward(states);
        let actions = probabilities
            .iter()
            .map(|p| {
                let up = if deterministic {
                    p[0] >= p[1]
                } else {
                    self.rng.random::<f32>() < p[0]
                };
                if up {
                    PongAction::Up
                } else {
                    PongAction::Down
                }
            })
            .collect();
        (PongActions(actions), vec![(); n])
    }

    fn update(&mut self, update: Weights<B>) {
        self.network = update.0;
    }

    fn state(&self) -> Weights<B> {
        Weights(self.network.clone())
    }

    fn load_record(self, record: <Weights<B> as PolicyState<B>>::Record) -> Self {
        Self {
            network: self.network.load_record(record),
            rng: self.rng,
        }
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    type B = NdArray;
    let device = Default::default();
    let network = match std::env::args_os().nth(1).map(PathBuf::from) {
        Some(path) => model::Policy::<B>::load(&path, &device)
            .map_err(|e| format!("could not load the model {}: {e}", path.display()))?,
        None => PolicyConfig::new().init::<B>(0, &device),
    };
    let sizes = network.config();
    if sizes.input_size != pong_env::INPUT_SIZE || sizes.num_actions != 2 {
        return Err(format!(
            "the model takes {} inputs and has {} actions; this example plays the paper's {} \
             inputs (one frame) and 2 actions: use a model trained with observation = \"frame\" \
             and the paper's action set",
            sizes.input_size,
            sizes.num_actions,
            pong_env::INPUT_SIZE
        )
        .into());
    }
    let mut policy = Sampler {
        network,
        rng: StdRng::seed_from_u64(0),
    };
    let mut envs: Vec<PongEnv> = (0..GAMES as u64)
        .map(|seed| PongEnv::new(PongConfig::default(), seed))
        .collect::<Result<_, _>>()?;
    let mut playing = vec![true; GAMES];
    let mut steps = 0u64;
    while playing.iter().any(|&p| p) {
        let states = PongStates::batch(envs.iter().map(|e| e.state().into()).collect());
        let (actions, _) = policy.action(states, false);
        for ((env, action), playing) in envs.iter_mut().zip(actions.unbatch()).zip(&mut playing) {
            if *playing {
                let step = env.step(action.into());
                steps += 1;
                *playing = !(step.done || step.truncated);
            }
        }
    }
    for (i, env) in envs.iter().enumerate() {
        let info = env.state().info;
        println!(
            "game {i}: {} - {} (agent - computer), {} steps",
            info.agent_points, info.computer_points, info.episode_steps
        );
    }
    println!("{steps} steps through burn_rl::Environment and burn_rl::Policy");
    Ok(())
}
