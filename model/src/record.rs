//! Saving and loading a policy as a Burn record file with its config beside it.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::prelude::*;
use burn::record::{FullPrecisionSettings, HalfPrecisionSettings, NamedMpkBytesRecorder, Recorder};

use crate::portable::Precision;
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
    #[error("{path} is damaged or not a record saved by this program: {reason}")]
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
    #[error("could not write {path}")]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("invalid policy sizes: {0}")]
    InvalidConfig(String),
}

/// Records are made in memory and written by this crate, so that a write error (a full disk)
/// reaches the user as the operating system's own message. The bytes are those Burn's
/// `NamedMpkFileRecorder` writes. It reads half-precision records too: each tensor's bytes
/// carry their type, and loading converts them to the backend's floats.
pub(crate) fn recorder() -> NamedMpkBytesRecorder<FullPrecisionSettings> {
    NamedMpkBytesRecorder::new()
}

/// The record saved at `path`, for a module to load; an unreadable or damaged file is
/// [`PolicyError::Corrupt`].
pub(crate) fn read_record<R: burn::record::Record<B>, B: Backend>(
    path: &Path,
    device: &B::Device,
) -> Result<R, PolicyError> {
    let corrupt = |reason: String| PolicyError::Corrupt {
        path: path.to_path_buf(),
        reason,
    };
    let bytes = std::fs::read(path).map_err(|e| corrupt(e.to_string()))?;
    recorder()
        .load(bytes, device)
        .map_err(|_| corrupt(UNDECODABLE.into()))
}

/// Why a record that was read is refused. Burn's own message guesses at a change of its
/// format since an old release, which misleads for a file that is cut short or is not a
/// record at all.
const UNDECODABLE: &str = "it does not decode as a Burn record (cut short, overwritten, or \
                           another kind of file); train again, or copy it again from where it \
                           was saved";

/// Writes `bytes` to `path` through a temporary name in the same folder, synced and renamed.
pub(crate) fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), PolicyError> {
    use std::io::Write;
    let name = path.file_name().unwrap_or_default().to_string_lossy();
    let tmp = path.with_file_name(format!(".{name}.partial"));
    let written = std::fs::File::create(&tmp)
        .and_then(|mut f| f.write_all(bytes).and_then(|()| f.sync_all()))
        .and_then(|()| std::fs::rename(&tmp, path));
    written.map_err(|source| {
        let _ = std::fs::remove_file(&tmp);
        PolicyError::Write {
            path: path.to_path_buf(),
            source,
        }
    })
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

/// `module`'s record as the bytes of a file at `path` (Burn's named MessagePack), its floats
/// stored at `precision`.
pub(crate) fn record_bytes<B: Backend, M: Module<B>>(
    module: &M,
    path: &Path,
    precision: Precision,
) -> Result<Vec<u8>, PolicyError> {
    let record = module.clone().into_record();
    let bytes = match precision {
        Precision::F32 => recorder().record(record, ()),
        Precision::F16 => NamedMpkBytesRecorder::<HalfPrecisionSettings>::new().record(record, ()),
    };
    bytes.map_err(|e| PolicyError::Write {
        path: path.to_path_buf(),
        source: std::io::Error::other(e.to_string()),
    })
}

/// Saves `module` as `<stem>.mpk` with `config` as `<stem>.json` (see [`record_stem`]), each
/// written to a temporary name first and renamed, so that a crash never leaves a half-written
/// file under the final name. Returns the record's path.
pub(crate) fn save_with_config<B: Backend, M: Module<B>>(
    module: &M,
    config: &(impl burn::config::Config + std::fmt::Display),
    path: &Path,
    precision: Precision,
) -> Result<PathBuf, PolicyError> {
    let stem = record_stem(path);
    let record_path = stem.with_extension(RECORD_EXTENSION);
    let bytes = record_bytes(module, &record_path, precision)?;
    write_atomically(
        &stem.with_extension(CONFIG_EXTENSION),
        config.to_string().as_bytes(),
    )?;
    write_atomically(&record_path, &bytes)?;
    Ok(record_path)
}

/// The record's path for `path` (see [`record_stem`]) and the config saved beside it.
pub(crate) fn read_config<C: burn::config::Config>(
    path: &Path,
) -> Result<(PathBuf, C), PolicyError> {
    let stem = record_stem(path);
    let record_path = stem.with_extension(RECORD_EXTENSION);
    if !record_path.is_file() {
        return Err(PolicyError::Missing {
            path: path.to_path_buf(),
        });
    }
    let config_path = stem.with_extension(CONFIG_EXTENSION);
    let config = C::load(&config_path).map_err(|e| PolicyError::BadConfig {
        path: config_path.clone(),
        reason: e.to_string(),
    })?;
    Ok((record_path, config))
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
        self.save_as(path, Precision::F32)
    }

    /// [`Policy::save`] with the weights stored at `precision` (16-bit floats: half the size;
    /// [`Policy::load`] reads either).
    pub fn save_as(&self, path: &Path, precision: Precision) -> Result<PathBuf, PolicyError> {
        save_with_config(self, &self.config(), path, precision)
    }

    /// Loads a policy saved by [`Policy::save`] from `path` (see [`record_stem`]), checking that
    /// the record's tensors have the sizes its config gives.
    pub fn load(path: &Path, device: &B::Device) -> Result<Self, PolicyError> {
        let (record_path, config) = read_config::<PolicyConfig>(path)?;
        config.validate()?;
        Self::load_with_config(&record_path, &config, device)
    }

    /// Loads the record at `record_path` into a network of `config`'s sizes.
    pub fn load_with_config(
        record_path: &Path,
        config: &PolicyConfig,
        device: &B::Device,
    ) -> Result<Self, PolicyError> {
        let corrupt = |reason: String| PolicyError::Corrupt {
            path: record_path.to_path_buf(),
            reason,
        };
        let bytes = std::fs::read(record_path).map_err(|e| corrupt(e.to_string()))?;
        let record = recorder()
            .load(bytes, device)
            .map_err(|_| corrupt(UNDECODABLE.into()))?;
        // Loading a record replaces every tensor, so the initial values do not matter.
        let policy = config.init::<B>(0, device).load_record(record);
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
