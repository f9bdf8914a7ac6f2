//! `bench`'s report as a table, each figure beside its ratio to the raw emulator.

use super::BenchReport;

/// The report as a table.
pub fn print(report: &BenchReport) {
    let e = report.emulator_frames_per_s;
    println!(
        "backend {}, {} cores, ~{} s per figure; ratios are medians of {} paired rounds",
        report.backend, report.cores, report.seconds_per_figure, report.rounds
    );
    println!("{:<58} {:>10} {:>10}", "what", "value", "x emulator");
    row(
        "raw emulator (ALE act loop), frames/s",
        format!("{e:.0}"),
        Some(1.0),
    );
    row(
        "environment with preprocessing, frames/s",
        format!("{:.0}", report.environment_frames_per_s),
        Some(report.environment_frames_per_s / e),
    );
    // A step is 4 frames, so a step's share of the emulator's time is its time x frames/s / 4.
    row(
        "policy forward per step, us",
        format!("{:.1}", report.policy_forward_us),
        Some(report.policy_forward_us * 1e-6 * e / 4.0),
    );
    row(
        "update, 1,000-step episode, ms",
        format!("{:.1}", report.update_1000_steps_ms),
        Some(report.update_1000_steps_ms * 1e-3 * e / 4000.0),
    );
    row(
        "update, 5,000-step episode, ms",
        format!("{:.1}", report.update_5000_steps_ms),
        Some(report.update_5000_steps_ms * 1e-3 * e / 20000.0),
    );
    row(
        "update by autodiff, 1,000-step episode, ms",
        format!("{:.1}", report.autodiff_update_1000_steps_ms),
        Some(report.autodiff_update_1000_steps_ms * 1e-3 * e / 4000.0),
    );
    row(
        "update by autodiff, 5,000-step episode, ms",
        format!("{:.1}", report.autodiff_update_5000_steps_ms),
        Some(report.autodiff_update_5000_steps_ms * 1e-3 * e / 20000.0),
    );
    print_training(report);
    print_scaling(report);
    println!(
        "(the update rows' ratio is the update's time as a share of the episode's emulator time)"
    );
}

/// One row: what, its value, and its ratio to the emulator where it has one.
fn row(what: &str, value: String, ratio: Option<f64>) {
    let ratio = ratio.map_or(String::new(), |r| format!("{r:.2}"));
    println!("{what:<58} {value:>10} {ratio:>10}");
}

/// The training rows: each config's frames/s.
fn print_training(report: &BenchReport) {
    let e = report.emulator_frames_per_s;
    for t in &report.training {
        row(
            &format!("training {}, frames/s", t.config),
            format!("{:.0}", t.frames_per_s),
            Some(t.ratio_to_emulator),
        );
    }
    for t in report.actor_critic.iter().chain([&report.conv_training]) {
        row(
            &format!("training {}, frames/s", t.config),
            format!("{:.0}", t.frames_per_s),
            Some(t.frames_per_s / e),
        );
        row(
            "  ... x raw emulators on every core",
            format!("{:.2}", t.ratio_to_emulator),
            None,
        );
    }
}

/// The rows of several at once: agents, trajectories, emulators, evaluation games; and memory.
fn print_scaling(report: &BenchReport) {
    let e = report.emulator_frames_per_s;
    row(
        "two agents at once, frames/s (sum)",
        format!("{:.0}", report.parallel_training_frames_per_s),
        Some(report.parallel_training_frames_per_s / e),
    );
    row(
        "  ... x the same agents alone",
        format!("{:.2}", report.parallel_over_one_agent),
        None,
    );
    row(
        "one agent, 2 trajectories per update, frames/s",
        format!("{:.0}", report.batched_training_frames_per_s),
        Some(report.batched_training_frames_per_s / e),
    );
    row(
        "  ... x one trajectory per update",
        format!("{:.2}", report.batched_over_one_trajectory),
        None,
    );
    row(
        "raw emulators on every core, frames/s (sum)",
        format!("{:.0}", report.parallel_emulator_frames_per_s),
        Some(report.parallel_emulator_frames_per_s / e),
    );
    row(
        &format!(
            "eval of {} games on every core, frames/s (sum)",
            report.eval_games
        ),
        format!("{:.0}", report.eval_frames_per_s),
        Some(report.eval_frames_per_s / e),
    );
    row(
        "  ... per core, x raw emulators on every core",
        format!("{:.0}", report.eval_frames_per_s / report.cores as f64),
        Some(report.eval_per_core_ratio),
    );
    row(
        "peak resident memory, MB",
        format!("{:.0}", report.peak_resident_mb),
        None,
    );
}
