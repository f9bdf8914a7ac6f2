//! An [`InPlaceOptimizer`]'s state saved as a Burn record (its moments as modules shaped as the
//! network, and its step count) and loaded back, refused where its shapes are not the network's.

use std::path::Path;

use burn::module::{Module, Param, ParamId};
use burn::prelude::*;
use burn::record::Recorder;

use super::{Behind, InPlaceOptimizer};
use crate::actor_critic::ActorCritic;
use crate::record::{read_record, recorder, write_atomically};
use crate::PolicyError;

impl InPlaceOptimizer {
    /// Saves the state as `path` (a Burn record), written under a temporary name and renamed.
    pub fn save<B: Backend>(&self, path: &Path, device: &B::Device) -> Result<(), PolicyError> {
        assert!(
            self.is_up_to_date(),
            "an optimizer with rows behind is saved only after catch_up"
        );
        let state = OptimizerState::<B> {
            first: self.first.to_module(device),
            second: self.second.to_module(device),
            steps: Param::initialized(
                ParamId::new(),
                Tensor::from_data(TensorData::new(vec![self.steps as i64], [1]), device),
            ),
        };
        let bytes = recorder()
            .record(state.into_record(), ())
            .map_err(|e| PolicyError::Write {
                path: path.to_path_buf(),
                source: std::io::Error::other(e.to_string()),
            })?;
        write_atomically(path, &bytes)
    }

    /// This optimizer with the state saved at `path`, refused if its moments are not shaped
    /// as this optimizer's.
    pub fn load<B: Backend>(&self, path: &Path, device: &B::Device) -> Result<Self, PolicyError> {
        let corrupt = |reason: String| PolicyError::Corrupt {
            path: path.to_path_buf(),
            reason,
        };
        let record = read_record(path, device)?;
        let blank = OptimizerState::<B> {
            first: self.first.to_module(device),
            second: self.second.to_module(device),
            steps: Param::initialized(ParamId::new(), Tensor::zeros([1], device)),
        };
        let state = blank.load_record(record);
        let steps: Vec<i64> = state
            .steps
            .val()
            .into_data()
            .convert::<i64>()
            .into_vec()
            .map_err(|e| corrupt(format!("{e:?}")))?;
        let steps = steps.first().copied().unwrap_or(0).max(0) as u64;
        let loaded = Self {
            rule: self.rule,
            first: state.first.weights(),
            second: state.second.weights(),
            steps,
            behind: Behind::up_to_date(self.behind.taken.len(), steps),
        };
        let shapes = |o: &Self| o.first.shapes();
        if shapes(&loaded) != shapes(self) || loaded.second.shapes() != self.second.shapes() {
            return Err(PolicyError::SizeMismatch {
                path: path.to_path_buf(),
                expected: format!("optimizer moments of shapes {:?}", shapes(self)),
                found: format!("{:?}", shapes(&loaded)),
            });
        }
        Ok(loaded)
    }
}

/// What a saved optimizer holds: its moments as modules shaped as the network, and its steps.
#[derive(Module, Debug)]
struct OptimizerState<B: Backend> {
    first: ActorCritic<B>,
    second: ActorCritic<B>,
    steps: Param<Tensor<B, 1, Int>>,
}
