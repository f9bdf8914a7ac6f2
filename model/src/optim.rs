//! Adam and RMSProp applied in place to an [`ActorCriticSnapshot`]'s weights, for A2C and
//! PPO, which step the optimizer many times per rollout (CleanRL: 4 epochs of 4 minibatches).
//!
//! Burn's optimizers step a module one tensor operation at a time, each a pass over the 1.28 M
//! first-layer weights that allocates a new tensor, and the weights must then be copied back
//! out for sampling: on the CPU that costs about 35 ms a step, several times the rollout it
//! follows. This is the same arithmetic as burn-optim 0.21's `Adam` and `RmsProp` (no weight
//! decay, no momentum, not centred), in one pass over each parameter split across the cores;
//! the tests hold it to Burn's to float rounding. Its state saves as a Burn record.
//!
//! A minibatch's gradient is zero on all but a few thousand of the first layers' 19,200 rows,
//! yet Adam moves every row at every step (its moments decay and still carry the weights), and
//! those passes over 46 MB of weights and moments, 16 an update, bounded the optimizer by
//! memory. [`InPlaceOptimizer::step_deferred`] steps the small parameters and the rows the
//! gradient touches; every other row takes the steps it missed when it is next read, its
//! weights and moments read once and the steps replayed in cache with the zero gradient: the
//! same arithmetic as taking them one after the other, to the bit.

use std::path::Path;

use burn::module::{Module, Param, ParamId};
use burn::prelude::*;
use burn::record::Recorder;

use crate::actor_critic::{ActorCritic, ActorCriticGradient, ActorCriticSnapshot};
use crate::record::{read_record, recorder, write_atomically};
use crate::split::{all_on_threads, split_at_rows, split_off_front};
use crate::PolicyError;

/// The update rule and its constants.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum InPlaceRule {
    Adam {
        beta_1: f32,
        beta_2: f32,
        epsilon: f32,
    },
    RmsProp {
        alpha: f32,
        epsilon: f32,
    },
}

/// An optimizer over a snapshot's weights, with its state.
#[derive(Debug, Clone, PartialEq)]
pub struct InPlaceOptimizer {
    rule: InPlaceRule,
    /// Adam's first moment, shaped as the weights (zeros, unused, for RMSProp).
    first: ActorCriticSnapshot,
    /// Adam's second moment, or RMSProp's running mean of squares.
    second: ActorCriticSnapshot,
    /// Steps taken: Adam's bias correction depends on it.
    steps: u64,
    /// The first layers' rows that have not taken every step yet.
    behind: Behind,
}

/// The steps the first layers' rows have missed ([`InPlaceOptimizer::step_deferred`]).
#[derive(Debug, Clone, PartialEq)]
struct Behind {
    /// Per first-layer row (one per input), the steps it has taken.
    taken: Vec<u64>,
    /// The constants of every step after the `since`-th, which some row may not have taken.
    missed: Vec<Update>,
    since: u64,
}

impl Behind {
    /// Each of `rows` rows has taken `steps` steps.
    fn up_to_date(rows: usize, steps: u64) -> Self {
        Self {
            taken: vec![steps; rows],
            missed: Vec::new(),
            since: steps,
        }
    }

    /// Every row has taken `steps` steps, in place: the dense path does this every step.
    fn catch_up_to(&mut self, steps: u64) {
        self.taken.fill(steps);
        self.missed.clear();
        self.since = steps;
    }
}

/// The parts of [`ActorCriticSnapshot::parts_mut`] that are first-layer weights.
const FIRST_LAYERS: [usize; 2] = [0, 4];

/// Parts longer than this are split across the threads.
const SPLIT_ABOVE: usize = 1 << 16;

