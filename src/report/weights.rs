//! The first-layer weights as images (the paper's Figure 3): per run, the units whose learned
//! change has the most spatial structure, their weights and that change, and a grid of all units.

use crate::files::write_through;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use model::{PolicyConfig, PolicyWeights};
use pong_env::ObservationKind;

use super::runs::AgentRun;
use crate::backend::{self, Compute};
use crate::config::TrainingConfig;
use crate::eval::observation_for;
use crate::run_dir::CONFIG_FILE;

/// Side of the weight images, and how much they are scaled up.
const SIDE: usize = pong_env::PREPROCESSED_SIDE;
const SCALE: u32 = 4;
/// Units drawn one by one per run, and units per row of the grid of all of them.
const UNITS_SHOWN: usize = 2;
const GRID_COLUMNS: usize = 20;

/// How much spatial structure a weight image has: the correlation of each weight with its
/// right and lower neighbours (0 for noise such as the initial weights, towards 1 for smooth
/// shapes).
pub fn structure(image: &[f32], side: usize) -> f64 {
    let mean = image.iter().map(|&w| w as f64).sum::<f64>() / image.len() as f64;
    let at = |r: usize, c: usize| image[r * side + c] as f64 - mean;
    let variance: f64 = image.iter().map(|&w| (w as f64 - mean).powi(2)).sum();
    if variance == 0.0 {
        return 0.0;
    }
    let mut products = 0.0;
    let mut pairs = 0usize;
    for r in 0..side {
        for c in 0..side {
            if c + 1 < side {
                products += at(r, c) * at(r, c + 1);
                pairs += 1;
            }
            if r + 1 < side {
                products += at(r, c) * at(r + 1, c);
                pairs += 1;
            }
        }
    }
    (products / pairs as f64) / (variance / image.len() as f64)
}

/// The section's heading and what its images show.
pub(super) fn write_intro(md: &mut String) -> Result<()> {
    writeln!(md, "## First-layer weights (Figure 3)\n")?;
    writeln!(
        md,
        "Each image is one hidden unit's 6,400 input weights as 80 x 80 pixels, scaled up {SCALE} \
         times: white positive, black negative, mid-gray zero, on one scale for both signs set \
         by the image's largest absolute weight, which is drawn pure white or black (each tile \
         of the grids likewise). Shown per agent are the two units whose learned change has the \
         most spatial structure (correlation of neighbouring weights; noise scores 0): each \
         unit's weights, then the change training made to them (the weights minus their initial \
         values, drawn the same way); then a grid of all units' weights.\n"
    )?;
    Ok(())
}

/// Removes the weight images of an earlier report from `out`: they may be of other units.
pub(super) fn remove_old_images(out: &Path) -> Result<()> {
    let entries =
        std::fs::read_dir(out).with_context(|| format!("could not read {}", out.display()))?;
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if (name.starts_with("weights_") || name.starts_with("change_")) && name.ends_with(".png") {
            let path = entry.path();
            std::fs::remove_file(&path)
                .with_context(|| format!("could not remove {}", path.display()))?;
        }
    }
    Ok(())
}

/// An 80 x 80 part of a policy's inputs, drawn as one image.
struct Channel {
    /// The end of its images' file names, before `.png`.
    suffix: &'static str,
    /// What it is, for the markdown (empty for a frame's only channel).
    name: &'static str,
}

/// The channels of a policy's inputs, in the order of its inputs: a frame's one, a frame
/// difference's two (input `i` is on where pixel `i` turned on since the previous frame, input
/// 6,400 + `i` where it turned off, as `pong_env::frame_difference` lays them out), or the frame
/// before those two (an observation with the previous action has them too, its last 18 inputs
/// not drawn). `None` for inputs that are no such images.
fn channels(input_size: usize) -> Option<&'static [Channel]> {
    const FRAME: &[Channel] = &[Channel {
        suffix: "",
        name: "",
    }];
    const ON: Channel = Channel {
        suffix: "_on",
        name: "pixels turned on",
    };
    const OFF: Channel = Channel {
        suffix: "_off",
        name: "pixels turned off",
    };
    const DIFFERENCE: &[Channel] = &[ON, OFF];
    const FRAME_AND_DIFFERENCE: &[Channel] = &[
        Channel {
            suffix: "_frame",
            name: "the frame",
        },
        ON,
        OFF,
    ];
    match observation_for(input_size).ok()? {
        ObservationKind::Frame => Some(FRAME),
        ObservationKind::Difference => Some(DIFFERENCE),
        ObservationKind::FrameAndDifference | ObservationKind::FrameDifferenceAndAction => {
            Some(FRAME_AND_DIFFERENCE)
        }
        ObservationKind::Atari => None,
    }
}

