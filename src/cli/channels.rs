//! Multi-channel stacks on the command line: `--channel I:COLORMAP:LO:HI:OPACITY`
//! (parsed in [`super::args::channel`]), loading every channel of an `--input` file
//! ([`sparsevol::core::io::read_channels`]) and the colormap of each channel.
//!
//! A single-channel source without `--channel` takes the single-channel path
//! unchanged (`--tf`, `--opacity`). A stack of 2–4 channels is drawn with one colormap
//! per channel: the `--channel` given for it, else napari's default colour over the
//! upper three quarters of its range ([`ChannelStyle::default_for`]); every table
//! spans the stack's common range.

use anyhow::{Result, bail};
use clap::Args;

use sparsevol::core::channels::{self, ChannelStyle};
use sparsevol::core::{TransferFunction, Volume, VoxelType};

use super::args;
use super::message::escape;
use super::source::{Loaded, SourceArgs, TfArgs};

/// The `--channel` flag.
#[derive(Args, Debug, Clone, Default)]
pub struct ChannelArgs {
    /// Colormap and opacity window of channel I of a multi-channel stack (repeat per
    /// channel): I (0..=3), COLORMAP (red, green, blue, cyan, magenta, yellow, gray —
    /// black to that colour — or a preset such as viridis) over LO..HI in data units,
    /// opacity 0 at LO rising linearly to OPACITY (0..=1) at HI. Channels not named
    /// get magenta/green (two) or cyan, yellow, magenta, red. Composite only.
    #[arg(long = "channel", value_parser = args::channel, value_name = args::CHANNEL_TEXT)]
    pub channel: Vec<args::ChannelSpec>,
}

/// The channels after the first, and every channel's colormap (channel 0 first).
pub struct Stack {
    pub more: Vec<Volume>,
    pub tfs: Vec<TransferFunction>,
}

impl Stack {
    /// Number of channels.
    pub fn len(&self) -> usize {
        self.tfs.len()
    }

    /// The further channels with their colormaps, for
    /// [`sparsevol::core::raycast::Scene::with_channels`].
    pub fn layers(&self) -> Vec<(&Volume, &TransferFunction)> {
        self.more.iter().zip(&self.tfs[1..]).collect()
    }
}

/// Loads `source` with all its channels: channel 0 as the [`Loaded`] volume, the
/// others apart (only `--input` files have more than one).
/// With `bricking`, the memory gate counts the preparation too, as
/// [`SourceArgs::load_for_bricking`] does.
pub fn load(
    source: &SourceArgs,
    bricking: Option<&super::prepare::BrickingArgs>,
) -> Result<(Loaded, Vec<Volume>)> {
    let Some(path) = &source.input else {
        return Ok((source.load()?, Vec::new()));
    };
    // The checks `load` makes on the flags of other sources.
    if source.dims.is_some() || source.voxel_type.is_some() || source.spacing.is_some() {
        return Ok((source.load()?, Vec::new()));
    }
    let (stack, notes) = match bricking {
        Some(b) => {
            let pyr = b.pyramid_options();
            sparsevol::core::budget::with_plan(
                move |dims| sparsevol::core::budget::preparation(dims, &pyr),
                || sparsevol::core::io::read_channels(path),
            )?
        }
        None => sparsevol::core::io::read_channels(path)?,
    };
    for n in notes {
        eprintln!(
            "note: {}: {}",
            escape(&path.display().to_string()),
            escape(&n)
        );
    }
    let mut volumes = stack.into_volumes();
    let first = volumes.remove(0);
    let name = path.file_name().map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into(),
    );
    Ok((
        Loaded {
            name,
            volume: first,
            dataset: None,
        },
        volumes,
    ))
}

impl ChannelArgs {
    /// The stack to draw, or None for the single-channel path (one channel and no
    /// `--channel`). Refuses `--tf`/`--opacity` with several channels, a `--channel`
    /// index the source does not have, and an index given twice.
    pub fn resolve(
        &self,
        loaded: &Loaded,
        more: Vec<Volume>,
        tf: &TfArgs,
    ) -> Result<Option<Stack>> {
        let n = 1 + more.len();
        if n == 1 && self.channel.is_empty() {
            return Ok(None);
        }
        if n > 1 && (tf.tf.is_some() || tf.opacity.is_some()) {
            bail!(
                "the source has {n} channels: give each its colormap with --channel {} \
                 (--tf and --opacity are for single-channel sources)",
                args::CHANNEL_TEXT
            );
        }
        let mut styles: Vec<Option<ChannelStyle>> = vec![None; n];
        for spec in &self.channel {
            if spec.index >= n {
                bail!(
                    "--channel {}: the source has {n} channel{} (0..={})",
                    spec.index,
                    if n == 1 { "" } else { "s" },
                    n - 1
                );
            }
            if styles[spec.index].is_some() {
                bail!("--channel {} is given twice", spec.index);
            }
            styles[spec.index] = Some(spec.style.clone());
        }
        // Every table over the stack's common range (the GPU maps texels to table
        // positions once for all channels); defaults follow each channel's own range.
        let all = std::iter::once(&loaded.volume).chain(&more);
        let range = all.fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), v| {
            (a.min(v.range().0), b.max(v.range().1))
        });
        let mut tfs = Vec::with_capacity(n);
        for (c, style) in styles.into_iter().enumerate() {
            let v = if c == 0 { &loaded.volume } else { &more[c - 1] };
            let style = style.unwrap_or_else(|| ChannelStyle::default_for(c, n, v.range()));
            let entries = match v.voxel_type() {
                VoxelType::U8 => 256,
                _ => sparsevol::core::transfer::DEFAULT_ENTRIES,
            };
            tfs.push(channels::channel_colormap(&style, range, entries)?);
        }
        Ok(Some(Stack { more, tfs }))
    }
}