impl InPlaceOptimizer {
    /// A fresh optimizer (zero moments) for weights shaped as `like`.
    pub fn new(rule: InPlaceRule, like: &ActorCriticSnapshot) -> Self {
        let mut zeros = like.clone();
        for part in zeros.parts_mut() {
            part.fill(0.0);
        }
        Self {
            rule,
            behind: Behind::up_to_date(like.first_layer_rows(), 0),
            first: zeros.clone(),
            second: zeros,
            steps: 0,
        }
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Whether every first-layer row has taken every step, so that the weights and moments
    /// may be read.
    pub fn is_up_to_date(&self) -> bool {
        self.behind.missed.is_empty()
    }

    /// One step with `learning_rate` along `gradient` times `scale` (1, or the factor that
    /// clips its norm), on `threads` threads, every weight brought up to date. Returns whether
    /// every weight is still finite.
    pub fn step(
        &mut self,
        learning_rate: f64,
        weights: &mut ActorCriticSnapshot,
        gradient: &ActorCriticGradient,
        scale: f32,
        threads: usize,
    ) -> bool {
        let finite = self.step_deferred(learning_rate, weights, gradient, scale, threads);
        self.catch_up(weights, threads) && finite
    }

    /// [`Self::step`], but the first layers' rows that `gradient` leaves at zero take the step
    /// later, when [`Self::catch_up_inputs`] brings a minibatch's rows up to date for its
    /// forward passes, or [`Self::catch_up`] every row, which must come before anything else
    /// reads the weights or the moments. Returns whether every weight it changed is finite.
    pub fn step_deferred(
        &mut self,
        learning_rate: f64,
        weights: &mut ActorCriticSnapshot,
        gradient: &ActorCriticGradient,
        scale: f32,
        threads: usize,
    ) -> bool {
        // A row left behind takes its missed steps with a zero gradient: this step's own only
        // where `scale` times 0 is 0.
        let rows = gradient
            .touched_rows()
            .filter(|_| scale.is_finite() && scale > 0.0);
        let mut finite = true;
        if rows.is_none() {
            finite &= self.catch_up(weights, threads);
        }
        self.steps += 1;
        let update = Update::new(self.rule, self.steps, learning_rate as f32, scale);
        let parts = weights
            .parts_mut()
            .into_iter()
            .zip(self.first.parts_mut())
            .zip(self.second.parts_mut())
            .zip(gradient.parts())
            .enumerate();
        for (part, (((w, m), v), g)) in parts {
            if rows.is_none() || !FIRST_LAYERS.contains(&part) {
                finite &= apply_split(update, w, m, v, g, threads);
            }
        }
        match rows {
            None => self.behind.catch_up_to(self.steps),
            Some(rows) => {
                self.behind.missed.push(update);
                let mut rows = rows.to_vec();
                rows.sort_unstable();
                finite &= self.bring_rows(weights, &rows, Some(gradient), threads);
            }
        }
        finite
    }

    /// Brings the first-layer rows of each sample's `active` inputs up to date, for the
    /// forward passes that read them. Returns whether their weights are finite.
    pub fn catch_up_inputs<'a>(
        &mut self,
        weights: &mut ActorCriticSnapshot,
        active: impl IntoIterator<Item = &'a [u32]>,
        threads: usize,
    ) -> bool {
        if self.is_up_to_date() {
            return true;
        }
        let rows = self.behind.taken.len();
        let mut seen = vec![0u64; rows.div_ceil(64)];
        for &i in active.into_iter().flatten() {
            seen[i as usize / 64] |= 1 << (i % 64);
        }
        let rows: Vec<u32> = (0..rows as u32)
            .filter(|&i| seen[i as usize / 64] & (1 << (i % 64)) != 0)
            .collect();
        self.bring_rows(weights, &rows, None, threads)
    }

    /// Brings every first-layer row up to date. Returns whether their weights are finite.
    pub fn catch_up(&mut self, weights: &mut ActorCriticSnapshot, threads: usize) -> bool {
        if self.is_up_to_date() {
            return true;
        }
        let rows: Vec<u32> = (0..self.behind.taken.len() as u32).collect();
        let finite = self.bring_rows(weights, &rows, None, threads);
        self.behind.catch_up_to(self.steps);
        finite
    }