/// What a frame-difference run's images show, before its units.
fn write_difference_note(md: &mut String, run: &str, channels: usize) -> Result<()> {
    let (sees, frame) = if channels == 3 {
        (
            "the frame beside the difference of consecutive frames, 19,200 inputs",
            "the weights of the frame (files ending `_frame`), then ",
        )
    } else {
        ("the difference of consecutive frames, 12,800 inputs", "")
    };
    writeln!(
        md,
        "{run} sees {sees}: each of its units is drawn as {channels} 80 x 80 images, first \
         {frame}the weights of the pixels turned on since the previous frame (files ending \
         `_on`), then those of the pixels turned off (`_off`).\n"
    )?;
    Ok(())
}

/// Draws the first layer of `run`'s saved policy, whichever network it is, and writes its
/// paragraph.
pub(super) fn write_policy_weights(
    md: &mut String,
    run: &AgentRun,
    policy: &crate::eval::SavedPolicy,
    out: &Path,
) -> Result<()> {
    match policy {
        crate::eval::SavedPolicy::Mlp(weights) => write_run_weights(md, run, weights, out),
        crate::eval::SavedPolicy::Conv(sampler) => {
            write_conv_filters(md, run, sampler.network(), out)
        }
    }
}

/// A run's name as part of a file name: a sweep's runs are named `<agent>/seed-<S>`, and
/// their images lie side by side in the sweep's report folder.
fn file_part(name: &str) -> String {
    name.replace('/', "_")
}

/// Draws `run`'s units into `out` and writes their paragraph; a policy whose inputs are not
/// 80 x 80 images gets none.
pub(super) fn write_run_weights(
    md: &mut String,
    run: &AgentRun,
    policy: &PolicyWeights,
    out: &Path,
) -> Result<()> {
    let Some(channels) = channels(policy.input_size()) else {
        return Ok(());
    };
    if channels.len() > 1 {
        write_difference_note(md, &run.name, channels.len())?;
    }
    let initial = initial_policy(run, policy);
    let change = |j: usize| change(policy, initial.as_ref(), j);
    let mut line = format!("**{}**:", run.name);
    for (j, score) in ranked_units(policy, &change).into_iter().take(UNITS_SHOWN) {
        let weights = policy.input_weights(j);
        let stem = format!("weights_{}_neuron{j}", file_part(&run.name));
        draw_unit(
            &mut line,
            (&weights, channels),
            &stem,
            &format!("unit {j}"),
            out,
        )?;
        if let Some(delta) = change(j) {
            let stem = format!("change_{}_neuron{j}", file_part(&run.name));
            let what = format!("change of unit {j}");
            draw_unit(&mut line, (&delta, channels), &stem, &what, out)?;
        }
        write!(line, " (unit {j}, structure {score:.2})")?;
    }
    let mut grids = Vec::new();
    for (c, channel) in channels.iter().enumerate() {
        let grid = format!("weights_{}_all{}.png", file_part(&run.name), channel.suffix);
        save(&weight_grid(policy, GRID_COLUMNS, c), out, &grid)?;
        grids.push(format!(
            "{}[{grid}]({grid})",
            labelled("", channel.name, " ")
        ));
    }
    writeln!(
        md,
        "{line}\n\nAll {} units: {}\n",
        policy.hidden_size(),
        grids.join(", ")
    )?;
    Ok(())
}

/// How much the convolutional network's filters are scaled up, and filters per row.
const FILTER_SCALE: u32 = 6;
const FILTER_COLUMNS: usize = 8;

/// Draws the first convolution's filters of `run`'s convolutional network into `out`, with
/// the change training made to them (the network's initialisation is its seed's alone), and
/// writes their paragraph.
pub(super) fn write_conv_filters<B: burn::tensor::backend::Backend>(
    md: &mut String,
    run: &AgentRun,
    network: &model::ConvPolicy<B>,
    out: &Path,
) -> Result<()> {
    let weights = filter_weights(network);
    let [filters, frames, kernel, _] = network.conv1.weight.dims();
    let file = format!("weights_{}_filters.png", file_part(&run.name));
    save(&filter_grid(&weights, frames, kernel), out, &file)?;
    let mut line = format!(
        "**{}** (the convolutional network): the {filters} filters of its first convolution, \
         each {kernel} x {kernel} over the {frames} stacked images (oldest left), scaled up \
         {FILTER_SCALE} times, each filter on its own scale: [{file}]({file})",
        run.name
    );
    let config = TrainingConfig::read(&run.dir.join(CONFIG_FILE)).ok();
    if let Some(config) = config {
        let initial = network
            .config()
            .init::<Compute>(config.seed, &backend::device());
        let change: Vec<f32> = weights
            .iter()
            .zip(filter_weights(&initial))
            .map(|(w, w0)| w - w0)
            .collect();
        let file = format!("change_{}_filters.png", file_part(&run.name));
        save(&filter_grid(&change, frames, kernel), out, &file)?;
        write!(line, "; the change training made to them: [{file}]({file})")?;
    }
    writeln!(md, "{line}.\n")?;
    Ok(())
}

