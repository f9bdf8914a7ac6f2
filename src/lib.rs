//! Pixel Perfect: REINFORCE on Atari Pong from pixels, as in the paper "Pixel Perfect -
//! Playing Atari Pong with Policy Gradient Reinforcement Learning".
//!
//! The algorithm is in [`reinforce`] (trajectory sampling, reward-to-go, baseline, loss,
//! update) and [`train`] (Algorithm 1's loop); [`experiment`] reads experiment files and
//! [`eval`] measures win rates. The binary is a thin CLI over these.

pub mod backend;
pub mod bench;
pub mod checkpoint;
pub mod config;
pub mod eval;
pub mod experiment;
pub mod files;
pub mod metrics;
pub mod progress;
pub mod record;
pub mod reinforce;
pub mod report;
pub mod run;
pub mod train;
