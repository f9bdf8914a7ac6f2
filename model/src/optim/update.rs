//! One optimizer step's arithmetic: its constants ([`Update`], as burn-optim 0.21 computes
//! them) and the passes that apply it to a slice of weights and moments ([`apply`], and
//! [`replay`] for steps a row missed), down to each weight's Adam or RMSProp rule.

use super::InPlaceRule;

/// `x`, or 0 where it is subnormal (below f32's smallest normal number).
///
/// The moments of a first-layer row whose inputs stay off decay by beta_1 (or beta_2) every
/// step, and after a few hundred steps fall into the subnormal range, where x86 CPUs compute
/// many times slower: with the frame beside its difference, a 30-minute PPO run spent most of
/// the optimizer's time there, and its frames/s halved. A moment that small moves no weight
/// (its step is below a weight's last bit), so this is Burn's rule wherever a step changes
/// anything; on normal numbers it is the same to the bit.
#[inline(always)]
pub(super) fn normal_or_zero(x: f32) -> f32 {
    if x.abs() < f32::MIN_POSITIVE {
        0.0
    } else {
        x
    }
}

/// One step's constants, in the form burn-optim 0.21 computes them (moments that become
/// subnormal are set to 0, [`normal_or_zero`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Update {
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

    pub(super) fn new(rule: InPlaceRule, steps: u64, learning_rate: f32, scale: f32) -> Self {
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
pub(super) fn apply(
    update: Update,
    w: &mut [f32],
    m: &mut [f32],
    v: &mut [f32],
    g: &[f32],
) -> bool {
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
pub(super) fn replay(missed: &[Update], w: &mut [f32], m: &mut [f32], v: &mut [f32]) -> bool {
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