/// The first convolution's weights, `[filters, frames, kernel, kernel]` row-major.
fn filter_weights<B: burn::tensor::backend::Backend>(network: &model::ConvPolicy<B>) -> Vec<f32> {
    network
        .conv1
        .weight
        .val()
        .into_data()
        .convert::<f32>()
        .to_vec()
        .expect("converted to f32")
}

/// Filters (each `frames` images of `kernel x kernel` side by side) in a grid of
/// [`FILTER_COLUMNS`], white gaps between images and wider ones between filters.
pub(super) fn filter_grid(weights: &[f32], frames: usize, kernel: usize) -> image::GrayImage {
    let per_filter = frames * kernel * kernel;
    let filters = weights.len() / per_filter;
    let rows = filters.div_ceil(FILTER_COLUMNS);
    let side = kernel as u32 * FILTER_SCALE;
    let tile_width = frames as u32 * (side + 1);
    let (cell_width, cell_height) = (tile_width + 4, side + 4);
    let mut grid = image::GrayImage::from_pixel(
        FILTER_COLUMNS as u32 * cell_width,
        rows as u32 * cell_height,
        image::Luma([255]),
    );
    for (f, filter) in weights.chunks(per_filter).enumerate() {
        let max = filter
            .iter()
            .fold(0f32, |m, w| m.max(w.abs()))
            .max(f32::MIN_POSITIVE);
        let (x0, y0) = (
            (f % FILTER_COLUMNS) as u32 * cell_width + 2,
            (f / FILTER_COLUMNS) as u32 * cell_height + 2,
        );
        for (i, w) in filter.iter().enumerate() {
            let (frame, row, column) = (i / (kernel * kernel), i / kernel % kernel, i % kernel);
            let gray = gray_of(*w, max);
            let x = x0 + frame as u32 * (side + 1) + column as u32 * FILTER_SCALE;
            let y = y0 + row as u32 * FILTER_SCALE;
            for dy in 0..FILTER_SCALE {
                for dx in 0..FILTER_SCALE {
                    grid.put_pixel(x + dx, y + dy, image::Luma([gray]));
                }
            }
        }
    }
    grid
}

/// `name` between `before` and `after`, or nothing if `name` is empty.
fn labelled(before: &str, name: &str, after: &str) -> String {
    if name.is_empty() {
        String::new()
    } else {
        format!("{before}{name}{after}")
    }
}

/// Saves an image of each channel of `weights` as `{stem}{suffix}.png` in `out`, and links
/// them in `line` as `what` (and the channel's name).
fn draw_unit(
    line: &mut String,
    (weights, channels): (&[f32], &[Channel]),
    stem: &str,
    what: &str,
    out: &Path,
) -> Result<()> {
    for (channel, weights) in channels.iter().zip(weights.chunks(SIDE * SIDE)) {
        let file = format!("{stem}{}.png", channel.suffix);
        save(&weight_image(weights, SCALE), out, &file)?;
        write!(
            line,
            " ![{what}{}]({file})",
            labelled(", ", channel.name, "")
        )?;
    }
    Ok(())
}

/// The policy the run started from, which its seed gives back (`None` without its config).
/// Early in training the raw weights are mostly that initial noise.
fn initial_policy(run: &AgentRun, policy: &PolicyWeights) -> Option<PolicyWeights> {
    let config = TrainingConfig::read(&run.dir.join(CONFIG_FILE)).ok()?;
    let initial = PolicyConfig::new()
        .with_input_size(policy.input_size())
        .with_hidden_size(policy.hidden_size())
        .with_num_actions(policy.num_actions())
        .init::<Compute>(config.seed, &backend::device());
    Some(initial.weights())
}

