//! Adam and RMSProp applied in place to an [`ActorCriticWeights`]'s weights, for A2C and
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
//!
//! The per-weight arithmetic of a step is in `update.rs`, saving and loading the state in
//! `state.rs`.

mod state;
mod update;

use crate::actor_critic::{ActorCriticGradient, ActorCriticWeights};
use crate::split::{all_on_threads, split_at_rows, split_off_front};
use update::{apply, replay, Update};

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

/// An optimizer over a copy of the weights, with its state.
#[derive(Debug, Clone, PartialEq)]
pub struct InPlaceOptimizer {
    rule: InPlaceRule,
    /// Adam's first moment, shaped as the weights (zeros, unused, for RMSProp).
    first: ActorCriticWeights,
    /// Adam's second moment, or RMSProp's running mean of squares.
    second: ActorCriticWeights,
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

/// The parts of [`ActorCriticWeights::parts_mut`] that are first-layer weights.
const FIRST_LAYERS: [usize; 2] = [0, 4];

/// Parts longer than this are split across the threads.
const SPLIT_ABOVE: usize = 1 << 16;

impl InPlaceOptimizer {
    /// A fresh optimizer (zero moments) for weights shaped as `like`.
    pub fn new(rule: InPlaceRule, like: &ActorCriticWeights) -> Self {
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
        weights: &mut ActorCriticWeights,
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
        weights: &mut ActorCriticWeights,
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
        weights: &mut ActorCriticWeights,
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
    pub fn catch_up(&mut self, weights: &mut ActorCriticWeights, threads: usize) -> bool {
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
        weights: &mut ActorCriticWeights,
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

#[cfg(test)]
mod tests;
