//! Pixel Perfect: policy gradients (REINFORCE, A2C, PPO) on Atari Pong from pixels,
//! reproducing the paper "Pixel Perfect - Playing Atari Pong with Policy Gradient
//! Reinforcement Learning".
//!
//! - [`config`]: every hyperparameter, defined once; [`experiment`] reads experiment files.
//! - [`reinforce`]: the algorithm, one iteration of Algorithm 1 (sampling, reward-to-go,
//!   baseline, loss, update), read top to bottom; [`agent`] holds the policy and its
//!   optimizer; [`episodes`] plays episodes with a policy, for training and evaluation alike;
//!   [`conv`] is the convolutional network's config, input and sampler.
//! - [`ppo`]: A2C and PPO with a learned value, read top to bottom as CleanRL's `ppo_atari.py`
//!   (rollouts on N emulators, [`gae`], epochs of minibatches), on the same sparse path.
//! - [`train`]: the one run loop, for every [`algorithm`] and network, with a resumable
//!   run's bookkeeping, in a [`run_dir`]
//!   ([`checkpoint`], [`metrics`], [`files`], [`snapshots`]); [`run`] trains several agents
//!   at once.
//! - [`eval`], [`report`], [`video`] and [`bench`]: what the commands of the binary do with
//!   runs and models. The binary (`src/main.rs`, `src/commands/`) parses flags and calls these.

pub mod agent;
pub mod algorithm;
pub mod backend;
pub mod bench;
pub mod checkpoint;
pub mod config;
pub mod conv;
pub mod eval;
pub mod experiment;
pub mod export;
pub mod files;
pub mod gae;
pub mod metrics;
pub mod play;
pub mod ppo;
pub mod progress;
pub mod reinforce;
pub mod report;
pub mod run;
pub mod run_dir;
pub mod snapshots;
pub mod sweep;
pub mod tensorboard;
pub mod train;
pub mod video;
