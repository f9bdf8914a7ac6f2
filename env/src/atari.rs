//! The preprocessing of the DQN and PPO Atari papers (Mnih et al. 2015; Gymnasium's
//! `AtariPreprocessing` with `FrameStack`, as CleanRL's `ppo_atari.py` uses them): the
//! screen's luminance, the pixelwise maximum of a step's last two frames (Atari sprites
//! flicker from one frame to the next), an area-averaged resize to 84 x 84, and the last four
//! such images stacked, so that a convolutional policy sees motion.

use std::collections::VecDeque;

/// Side of the resized square image.
pub const ATARI_SIDE: usize = 84;
/// Images in a stack.
pub const ATARI_FRAMES: usize = 4;
/// Bytes of one stacked observation: 4 x 84 x 84, oldest image first, each row-major.
pub const ATARI_INPUT_SIZE: usize = ATARI_FRAMES * ATARI_SIDE * ATARI_SIDE;

/// ALE's grayscale of an RGB colour: its palette's luminance, ITU-R 601 weights, rounded.
pub fn luminance(r: u8, g: u8, b: u8) -> u8 {
    (f64::from(r) * 0.2989 + f64::from(g) * 0.5870 + f64::from(b) * 0.1140).round() as u8
}

/// The luminance of every pixel of a row-major RGB image.
pub fn grayscale(rgb: &[u8]) -> Vec<u8> {
    rgb.chunks_exact(3)
        .map(|p| luminance(p[0], p[1], p[2]))
        .collect()
}

/// The pixelwise maximum of two images of one size.
pub fn max_of(a: &[u8], b: &[u8]) -> Vec<u8> {
    assert_eq!(a.len(), b.len(), "images of different sizes");
    a.iter().zip(b).map(|(x, y)| *x.max(y)).collect()
}

/// For each of `dst` output cells, the input cells it covers and by how much, when `src`
/// cells are shrunk onto `dst` (each output cell covers `src / dst` input cells, the first
/// and last partly).
fn area_weights(src: usize, dst: usize) -> Vec<Vec<(usize, f64)>> {
    let scale = src as f64 / dst as f64;
    (0..dst)
        .map(|d| {
            let (start, end) = (d as f64 * scale, (d + 1) as f64 * scale);
            (start.floor() as usize..(end.ceil() as usize).min(src))
                .map(|s| {
                    let overlap = end.min(s as f64 + 1.0) - start.max(s as f64);
                    (s, overlap)
                })
                .filter(|&(_, w)| w > 1e-12)
                .collect()
        })
        .collect()
}

/// A `height x width` gray image resized to 84 x 84 by area averaging (what OpenCV's
/// `INTER_AREA` does when shrinking): each output pixel is the mean of the input it covers,
/// partly covered pixels weighted by the part.
pub fn resize_84(gray: &[u8], height: usize, width: usize) -> Vec<u8> {
    assert_eq!(gray.len(), height * width, "image of another size");
    let (rows, columns) = (
        area_weights(height, ATARI_SIDE),
        area_weights(width, ATARI_SIDE),
    );
    let area = (height as f64 / ATARI_SIDE as f64) * (width as f64 / ATARI_SIDE as f64);
    // Columns first (height x 84 sums), then rows.
    let mut narrow = vec![0.0f64; height * ATARI_SIDE];
    for y in 0..height {
        let row = &gray[y * width..(y + 1) * width];
        for (x, cover) in columns.iter().enumerate() {
            narrow[y * ATARI_SIDE + x] = cover.iter().map(|&(s, w)| w * f64::from(row[s])).sum();
        }
    }
    let mut out = vec![0u8; ATARI_SIDE * ATARI_SIDE];
    for (y, cover) in rows.iter().enumerate() {
        for x in 0..ATARI_SIDE {
            let sum: f64 = cover
                .iter()
                .map(|&(s, w)| w * narrow[s * ATARI_SIDE + x])
                .sum();
            out[y * ATARI_SIDE + x] = (sum / area).round().clamp(0.0, 255.0) as u8;
        }
    }
    out
}

/// The last [`ATARI_FRAMES`] images of an episode. A reset fills it with the first image, as
/// Gymnasium's `FrameStack` does, so the first observation is already a whole stack.
#[derive(Debug, Clone, Default)]
pub struct FrameStack {
    images: VecDeque<Vec<u8>>,
}

impl FrameStack {
    /// Starts an episode with its first image.
    pub fn reset(&mut self, first: Vec<u8>) {
        self.images.clear();
        for _ in 1..ATARI_FRAMES {
            self.images.push_back(first.clone());
        }
        self.images.push_back(first);
    }