    /// Brings the first-layer rows `rows` (ascending) up to date, split over `threads`: each
    /// takes the steps it missed and then, with `gradient`, this step (the last of the missed)
    /// along it.
    fn bring_rows(
        &mut self,
        weights: &mut ActorCriticSnapshot,
        rows: &[u32],
        gradient: Option<&ActorCriticGradient>,
        threads: usize,
    ) -> bool {
        let widths = weights.first_layer_widths();
        let Behind {
            taken,
            missed,
            since,
        } = &mut self.behind;
        let inputs = taken.len();
        // Row boundaries that give each thread as many of `rows`.
        let threads = if rows.len() * (widths[0] + widths[1]) > SPLIT_ABOVE {
            threads.max(1)
        } else {
            1
        };
        let mut bounds = vec![0u32];
        bounds.extend((1..threads).filter_map(|k| rows.get(k * rows.len() / threads)));
        bounds.push(inputs as u32);
        bounds.dedup();

        let [w0, _, _, _, w4, _, _, _] = weights.parts_mut();
        let [m0, _, _, _, m4, _, _, _] = self.first.parts_mut();
        let [v0, _, _, _, v4, _, _, _] = self.second.parts_mut();
        let mut policy = row_layers(widths[0], [w0, m0, v0], &bounds).into_iter();
        let mut value = row_layers(widths[1], [w4, m4, v4], &bounds).into_iter();
        let mut rest = rows;
        let mut taken = &mut taken[..];
        let shares = bounds.windows(2).map(|range| {
            let mine = rest.partition_point(|&r| r < range[1]);
            let share = RowShare {
                start: range[0],
                rows: &rest[..mine],
                layers: [policy.next().unwrap(), value.next().unwrap()],
                taken: split_off_front(&mut taken, (range[1] - range[0]) as usize),
            };
            rest = &rest[mine..];
            share
        });
        let step = gradient.map(|g| {
            let parts = g.parts();
            let last = *missed
                .last()
                .expect("a step is pushed before its rows take it");
            (last, FIRST_LAYERS.map(|part| parts[part]))
        });
        let to = self.steps - step.is_some() as u64;
        let (missed, since) = (&missed[..], *since);
        all_on_threads(shares, |share| share.bring(missed, since, to, step))
    }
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
            first: state.first.snapshot(),
            second: state.second.snapshot(),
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

/// [`apply`], split across `threads` where `w` is long.
fn apply_split(
    update: Update,
    w: &mut [f32],
    m: &mut [f32],
    v: &mut [f32],
    g: &[f32],
    threads: usize,
) -> bool {
    if w.len() <= SPLIT_ABOVE || threads <= 1 {
        return apply(update, w, m, v, g);
    }
    let chunk = w.len().div_ceil(threads);
    let work = w
        .chunks_mut(chunk)
        .zip(m.chunks_mut(chunk))
        .zip(v.chunks_mut(chunk))
        .zip(g.chunks(chunk));
    all_on_threads(work, |(((w, m), v), g)| apply(update, w, m, v, g))
}

/// One first layer's weights and moments over a range of rows of `width` values.
struct RowLayer<'a> {
    width: usize,
    w: &'a mut [f32],
    m: &'a mut [f32],
    v: &'a mut [f32],
}

/// A first layer's weights and moments `[w, m, v]` (rows of `width` values) split at the row
/// boundaries `bounds`.
fn row_layers<'a>(
    width: usize,
    [w, m, v]: [&'a mut [f32]; 3],
    bounds: &[u32],
) -> Vec<RowLayer<'a>> {
    let split = |values: &'a mut [f32]| split_at_rows(values, width, bounds);
    split(w)
        .into_iter()
        .zip(split(m))
        .zip(split(v))
        .map(|((w, m), v)| RowLayer { width, w, m, v })
        .collect()
}

/// One thread's share of the rows brought up to date: the first layers' rows from `start` on
/// (the policy's, then the value's own), the steps each has taken, and those of `rows` among
/// them.
struct RowShare<'a> {
    start: u32,
    rows: &'a [u32],
    layers: [RowLayer<'a>; 2],
    taken: &'a mut [u64],
}

impl RowShare<'_> {
    /// Each of the rows takes the steps after the ones it has taken up to the `to`-th
    /// (`missed` holds those after the `since`-th), then `step` with the rows of its
    /// gradient for each layer. Returns whether their weights are finite.
    fn bring(
        mut self,
        missed: &[Update],
        since: u64,
        to: u64,
        step: Option<(Update, [&[f32]; 2])>,
    ) -> bool {
        let mut finite = true;
        for &row in self.rows {
            let at = (row - self.start) as usize;
            let skipped = &missed[(self.taken[at] - since) as usize..(to - since) as usize];
            for (k, layer) in self.layers.iter_mut().enumerate() {
                let width = layer.width;
                if width == 0 {
                    continue;
                }
                let cells = at * width..(at + 1) * width;
                let w = &mut layer.w[cells.clone()];
                let m = &mut layer.m[cells.clone()];
                let v = &mut layer.v[cells];
                finite &= replay(skipped, w, m, v);
                if let Some((update, gradients)) = step {
                    let row = row as usize;
                    finite &= apply(
                        update,
                        w,
                        m,
                        v,
                        &gradients[k][row * width..(row + 1) * width],
                    );
                }
            }
            self.taken[at] = to + step.is_some() as u64;
        }
        finite
    }
}

