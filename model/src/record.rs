//! Saving and loading a policy as a Burn record file with its config beside it.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::prelude::*;
use burn::record::{FullPrecisionSettings, NamedMpkFileRecorder};

use crate::{Policy, PolicyConfig};

/// Extension of the record file (Burn's named MessagePack).
pub const RECORD_EXTENSION: &str = "mpk";
/// Extension of the config file saved beside it.
pub const CONFIG_EXTENSION: &str = "json";

/// Errors of saving, loading and configuring a policy.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error("no policy record at {path}: expected a .mpk file saved by this program, or a folder holding model.mpk")]
    Missing { path: PathBuf },
    #[error("{path} is not a readable policy record ({reason}); it may be truncated or corrupt")]
    Corrupt { path: PathBuf, reason: String },
    #[error("the policy config {path} could not be read: {reason}")]
    BadConfig { path: PathBuf, reason: String },
    #[error(
        "{path} holds a network of other sizes than its config says: the config wants \
         {expected}, the record has {found}"
    )]
    SizeMismatch {
        path: PathBuf,
        expected: String,
        found: String,
    },
    #[error("could not write {path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("invalid policy sizes: {0}")]
    InvalidConfig(String),
}

fn recorder() -> NamedMpkFileRecorder<FullPrecisionSettings> {
    NamedMpkFileRecorder::new()
}

/// Where a path given by a user puts the record: `X.mpk` as given, `X` as `X.mpk`, a folder as
/// `folder/model.mpk`. Returns the path without extension (Burn's recorders add it).
pub fn record_stem(path: &Path) -> PathBuf {
    if path.is_dir() {
        path.join("model")
    } else if path.extension().is_some_and(|e| e == RECORD_EXTENSION) {
        path.with_extension("")
    } else {
        path.to_path_buf()
    }
}

fn shapes(config: &PolicyConfig) -> String {
    format!(
        "{} inputs, {} hidden, {} actions",
        config.input_size, config.hidden_size, config.num_actions
    )
}

impl<B: Backend> Policy<B> {
    /// Saves the policy as `<stem>.mpk` with its config as `<stem>.json`, each written to a
    /// temporary name first and renamed, so that a crash never leaves a half-written file
    /// under the final name. Returns the record's path.
    pub fn save(&self, path: &Path) -> Result<PathBuf, PolicyError> {
        let stem = record_stem(path);
        let write_err = |path: &Path, source| PolicyError::Write {
            path: path.to_path_buf(),
            source,
        };
        let config_path = stem.with_extension(CONFIG_EXTENSION);
        let config_tmp = stem.with_extension("json.partial");
        std::fs::write(&config_tmp, self.config().to_string())
            .map_err(|e| write_err(&config_tmp, e))?;
        std::fs::rename(&config_tmp, &config_path).map_err(|e| write_err(&config_path, e))?;

        let record_path = stem.with_extension(RECORD_EXTENSION);
        // Burn's recorder sets the extension itself, so the temporary name has no dot of its own.
        let name = stem.file_name().unwrap_or_default().to_string_lossy();
        let partial = stem.with_file_name(format!("{name}-partial"));
        let partial_file = partial.with_extension(RECORD_EXTENSION);
        self.clone()
            .save_file(&partial, &recorder())
            .map_err(|e| write_err(&partial_file, std::io::Error::other(e.to_string())))?;
        std::fs::rename(&partial_file, &record_path).map_err(|e| write_err(&record_path, e))?;
        Ok(record_path)
    }

    /// Loads a policy saved by [`Policy::save`] from `path` (see [`record_stem`]), checking that
    /// the record's tensors have the sizes its config gives.
    pub fn load(path: &Path, device: &B::Device) -> Result<Self, PolicyError> {
        let stem = record_stem(path);
        let record_path = stem.with_extension(RECORD_EXTENSION);
        if !record_path.is_file() {
            return Err(PolicyError::Missing {
                path: path.to_path_buf(),
            });
        }
        let config_path = stem.with_extension(CONFIG_EXTENSION);
        let config = PolicyConfig::load(&config_path).map_err(|e| PolicyError::BadConfig {
            path: config_path.clone(),
            reason: e.to_string(),
        })?;
        config.validate()?;
        Self::load_with_config(&record_path, &config, device)
    }

    /// Loads the record at `record_path` into a network of `config`'s sizes.
    pub fn load_with_config(
        record_path: &Path,
        config: &PolicyConfig,
        device: &B::Device,
    ) -> Result<Self, PolicyError> {
        // Loading a record replaces every tensor, so the initial values do not matter.
        let policy = config
            .init::<B>(0, device)
            .load_file(record_path.with_extension(""), &recorder(), device)
            .map_err(|e| PolicyError::Corrupt {
                path: record_path.to_path_buf(),
                reason: e.to_string(),
            })?;
        let hidden_bias = policy.hidden.bias.as_ref().map(|b| b.dims()[0]);
        let output_bias = policy.output.bias.as_ref().map(|b| b.dims()[0]);
        let found = policy.config();
        if &found != config
            || hidden_bias != Some(config.hidden_size)
            || output_bias != Some(config.num_actions)
        {
            return Err(PolicyError::SizeMismatch {
                path: record_path.to_path_buf(),
                expected: shapes(config),
                found: shapes(&found),
            });
        }
        Ok(policy)
    }
}