    /// Adds a step's image; the oldest leaves the stack.
    pub fn push(&mut self, image: Vec<u8>) {
        if self.images.len() == ATARI_FRAMES {
            self.images.pop_front();
        }
        self.images.push_back(image);
    }

    /// Empties it: the next image starts a new episode's stack ([`FrameStack::reset`]).
    pub fn clear(&mut self) {
        self.images.clear();
    }

    /// Whether no image has been added since it was made or emptied.
    pub fn is_empty(&self) -> bool {
        self.images.is_empty()
    }

    /// The latest image.
    pub fn newest(&self) -> Option<&[u8]> {
        self.images.back().map(Vec::as_slice)
    }

    /// The stack as one observation, oldest image first.
    pub fn stacked(&self) -> Vec<u8> {
        self.images.iter().flatten().copied().collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn luminance_is_ales_rounded_weighted_sum() {
        assert_eq!(luminance(0, 0, 0), 0);
        assert_eq!(luminance(255, 255, 255), 255);
        // Pong's playfield (144, 72, 17): 43.0416 + 42.264 + 1.938 = 87.24.
        assert_eq!(luminance(144, 72, 17), 87);
        // A green (92, 186, 92): 27.4988 + 109.182 + 10.488 = 147.17.
        assert_eq!(luminance(92, 186, 92), 147);
        assert_eq!(grayscale(&[144, 72, 17, 92, 186, 92]), vec![87, 147]);
    }

    #[test]
    fn area_weights_cover_each_output_cell_with_its_share_of_the_input() {
        // 5 cells onto 2: each covers 2.5, the middle cell is split in halves.
        assert_eq!(
            area_weights(5, 2),
            vec![
                vec![(0, 1.0), (1, 1.0), (2, 0.5)],
                vec![(2, 0.5), (3, 1.0), (4, 1.0)]
            ]
        );
        for (src, dst) in [(210, 84), (160, 84), (84, 84)] {
            let weights = area_weights(src, dst);
            for cover in &weights {
                let sum: f64 = cover.iter().map(|(_, w)| w).sum();
                assert!((sum - src as f64 / dst as f64).abs() < 1e-9, "{src}->{dst}");
            }
            // Every input cell is used, in all exactly once.
            let total: f64 = weights.iter().flatten().map(|(_, w)| w).sum();
            assert!((total - src as f64).abs() < 1e-9);
        }
    }

    #[test]
    fn resizing_averages_the_area_each_pixel_covers() {
        // A constant image stays that constant.
        assert_eq!(resize_84(&vec![87; 210 * 160], 210, 160), vec![87; 84 * 84]);
        // One lit pixel in the corner: its whole area (1 of 2.5 x 1.905 = 4.762 pixels) lands
        // in the output's corner, 200 / 4.762 = 42 exactly; the rest stays dark.
        let mut one = vec![0u8; 210 * 160];
        one[0] = 200;
        let out = resize_84(&one, 210, 160);
        assert_eq!(out[0], 42);
        assert_eq!(out.iter().filter(|&&v| v != 0).count(), 1);
        // Row 2 of 210 is split between output rows 0 and 1 (rows 0-2.5 and 2.5-5): a lit
        // row there gives both half of what a whole covered row would.
        let mut row = vec![0u8; 210 * 160];
        row[2 * 160..3 * 160].fill(250);
        let out = resize_84(&row, 210, 160);
        // Each output pixel of rows 0 and 1: 0.5 row x 1.905 columns of 250 over 4.762 = 50.
        assert_eq!(out[0], 50);
        assert_eq!(out[ATARI_SIDE], 50);
        assert_eq!(out[2 * ATARI_SIDE], 0);
    }

    #[test]
    fn the_maximum_of_two_frames_keeps_what_either_shows() {
        assert_eq!(max_of(&[0, 9, 3], &[5, 1, 3]), vec![5, 9, 3]);
    }

    #[test]
    fn a_stack_starts_full_of_the_first_image_and_drops_the_oldest() {
        let mut stack = FrameStack::default();
        stack.reset(vec![1, 1]);
        assert_eq!(stack.stacked(), vec![1; 8]);
        stack.push(vec![2, 2]);
        stack.push(vec![3, 3]);
        assert_eq!(stack.stacked(), vec![1, 1, 1, 1, 2, 2, 3, 3]);
        stack.push(vec![4, 4]);
        stack.push(vec![5, 5]);
        assert_eq!(stack.stacked(), vec![2, 2, 3, 3, 4, 4, 5, 5]);
        stack.reset(vec![7, 7]);
        assert_eq!(stack.stacked(), vec![7; 8]);
    }
}