/// What a saved optimizer holds: its moments as modules shaped as the network, and its steps.
#[derive(Module, Debug)]
struct OptimizerState<B: Backend> {
    first: ActorCritic<B>,
    second: ActorCritic<B>,
    steps: Param<Tensor<B, 1, Int>>,
}

/// `x`, or 0 where it is subnormal (below f32's smallest normal number).
///
/// The moments of a first-layer row whose inputs stay off decay by beta_1 (or beta_2) every
/// step, and after a few hundred steps fall into the subnormal range, where x86 CPUs compute
/// many times slower: with the frame beside its difference, a 30-minute PPO run spent most of
/// the optimizer's time there, and its frames/s halved. A moment that small moves no weight
/// (its step is below a weight's last bit), so this is Burn's rule wherever a step changes
/// anything; on normal numbers it is the same to the bit.
#[inline(always)]
fn normal_or_zero(x: f32) -> f32 {
    if x.abs() < f32::MIN_POSITIVE {
        0.0
    } else {
        x
    }
}

/// One step's constants, in the form burn-optim 0.21 computes them (moments that become
/// subnormal are set to 0, [`normal_or_zero`]).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Update {
    Adam {
        beta_1: f32,
        beta_2: f32,
        /// sqrt(1 - beta_2^t) / (1 - beta_1^t)
        factor: f32,
        /// epsilon sqrt(1 - beta_2^t)
        epsilon: f32,
        learning_rate: f32,
        scale: f32,
    },
    RmsProp {
        alpha: f32,
        epsilon: f32,
        learning_rate: f32,
        scale: f32,
    },
}

impl Update {
    /// Whether this step, with a zero gradient, leaves a weight whose first moment is 0 as it
    /// is (the step is then 0 x factor / (sqrt(v) + epsilon) x learning rate = +0).
    fn is_still_without_momentum(&self) -> bool {
        let usable = |learning_rate: f32, epsilon: f32| {
            learning_rate.is_finite() && learning_rate >= 0.0 && epsilon > 0.0
        };
        match *self {
            Self::Adam {
                factor,
                epsilon,
                learning_rate,
                ..
            } => factor.is_finite() && factor >= 0.0 && usable(learning_rate, epsilon),
            Self::RmsProp {
                epsilon,
                learning_rate,
                ..
            } => usable(learning_rate, epsilon),
        }
    }

    /// The constants each weight's step uses, and the gradient's scale.
    fn cell(&self) -> (Cell, f32) {
        match *self {
            Self::Adam {
                beta_1,
                beta_2,
                factor,
                epsilon,
                learning_rate,
                scale,
            } => {
                let adam = AdamCell {
                    beta_1,
                    beta_2,
                    factor,
                    epsilon,
                    learning_rate,
                };
                (Cell::Adam(adam), scale)
            }
            Self::RmsProp {
                alpha,
                epsilon,
                learning_rate,
                scale,
            } => {
                let rmsprop = RmsPropCell {
                    alpha,
                    epsilon,
                    learning_rate,
                };
                (Cell::RmsProp(rmsprop), scale)
            }
        }
    }

    /// How much the second moment keeps of itself each step.
    fn second_decay(&self) -> f32 {
        match *self {
            Self::Adam { beta_2, .. } => beta_2,
            Self::RmsProp { alpha, .. } => alpha,
        }
    }

    fn new(rule: InPlaceRule, steps: u64, learning_rate: f32, scale: f32) -> Self {
        match rule {
            InPlaceRule::Adam {
                beta_1,
                beta_2,
                epsilon,
            } => {
                let time = steps.min(i32::MAX as u64) as i32;
                let correction_2 = (1.0 - beta_2.powi(time)).sqrt();
                Self::Adam {
                    beta_1,
                    beta_2,
                    factor: correction_2 / (1.0 - beta_1.powi(time)),
                    epsilon: epsilon * correction_2,
                    learning_rate,
                    scale,
                }
            }
            InPlaceRule::RmsProp { alpha, epsilon } => Self::RmsProp {
                alpha,
                epsilon,
                learning_rate,
                scale,
            },
        }
    }
}

