//! Tests that need software outside the README's prerequisites: TensorBoard's own reader (the
//! Python `tensorboard` package), Python's `numpy`, `safetensors`, `torch`, `gymnasium` and
//! `ale-py`, and a real one-node Slurm cluster. Where one is missing, its tests are reported as
//! ignored with the reason, never as passed; with its variable set
//! (`PIXEL_PERFECT_REQUIRE_TENSORBOARD`, `PIXEL_PERFECT_REQUIRE_PYTORCH`,
//! `PIXEL_PERFECT_REQUIRE_SLURM`, as `.ci/run` sets them, having installed them all) a missing
//! one fails instead. The harness is libtest-mimic's, which can ignore at run time. The Slurm
//! test is in the long tier (`-- --ignored`).

#[path = "../common/mod.rs"]
mod common;

mod pytorch;
mod slurm;
mod tensorboard;

use libtest_mimic::{Arguments, Completion, Failed};

fn main() -> std::process::ExitCode {
    let args = Arguments::from_args();
    let mut trials = tensorboard::trials();
    trials.extend(pytorch::trials());
    trials.push(slurm::trial());
    libtest_mimic::run(&args, trials).exit_code()
}

/// A test whose software is missing (`why`): ignored with the reason, or failed where
/// `require` (an environment variable) says it must run.
fn missing(require: &str, why: String) -> Result<Completion, Failed> {
    if std::env::var_os(require).is_some() {
        Err(format!("{why} ({require} is set, so this test must run)").into())
    } else {
        Ok(Completion::Ignored { reason: Some(why) })
    }
}
