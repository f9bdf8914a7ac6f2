//! The GIFs of the `record` command: a trained agent playing, from the emulator's own frames,
//! scaled up, with Pong's score at the top of the screen.

use std::fs::File;
use std::path::Path;

use anyhow::{Context, Result};

use pong_env::{Environment, GameRules, Pong, PongConfig, SCREEN_HEIGHT, SCREEN_WIDTH};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::eval::{action_set_for, observation_for};
use crate::files::write_through;
use crate::play::{choose_action, ActionChoice, GamePolicy};

/// What a recording holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recording {
    pub games: u64,
    pub frames: usize,
    pub width: u16,
    pub height: u16,
    pub bytes: u64,
}

/// Options of `record`.
pub struct RecordOptions {
    pub games: u64,
    pub seed: u64,
    pub choice: ActionChoice,
    /// The rules of the games (those the agent was trained under).
    pub rules: GameRules,
    /// Pixels per screen pixel.
    pub scale: u16,
    /// Keep one step in `stride` (each step is 4 emulator frames).
    pub stride: u32,
    /// At most this many steps in all, so that the file stays small.
    pub max_steps: u64,
}

/// Plays `options.games` games with `policy` and writes them to `out` as an animated GIF. Only
/// the part of each frame that changed is stored, which keeps a whole game to about a megabyte.
pub fn record(
    policy: &(impl GamePolicy + ?Sized),
    out: &Path,
    options: &RecordOptions,
) -> Result<Recording> {
    let config = PongConfig {
        rules: options.rules,
        action_set: action_set_for(policy.num_actions())?,
        observation: observation_for(policy.input_size())?,
        keep_frame: true,
        seed: options.seed,
        ..PongConfig::default()
    };
    let mut env = Pong::new(config)?;
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let scale = options.scale.max(1) as usize;
    let (width, height) = (SCREEN_WIDTH * scale, SCREEN_HEIGHT * scale);
    let mut frames = 0;
    let mut hidden = vec![0.0; policy.kept_hidden()];
    let mut probabilities = vec![0.0; policy.num_actions()];
    // Written under a temporary name and renamed when whole, like every file we write.
    write_through(out, |tmp| {
        let file =
            File::create(tmp).with_context(|| format!("could not create {}", out.display()))?;
        let mut palette: Vec<[u8; 3]> = Vec::new();
        let mut encoder = None;
        let mut previous: Option<Vec<u8>> = None;
        let mut steps = 0u64;
        // Atari frames come at 60 Hz; a GIF delay is in hundredths of a second.
        let delay = ((4 * options.stride.max(1)) as f64 * 100.0 / 60.0).round() as u16;
        'games: for game in 0..options.games {
            let (mut observation, _) = env.reset(Some(options.seed.wrapping_add(game)))?;
            loop {
                if steps.is_multiple_of(options.stride.max(1) as u64) {
                    let rgb = observation.frame().expect("frames are kept");
                    let indexed = index_colours(rgb, &mut palette)?;
                    let scaled = scale_up(&indexed, scale);
                    let encoder = match &mut encoder {
                        Some(e) => e,
                        None => encoder.insert(new_encoder(&file, width as u16, height as u16)?),
                    };
                    write_changed(
                        encoder,
                        &scaled,
                        previous.as_deref(),
                        width,
                        height,
                        &palette,
                        delay,
                    )?;
                    previous = Some(scaled);
                    frames += 1;
                }
                policy.forward(&observation, &mut hidden, &mut probabilities);
                let step = env.step(choose_action(&probabilities, options.choice, &mut rng))?;
                steps += 1;
                if step.done() || steps >= options.max_steps {
                    if steps >= options.max_steps {
                        break 'games;
                    }
                    continue 'games;
                }
                observation = step.observation;
            }
        }
        drop(encoder);
        Ok(())
    })?;
    let bytes = std::fs::metadata(out)?.len();
    Ok(Recording {
        games: options.games,
        frames,
        width: width as u16,
        height: height as u16,
        bytes,
    })
}

fn new_encoder(file: &File, width: u16, height: u16) -> Result<gif::Encoder<&File>> {
    let mut encoder = gif::Encoder::new(file, width, height, &[])?;
    encoder.set_repeat(gif::Repeat::Infinite)?;
    Ok(encoder)
}

/// The frame as indices into `palette`, growing it with new colours (Pong has a handful).
fn index_colours(rgb: &[u8], palette: &mut Vec<[u8; 3]>) -> Result<Vec<u8>> {
    rgb.chunks_exact(3)
        .map(|px| {
            let colour = [px[0], px[1], px[2]];
            match palette.iter().position(|c| *c == colour) {
                Some(i) => Ok(i as u8),
                None if palette.len() < 256 => {
                    palette.push(colour);
                    Ok((palette.len() - 1) as u8)
                }
                None => anyhow::bail!("more than 256 colours on screen"),
            }
        })
        .collect()
}

fn scale_up(indexed: &[u8], scale: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(indexed.len() * scale * scale);
    for row in indexed.chunks_exact(SCREEN_WIDTH) {
        let wide: Vec<u8> = row
            .iter()
            .flat_map(|&p| std::iter::repeat_n(p, scale))
            .collect();
        for _ in 0..scale {
            out.extend_from_slice(&wide);
        }
    }
    out
}

/// Writes the bounding box of the pixels that differ from `previous` (the whole frame first).
fn write_changed(
    encoder: &mut gif::Encoder<&File>,
    frame: &[u8],
    previous: Option<&[u8]>,
    width: usize,
    height: usize,
    palette: &[[u8; 3]],
    delay: u16,
) -> Result<()> {
    let (mut left, mut top, mut right, mut bottom) = (0, 0, width, height);
    if let Some(previous) = previous {
        let changed = |i: usize| frame[i] != previous[i];
        let rows: Vec<usize> = (0..height)
            .filter(|&y| (0..width).any(|x| changed(y * width + x)))
            .collect();
        match (rows.first(), rows.last()) {
            (Some(&first), Some(&last)) => {
                let cols: Vec<usize> = (0..width)
                    .filter(|&x| (first..=last).any(|y| changed(y * width + x)))
                    .collect();
                (left, top, right, bottom) = (cols[0], first, cols[cols.len() - 1] + 1, last + 1);
            }
            // Nothing changed: a 1-pixel frame keeps the timing.
            _ => (left, top, right, bottom) = (0, 0, 1, 1),
        }
    }
    let (w, h) = (right - left, bottom - top);
    let mut buffer = Vec::with_capacity(w * h);
    for y in top..bottom {
        buffer.extend_from_slice(&frame[y * width + left..y * width + right]);
    }
    let mut flat_palette: Vec<u8> = palette.iter().flatten().copied().collect();
    // A GIF palette has a power-of-two size of at least 2 entries.
    flat_palette.resize(3 * palette.len().next_power_of_two().max(2), 0);
    let mut gif_frame =
        gif::Frame::from_palette_pixels(w as u16, h as u16, buffer, flat_palette, None);
    gif_frame.left = left as u16;
    gif_frame.top = top as u16;
    gif_frame.delay = delay;
    gif_frame.dispose = gif::DisposalMethod::Keep;
    encoder.write_frame(&gif_frame)?;
    Ok(())
}