/// Updates the weights `w` and moments `m`, `v` along the gradient `g` by `update`; returns
/// whether every new weight is finite. Compiled for AVX2 too, chosen at run time: this loop
/// bounds the optimizer, and twice as wide it takes about 0.6 of the time, to the same bits.
#[multiversion::multiversion(targets("x86_64+avx2"))]
fn apply(update: Update, w: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32]) -> bool {
    let mut bad = 0u32;
    let (cell, scale) = update.cell();
    match cell {
        Cell::Adam(adam) => {
            for (((w, m), v), &g) in w.iter_mut().zip(m).zip(v).zip(g) {
                bad |= adam.step(w, m, v, g * scale);
            }
        }
        Cell::RmsProp(rmsprop) => {
            for ((w, v), &g) in w.iter_mut().zip(v).zip(g) {
                bad |= rmsprop.step(w, v, g * scale);
            }
        }
    }
    bad == 0
}

/// The steps `missed` with a zero gradient, one after the other, on the weights `w` and
/// moments `m`, `v` of a row that none of them touched: [`apply`] along zeros, each value read
/// and written once. Returns whether every weight is finite. Compiled for AVX2 too, chosen at
/// run time (the same bits).
#[multiversion::multiversion(targets("x86_64+avx2"))]
fn replay(missed: &[Update], w: &mut [f32], m: &mut [f32], v: &mut [f32]) -> bool {
    if missed.is_empty() {
        return true;
    }
    // Without a first moment (RMSProp's is always 0; Adam's has decayed to 0 after some 800
    // steps untouched) the steps move no weight and only the second moment decays.
    let no_momentum = m.iter().all(|m| m.to_bits() == 0);
    if no_momentum && missed.iter().all(Update::is_still_without_momentum) {
        if v.iter().all(|v| v.to_bits() == 0) {
            return true;
        }
        for update in missed {
            let decay = update.second_decay();
            for v in v.iter_mut() {
                *v = second_moment(*v, 0.0, decay);
            }
        }
        return true;
    }
    let mut bad = 0u32;
    for update in missed {
        match update.cell().0 {
            Cell::Adam(adam) => {
                for ((w, m), v) in w.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()) {
                    bad |= adam.step(w, m, v, 0.0);
                }
            }
            Cell::RmsProp(rmsprop) => {
                for (w, v) in w.iter_mut().zip(v.iter_mut()) {
                    bad |= rmsprop.step(w, v, 0.0);
                }
            }
        }
    }
    bad == 0
}

/// A step's constants for one weight.
#[derive(Debug, Clone, Copy)]
enum Cell {
    Adam(AdamCell),
    RmsProp(RmsPropCell),
}

#[derive(Debug, Clone, Copy)]
struct AdamCell {
    beta_1: f32,
    beta_2: f32,
    factor: f32,
    epsilon: f32,
    learning_rate: f32,
}

impl AdamCell {
    /// One weight's step along `g` (already scaled); 1 if the new weight is not finite.
    #[inline(always)]
    fn step(self, w: &mut f32, m: &mut f32, v: &mut f32, g: f32) -> u32 {
        *m = normal_or_zero(*m * self.beta_1 + g * (1.0 - self.beta_1));
        *v = second_moment(*v, g, self.beta_2);
        *w -= (*m * self.factor / (v.sqrt() + self.epsilon)) * self.learning_rate;
        not_finite(*w)
    }
}

#[derive(Debug, Clone, Copy)]
struct RmsPropCell {
    alpha: f32,
    epsilon: f32,
    learning_rate: f32,
}

impl RmsPropCell {
    /// One weight's step along `g` (already scaled); 1 if the new weight is not finite.
    #[inline(always)]
    fn step(self, w: &mut f32, v: &mut f32, g: f32) -> u32 {
        *v = second_moment(*v, g, self.alpha);
        *w -= (g / (v.sqrt() + self.epsilon)) * self.learning_rate;
        not_finite(*w)
    }
}

/// The running mean of squares after `g`, keeping `decay` of the last.
#[inline(always)]
fn second_moment(v: f32, g: f32, decay: f32) -> f32 {
    normal_or_zero(v * decay + g * g * (1.0 - decay))
}

/// 1 if `w` is infinite or NaN (its exponent bits all set), else 0. The check runs inside the
/// loops (a pass fewer over memory, which bounds them) as an integer OR, which vectorises
/// where a float sum or an early exit would not.
#[inline(always)]
fn not_finite(w: f32) -> u32 {
    (w.to_bits() & 0x7f80_0000 == 0x7f80_0000) as u32
}

#[cfg(test)]
mod tests;
