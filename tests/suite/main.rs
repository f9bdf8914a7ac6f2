//! The integration tests, one test crate (one binary to link) with a module per subject.
//!
//! Quick tests run with `cargo test --release --workspace`; the long ones (learning to a
//! score, the many-kill resume loops, the full `bench`) are `#[ignore = "long: ..."]`, the
//! second tier, run with `-- --ignored` (or everything with `-- --include-ignored`).

#[path = "../common/mod.rs"]
mod common;

mod cli;
mod evaluation;
mod export;
mod ppo;
mod properties;
mod protocols;
mod report;
mod robustness;
mod settings;
mod sweep;
mod sweep_report;
mod training;