/// What training changed of unit `j`'s weights: the weights minus their initial values.
fn change(policy: &PolicyWeights, initial: Option<&PolicyWeights>, j: usize) -> Option<Vec<f32>> {
    let initial = initial?.input_weights(j);
    Some(
        policy
            .input_weights(j)
            .iter()
            .zip(initial)
            .map(|(w, w0)| w - w0)
            .collect(),
    )
}

/// Every unit with the structure of its change (of its weights when the change is not known),
/// averaged over its channels; most structured first.
fn ranked_units(
    policy: &PolicyWeights,
    change: &dyn Fn(usize) -> Option<Vec<f32>>,
) -> Vec<(usize, f64)> {
    let mut ranked: Vec<(usize, f64)> = (0..policy.hidden_size())
        .map(|j| {
            let weights = change(j).unwrap_or_else(|| policy.input_weights(j));
            let channels = weights.chunks_exact(SIDE * SIDE);
            let n = channels.len();
            let total: f64 = channels.map(|c| structure(c, SIDE)).sum();
            (j, total / n as f64)
        })
        .collect();
    ranked.sort_by(|a, b| b.1.total_cmp(&a.1));
    ranked
}

fn save(image: &image::GrayImage, out: &Path, file: &str) -> Result<()> {
    let path = out.join(file);
    write_through(&path, |tmp| {
        image
            .save(tmp)
            .with_context(|| format!("could not write {}", path.display()))
    })
}

/// A weight image in gray: zero is mid-gray, the largest positive weight white, the most
/// negative black (one scale for both signs, so that the sign reads at a glance).
pub(super) fn weight_image(weights: &[f32], scale: u32) -> image::GrayImage {
    let max = weights
        .iter()
        .fold(0f32, |m, w| m.max(w.abs()))
        .max(f32::MIN_POSITIVE);
    let side = SIDE as u32;
    image::GrayImage::from_fn(side * scale, side * scale, |x, y| {
        let w = weights[((y / scale) * side + x / scale) as usize];
        image::Luma([gray_of(w, max)])
    })
}

/// A weight's gray on the scale of `max`, the largest magnitude: 0 is mid-gray, `max` white,
/// `-max` black.
fn gray_of(w: f32, max: f32) -> u8 {
    (127.5 + 127.5 * w / max).round().clamp(0.0, 255.0) as u8
}

/// Every hidden unit's weights of input channel `channel` in a grid, `columns` wide, 2-pixel
/// gaps.
fn weight_grid(policy: &PolicyWeights, columns: usize, channel: usize) -> image::GrayImage {
    let n = policy.hidden_size();
    let rows = n.div_ceil(columns);
    let cell = SIDE as u32 + 2;
    let mut grid = image::GrayImage::from_pixel(
        columns as u32 * cell,
        rows as u32 * cell,
        image::Luma([255]),
    );
    for j in 0..n {
        let weights = policy.input_weights(j);
        let tile = weight_image(&weights[channel * SIDE * SIDE..][..SIDE * SIDE], 1);
        let (x, y) = (
            (j % columns) as u32 * cell + 1,
            (j / columns) as u32 * cell + 1,
        );
        image::imageops::replace(&mut grid, &tile, x as i64, y as i64);
    }
    grid
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn structure_tells_shapes_from_noise() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let noise: Vec<f32> = (0..6400).map(|_| rng.random_range(-1.0..1.0)).collect();
        // A bright vertical band, like a paddle's column.
        let band: Vec<f32> = (0..6400)
            .map(|i| {
                if (30..40).contains(&(i % 80)) {
                    1.0
                } else {
                    0.0
                }
            })
            .collect();
        assert!(structure(&noise, 80).abs() < 0.05);
        assert!(structure(&band, 80) > 0.8);
    }

    #[test]
    fn a_frame_is_one_channel_and_a_difference_two() {
        let names = |inputs| channels(inputs).map(|c| c.iter().map(|c| c.name).collect::<Vec<_>>());
        assert_eq!(names(6400), Some(vec![""]));
        assert_eq!(
            names(12_800),
            Some(vec!["pixels turned on", "pixels turned off"])
        );
        assert_eq!(names(100), None);
    }

    #[test]
    fn weight_images_are_white_positive_black_negative() {
        let mut w = vec![0.0f32; 6400];
        w[0] = 2.0;
        w[1] = -2.0;
        let img = weight_image(&w, 4);
        assert_eq!(img.dimensions(), (320, 320));
        assert_eq!(img.get_pixel(0, 0).0, [255]);
        assert_eq!(img.get_pixel(4, 0).0, [0]);
        assert_eq!(img.get_pixel(319, 319).0, [128]);
    }
}
