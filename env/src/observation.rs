//! The paper's preprocessing, and the sparse observation it produces.

/// Side of the preprocessed square image.
pub const PREPROCESSED_SIDE: usize = 80;
/// Number of network inputs: 80 x 80.
pub const INPUT_SIZE: usize = PREPROCESSED_SIDE * PREPROCESSED_SIDE;

/// First screen row kept by the crop (drops the score).
const CROP_TOP: usize = 35;
/// The two background reds of Pong's playfield.
const BACKGROUND_REDS: [u8; 2] = [144, 109];

/// An observation as the indices of its active (1.0) inputs, in increasing order, or, for a
/// convolutional policy ([`crate::ObservationKind::Atari`]), as a stack of gray images.
///
/// Only a few dozen of Pong's 6,400 inputs are on in a frame, so this is both smaller and
/// faster to feed to a network than the dense vector, which [`Observation::to_dense`] gives.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Observation {
    active: Vec<u32>,
    size: usize,
    /// The pixels of an image observation (empty for the sparse kinds).
    pixels: Vec<u8>,
    frame: Option<Vec<u8>>,
}

impl Observation {
    /// An observation of `size` inputs with the given active indices (sorted and deduplicated here).
    ///
    /// # Panics
    /// If an index is not below `size`: that is a bug in the caller, not a user error.
    pub fn from_active(mut active: Vec<u32>, size: usize) -> Self {
        active.sort_unstable();
        active.dedup();
        assert!(
            active.last().is_none_or(|&i| (i as usize) < size),
            "active input out of range"
        );
        Self {
            active,
            size,
            pixels: Vec::new(),
            frame: None,
        }
    }

    /// An image observation: its pixels (0..=255), as many inputs; none of them is "active".
    pub fn from_pixels(pixels: Vec<u8>) -> Self {
        Self {
            active: Vec::new(),
            size: pixels.len(),
            pixels,
            frame: None,
        }
    }

    /// The pixels of an image observation; empty for a sparse one.
    pub fn pixels(&self) -> &[u8] {
        &self.pixels
    }

    /// Moves the pixels out.
    pub fn into_pixels(self) -> Vec<u8> {
        self.pixels
    }

    /// An observation from indices already sorted and unique (the preprocessing's output).
    pub(crate) fn from_sorted_active(active: Vec<u32>, size: usize) -> Self {
        debug_assert!(active.windows(2).all(|w| w[0] < w[1]));
        Self {
            active,
            size,
            pixels: Vec::new(),
            frame: None,
        }
    }

    /// Attaches the raw RGB frame the observation was made from.
    pub fn with_frame(mut self, frame: Vec<u8>) -> Self {
        self.frame = Some(frame);
        self
    }

    /// Indices of the inputs that are 1.0.
    pub fn active(&self) -> &[u32] {
        &self.active
    }

    /// Moves the active indices out.
    pub fn into_active(self) -> Vec<u32> {
        self.active
    }

    /// Number of inputs of the dense form.
    pub fn size(&self) -> usize {
        self.size
    }

    /// The dense input vector: 1.0 at the active indices, 0.0 elsewhere; an image's pixels as
    /// they are.
    pub fn to_dense(&self) -> Vec<f32> {
        if !self.pixels.is_empty() {
            return self.pixels.iter().map(|&p| f32::from(p)).collect();
        }
        let mut dense = vec![0.0; self.size];
        for &i in &self.active {
            dense[i as usize] = 1.0;
        }
        dense
    }

    /// The raw 210 x 160 x 3 RGB frame, when the environment was asked to keep it.
    pub fn frame(&self) -> Option<&[u8]> {
        self.frame.as_deref()
    }

    /// Moves the raw frame out, if any.
    pub fn take_frame(&mut self) -> Option<Vec<u8>> {
        self.frame.take()
    }
}

/// The difference of two preprocessed frames, which shows the ball's motion, kept sparse in two
/// channels of `INPUT_SIZE` inputs each: input `i` is on where pixel `i` turned on since
/// `previous`, input `INPUT_SIZE + i` where it turned off. Both lists are sorted.
pub fn frame_difference(previous: &[u32], current: &[u32]) -> Vec<u32> {
    let appeared = current
        .iter()
        .filter(|i| previous.binary_search(i).is_err())
        .copied();
    let vanished = previous
        .iter()
        .filter(|i| current.binary_search(i).is_err())
        .map(|&i| INPUT_SIZE as u32 + i);
    appeared.chain(vanished).collect()
}

/// The paper's preprocessing of one 210 x 160 RGB frame: crop rows 35..195, keep every second
/// row and column, keep the red channel, background reds become 0 and anything else non-zero 1.
/// Returns the active indices of the row-major 80 x 80 result.
///
/// # Panics
/// If `rgb` is shorter than a 210 x 160 x 3 frame.
pub fn preprocess(rgb: &[u8]) -> Vec<u32> {
    let mut active = Vec::with_capacity(64);
    preprocess_into(rgb, &mut active);
    active
}

/// Whether a pixel of this red is on after preprocessing.
fn red_is_on(red: u8) -> bool {
    red != 0 && !BACKGROUND_REDS.contains(&red)
}

/// What preprocessing makes of a palette entry, as far as it has been seen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(crate) enum Pixel {
    #[default]
    Unknown,
    Off,
    On,
}

impl Pixel {
    /// The preprocessed value of a pixel of this red.
    pub(crate) fn of_red(red: u8) -> Self {
        if red_is_on(red) {
            Pixel::On
        } else {
            Pixel::Off
        }
    }
}

/// [`preprocess`] from a screen of palette indices, given what each palette entry seen so far
/// becomes. Returns `false`, leaving `active` unspecified, if a kept pixel has a colour
/// `palette` does not know yet; the caller then preprocesses the RGB screen and learns its
/// colours.
pub(crate) fn preprocess_indexed(
    indices: &[u8],
    palette: &[Pixel; 256],
    active: &mut Vec<u32>,
) -> bool {
    const WIDTH: usize = crate::SCREEN_WIDTH;
    active.clear();
    for row in 0..PREPROCESSED_SIDE {
        let screen_row = &indices[(CROP_TOP + 2 * row) * WIDTH..][..WIDTH];
        for (col, pair) in screen_row.chunks_exact(2).enumerate() {
            match palette[pair[0] as usize] {
                Pixel::Off => {}
                Pixel::On => active.push((row * PREPROCESSED_SIDE + col) as u32),
                Pixel::Unknown => return false,
            }
        }
    }
    true
}

/// [`preprocess`] into a reused buffer.
pub(crate) fn preprocess_into(rgb: &[u8], active: &mut Vec<u32>) {
    const WIDTH: usize = crate::SCREEN_WIDTH;
    assert!(
        rgb.len() >= crate::SCREEN_HEIGHT * WIDTH * 3,
        "frame too small"
    );
    active.clear();
    for row in 0..PREPROCESSED_SIDE {
        let screen_row = CROP_TOP + 2 * row;
        for col in 0..PREPROCESSED_SIDE {
            if red_is_on(rgb[(screen_row * WIDTH + 2 * col) * 3]) {
                active.push((row * PREPROCESSED_SIDE + col) as u32);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{SCREEN_HEIGHT, SCREEN_WIDTH};

    fn frame_of(red: u8) -> Vec<u8> {
        let mut f = vec![0u8; SCREEN_HEIGHT * SCREEN_WIDTH * 3];
        for px in f.chunks_mut(3) {
            px[0] = red;
            px[1] = 7;
            px[2] = 9;
        }
        f
    }

    fn set_red(frame: &mut [u8], row: usize, col: usize, red: u8) {
        frame[(row * SCREEN_WIDTH + col) * 3] = red;
    }

    #[test]
    fn background_reds_and_black_are_off() {
        assert!(preprocess(&frame_of(144)).is_empty());
        assert!(preprocess(&frame_of(109)).is_empty());
        assert!(preprocess(&frame_of(0)).is_empty());
    }

    #[test]
    fn any_other_red_is_on_everywhere() {
        assert_eq!(preprocess(&frame_of(1)).len(), INPUT_SIZE);
        assert_eq!(preprocess(&frame_of(236)).len(), INPUT_SIZE);
    }

    #[test]
    fn only_the_red_channel_counts() {
        let mut f = frame_of(144);
        // Green and blue of a kept pixel do not matter.
        f[(35 * SCREEN_WIDTH) * 3 + 1] = 255;
        f[(35 * SCREEN_WIDTH) * 3 + 2] = 255;
        assert!(preprocess(&f).is_empty());
    }

    #[test]
    fn crop_edges() {
        let mut f = frame_of(144);
        // Rows 34 and 195 are outside the crop; rows 35 and 193 are the first and last kept.
        for col in 0..SCREEN_WIDTH {
            set_red(&mut f, 34, col, 200);
            set_red(&mut f, 195, col, 200);
        }
        assert!(preprocess(&f).is_empty());
        set_red(&mut f, 35, 0, 200);
        set_red(&mut f, 193, 158, 200);
        assert_eq!(preprocess(&f), vec![0, 79 * 80 + 79]);
    }

    #[test]
    fn odd_rows_and_columns_are_skipped() {
        let mut f = frame_of(144);
        set_red(&mut f, 36, 10, 200); // odd offset from the crop: skipped
        set_red(&mut f, 37, 11, 200); // odd column: skipped
        assert!(preprocess(&f).is_empty());
        set_red(&mut f, 37, 10, 200); // kept row 1, kept column 5
        assert_eq!(preprocess(&f), vec![80 + 5]);
    }

    #[test]
    fn frame_difference_by_hand() {
        // Pixel 5 stays, 7 turns on, 2 turns off.
        assert_eq!(
            frame_difference(&[2, 5], &[5, 7]),
            vec![7, INPUT_SIZE as u32 + 2]
        );
        assert!(frame_difference(&[1, 2, 3], &[1, 2, 3]).is_empty());
        assert_eq!(frame_difference(&[], &[4]), vec![4]);
        // On constructed frames: a ball that moves one kept column right.
        let mut before = frame_of(144);
        let mut after = frame_of(144);
        set_red(&mut before, 101, 40, 236);
        set_red(&mut after, 101, 42, 236);
        let (b, a) = (preprocess(&before), preprocess(&after));
        assert_eq!(
            (b.clone(), a.clone()),
            (vec![33 * 80 + 20], vec![33 * 80 + 21])
        );
        assert_eq!(
            frame_difference(&b, &a),
            vec![33 * 80 + 21, INPUT_SIZE as u32 + 33 * 80 + 20]
        );
    }

    #[test]
    fn dense_form_matches_active_list() {
        let obs = Observation::from_active(vec![7, 3, 3], 10);
        assert_eq!(obs.active(), &[3, 7]);
        assert_eq!(obs.to_dense(), vec![0., 0., 0., 1., 0., 0., 0., 1., 0., 0.]);
    }
}
