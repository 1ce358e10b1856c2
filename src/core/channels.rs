//! Multi-channel stacks (confocal data with 2–4 channels): [`Channels`] holds one
//! scalar [`Volume`] per channel, all with the same dims, voxel type and world affine.
//!
//! `Volume` stays single-channel: every single-channel consumer (pyramid, relevance,
//! bricking, the GPU atlas, the ray caster) is untouched, and a stack is a small
//! container of volumes plus the few functions that combine them:
//!
//! * [`Channels::from_blocks`] splits the samples a reader decoded in one buffer
//!   (interleaved, planar, or page-interleaved as ImageJ writes them);
//! * [`channel_colormap`] builds a channel's colormap from a colour and a window;
//! * [`prepare`] bricks the **union** of the channels' relevance (a cell is kept when
//!   some channel makes it relevant), through the unchanged AMR/octree code run over a
//!   pyramid of the union's tags ([`Pyramid::of_tags`]).
//!
//! # Compositing rule (both paths)
//!
//! Channels add as *densities* at every sample (a mixture of dyes in the
//! emission–absorption model): with channel `c`'s colormap giving `rgb_c(v_c)` and
//! `α_c(v_c)`, absorption `κ_c = −ln(1 − α_c)/d0` and emission `rgb_c·κ_c`,
//!
//! ```text
//! κ = Σ_c κ_c,    q = Σ_c rgb_c · κ_c
//! ```
//!
//! and the ray integral of [`crate::core::raycast`] is taken over `κ, q`. A slice of
//! thickness Δ then has opacity `α' = 1 − Π_c (1 − α'_c)` and premultiplied colour
//! `α' · Σ_c rgb_c κ_c / κ`, which is what `shaders/slice_channels.frag` composites per
//! slice (one atlas with a component per channel, one colormap row per channel). With
//! one channel this is exactly the single-channel model. napari instead renders each
//! channel as its own layer and adds the layer images; the per-sample rule differs only
//! where channels overlap along a ray (a channel in front dims one behind it, as one
//! absorbing medium would), and it needs one pass over one atlas and one slice
//! geometry rather than a render target per channel. Where the channels occupy
//! different regions of the image, both rules give the same picture.

use super::bricking::{self, BrickingOptions, Prepared};
use super::error::{Error, Result};
use super::pyramid::Pyramid;
use super::relevance::Relevance;
use super::transfer::{Interpolation, TransferFunction};
use super::volume::{Volume, VoxelData};

/// Most channels a stack may have (the atlas holds up to four components).
pub const MAX_CHANNELS: usize = 4;

/// One to [`MAX_CHANNELS`] volumes with the same dims, voxel type and affine.
#[derive(Clone, Debug)]
pub struct Channels {
    volumes: Vec<Volume>,
}

impl Channels {
    /// A stack of `volumes`; fails when there are none or more than [`MAX_CHANNELS`],
    /// or when dims, voxel type or world affine differ from channel 0's.
    pub fn new(volumes: Vec<Volume>) -> Result<Self> {
        check_count(volumes.len(), "channels")?;
        let first = &volumes[0];
        for (c, v) in volumes.iter().enumerate().skip(1) {
            if v.dims() != first.dims() {
                return Err(Error::invalid(
                    format!("channel {c}"),
                    format!(
                        "dims {:?} differ from channel 0's {:?}",
                        v.dims(),
                        first.dims()
                    ),
                ));
            }
            if v.voxel_type() != first.voxel_type() {
                return Err(Error::invalid(
                    format!("channel {c}"),
                    format!(
                        "voxel type {} differs from channel 0's {}",
                        v.voxel_type(),
                        first.voxel_type()
                    ),
                ));
            }
            if v.world_from_voxel() != first.world_from_voxel() {
                return Err(Error::invalid(
                    format!("channel {c}"),
                    "world affine differs from channel 0's",
                ));
            }
        }
        Ok(Channels { volumes })
    }

    /// Splits `data`, which holds `channels` channels of `dims` samples each, laid out
    /// in blocks of `block` samples: sample `i` of channel `c` is at
    /// `(i / block)·channels·block + c·block + i % block`. `block` = 1 is interleaved
    /// (channel fastest: MetaImage, NRRD with the channel axis first), `block` = the
    /// volume's sample count is planar (channel slowest), `block` = one xy page is
    /// ImageJ's page order (c, z). `block` must divide the sample count.
    pub fn from_blocks(
        dims: [usize; 3],
        spacing: [f32; 3],
        data: VoxelData,
        channels: usize,
        block: usize,
    ) -> Result<Self> {
        check_count(channels, "channels")?;
        if channels == 1 {
            // No copy for the single-channel path.
            return Ok(Channels {
                volumes: vec![Volume::new(dims, spacing, data)?],
            });
        }
        let n: usize = dims.iter().product();
        if block == 0 || !n.is_multiple_of(block) || data.len() != n * channels {
            return Err(Error::invalid(
                "channels",
                format!(
                    "{} samples for {channels} channels of {n} in blocks of {block}",
                    data.len()
                ),
            ));
        }
        fn split<T: Copy>(v: &[T], channels: usize, block: usize) -> Vec<Vec<T>> {
            let mut out: Vec<Vec<T>> = (0..channels)
                .map(|_| Vec::with_capacity(v.len() / channels))
                .collect();
            for group in v.chunks_exact(channels * block) {
                for (c, part) in group.chunks_exact(block).enumerate() {
                    out[c].extend_from_slice(part);
                }
            }
            out
        }
        let parts: Vec<VoxelData> = match &data {
            VoxelData::U8(v) => split(v, channels, block)
                .into_iter()
                .map(VoxelData::U8)
                .collect(),
            VoxelData::U16(v) => split(v, channels, block)
                .into_iter()
                .map(VoxelData::U16)
                .collect(),
            VoxelData::F32(v) => split(v, channels, block)
                .into_iter()
                .map(VoxelData::F32)
                .collect(),
        };
        drop(data);
        let volumes = parts
            .into_iter()
            .map(|d| Volume::new(dims, spacing, d))
            .collect::<Result<Vec<_>>>()?;
        Channels::new(volumes)
    }

    /// Number of channels (1 ..= [`MAX_CHANNELS`]).
    pub fn len(&self) -> usize {
        self.volumes.len()
    }

    /// Always false: a stack has at least one channel.
    pub fn is_empty(&self) -> bool {
        self.volumes.is_empty()
    }

    /// The channels' volumes, channel 0 first.
    pub fn volumes(&self) -> &[Volume] {
        &self.volumes
    }

    /// Channel 0 (what single-channel commands use).
    pub fn first(&self) -> &Volume {
        &self.volumes[0]
    }

    /// The volumes, channel 0 first.
    pub fn into_volumes(self) -> Vec<Volume> {
        self.volumes
    }

    /// Applies `f` to every channel (e.g. to set the world affine read from a header).
    pub fn try_for_each(&mut self, mut f: impl FnMut(&mut Volume) -> Result<()>) -> Result<()> {
        self.volumes.iter_mut().try_for_each(&mut f)
    }
}

/// Components per atlas texel for a stack of `n` channels: 1, 2 or 4 (three channels
/// are padded to four; 3-component formats are rarely sampleable).
pub fn atlas_components(n: usize) -> usize {
    match n {
        0 | 1 => 1,
        2 => 2,
        _ => 4,
    }
}

/// Writes the box `lo .. lo + size` of every channel as interleaved GPU texels
/// ([`atlas_components`] components, each as [`Volume::write_texels_clamped`] writes
/// it, a padding component 0) into `out`, which holds `size.x·size.y·size.z` texels.
/// The box may reach outside the grid by a ghost margin (indices are clamped).
pub fn write_texels(volumes: &[&Volume], lo: [i64; 3], size: [usize; 3], out: &mut [u8]) {
    if volumes.len() == 1 {
        return volumes[0].write_texels_clamped(lo, size, out);
    }
    let ts = volumes[0].voxel_type().texel_size();
    let comps = atlas_components(volumes.len());
    let texel = ts * comps;
    let row = [size[0], 1, 1];
    let mut one = vec![0u8; size[0] * ts];
    let mut o = 0;
    for k in 0..size[2] {
        for j in 0..size[1] {
            let dst = &mut out[o..o + size[0] * texel];
            dst.fill(0);
            for (c, v) in volumes.iter().enumerate() {
                v.write_texels_clamped([lo[0], lo[1] + j as i64, lo[2] + k as i64], row, &mut one);
                for (d, s) in dst.chunks_exact_mut(texel).zip(one.chunks_exact(ts)) {
                    d[c * ts..(c + 1) * ts].copy_from_slice(s);
                }
            }
            o += size[0] * texel;
        }
    }
}

/// Refuses a channel count outside 1 ..= [`MAX_CHANNELS`], naming `field`.
pub fn check_count(n: usize, field: &str) -> Result<()> {
    match count_problem(n) {
        Some(m) => Err(Error::invalid(field, m)),
        None => Ok(()),
    }
}

/// What is wrong with a channel count outside 1 ..= [`MAX_CHANNELS`] (readers put it
/// under their header field).
pub fn count_problem(n: usize) -> Option<String> {
    (!(1..=MAX_CHANNELS).contains(&n))
        .then(|| format!("{n} channels; at most {MAX_CHANNELS} are supported (and at least 1)"))
}

/// Single-hue colours of a channel (black → colour), napari's additive channel
/// colormaps.
pub const CHANNEL_COLOURS: &[(&str, [f32; 3])] = &[
    ("red", [1.0, 0.0, 0.0]),
    ("green", [0.0, 1.0, 0.0]),
    ("blue", [0.0, 0.0, 1.0]),
    ("cyan", [0.0, 1.0, 1.0]),
    ("magenta", [1.0, 0.0, 1.0]),
    ("yellow", [1.0, 1.0, 0.0]),
    ("gray", [1.0, 1.0, 1.0]),
    ("grey", [1.0, 1.0, 1.0]),
    ("white", [1.0, 1.0, 1.0]),
];

/// The colours channels get when none is given: napari's magenta/green for two
/// channels, cyan, yellow, magenta, red for more.
pub fn default_colour(channel: usize, count: usize) -> &'static str {
    if count <= 2 {
        ["magenta", "green"][channel.min(1)]
    } else {
        ["cyan", "yellow", "magenta", "red"][channel.min(3)]
    }
}

/// How one channel is drawn: a colour (a name of [`CHANNEL_COLOURS`] or a colormap
/// preset such as `viridis`) stretched over the window `lo..hi` in data units, with
/// opacity rising linearly from 0 at `lo` to `opacity` at `hi` (constant outside).
#[derive(Clone, Debug, PartialEq)]
pub struct ChannelStyle {
    pub colormap: String,
    pub lo: f32,
    pub hi: f32,
    pub opacity: f32,
}

impl ChannelStyle {
    /// The style a channel gets without one: [`default_colour`], the window from a
    /// quarter of the data range to its top, opacity 0.6 (the single-channel default
    /// ramp's shape).
    pub fn default_for(channel: usize, count: usize, range: (f32, f32)) -> Self {
        let (lo, hi) = range;
        ChannelStyle {
            colormap: default_colour(channel, count).to_string(),
            lo: lo + 0.25 * (hi - lo),
            hi,
            opacity: 0.6,
        }
    }

    /// Checks the window and opacity, and that the colour is known.
    pub fn validate(&self) -> Result<()> {
        if !(self.lo.is_finite() && self.hi.is_finite() && self.hi > self.lo) {
            return Err(Error::invalid(
                "channel window",
                format!("{}..{}: needs finite lo < hi", self.lo, self.hi),
            ));
        }
        if !(0.0..=1.0).contains(&self.opacity) {
            return Err(Error::invalid(
                "channel opacity",
                format!("{}; must lie in 0..=1", self.opacity),
            ));
        }
        colour_fn(&self.colormap).map(|_| ())
    }
}

type ColourFn = Box<dyn Fn(f64) -> [f32; 3]>;

fn colour_fn(name: &str) -> Result<ColourFn> {
    let lower = name.to_ascii_lowercase();
    if let Some((_, c)) = CHANNEL_COLOURS.iter().find(|(n, _)| *n == lower) {
        let c = *c;
        return Ok(Box::new(move |t| c.map(|x| x * t.clamp(0.0, 1.0) as f32)));
    }
    if let Some(g) = super::io::colormap::preset(name) {
        return Ok(Box::new(g));
    }
    let names: Vec<&str> = CHANNEL_COLOURS.iter().map(|(n, _)| *n).collect();
    Err(Error::invalid(
        "channel colormap",
        format!(
            "`{name}` is not a channel colour ({}) or a preset ({})",
            names.join(", "),
            super::io::colormap::PRESETS.join(", ")
        ),
    ))
}

/// The colormap of one channel with data `range`, as a table of `entries` over the
/// range: at value `v`, with `t = clamp((v − lo)/(hi − lo), 0, 1)`, colour `colour(t)`
/// and opacity `opacity·t` (per reference distance, as every colormap here).
pub fn channel_colormap(
    style: &ChannelStyle,
    range: (f32, f32),
    entries: usize,
) -> Result<TransferFunction> {
    style.validate()?;
    let colour = colour_fn(&style.colormap)?;
    let (lo, hi) = super::transfer::domain_of(range.0, range.1).unwrap_or(range);
    let n = entries.max(2);
    let table = (0..n)
        .map(|i| {
            let v = lo + (hi - lo) * (i as f32 / (n - 1) as f32);
            let t = ((v - style.lo) / (style.hi - style.lo)).clamp(0.0, 1.0);
            let [r, g, b] = colour(t as f64);
            [r, g, b, style.opacity * t]
        })
        .collect();
    Ok(TransferFunction::from_table(
        (lo, hi),
        table,
        Interpolation::Linear,
    ))
}

/// Bricks for a stack: relevance of each channel under its colormap (`tfs[c]`, on its
/// pyramid `pyramids[c]`), their union, then the usual clustering and packing
/// ([`bricking::prepare`]). One channel takes exactly the single-channel path.
pub fn prepare(
    channels: &Channels,
    pyramids: &[Pyramid],
    tfs: &[TransferFunction],
    opts: &BrickingOptions,
) -> Result<Prepared> {
    let n = channels.len();
    if pyramids.len() != n || tfs.len() != n {
        return Err(Error::invalid(
            "channels",
            format!(
                "{n} channels but {} pyramids and {} colormaps",
                pyramids.len(),
                tfs.len()
            ),
        ));
    }
    let first = channels.first();
    if n == 1 {
        return bricking::prepare(first, &pyramids[0], &tfs[0], opts);
    }
    let union = union_tags(channels, pyramids, tfs, opts.alpha_thres);
    let tag_pyramid = Pyramid::of_tags(&pyramids[0], &union)?;
    bricking::prepare_with(
        first,
        &tag_pyramid,
        &Relevance::marks(),
        opts,
        &mut super::amr::AmrCache::one_shot(),
    )
}

/// Per finest cell (x fastest): true when some channel's relevance test keeps it.
pub fn union_tags(
    channels: &Channels,
    pyramids: &[Pyramid],
    tfs: &[TransferFunction],
    alpha_thres: f32,
) -> Vec<bool> {
    let mut union: Vec<bool> = Vec::new();
    for ((v, p), tf) in channels.volumes().iter().zip(pyramids).zip(tfs) {
        let rel = Relevance::new(tf, p, v.spacing(), alpha_thres);
        let tags = rel.all(p, v, p.levels.len() - 1);
        if union.is_empty() {
            union = tags;
        } else {
            for (u, t) in union.iter_mut().zip(tags) {
                *u |= t;
            }
        }
    }
    union
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::pyramid::PyramidOptions;

    #[test]
    fn blocks_split_back_to_the_channels() {
        let dims = [2, 3, 2];
        let n = 12;
        let a: Vec<u16> = (0..n as u16).collect();
        let b: Vec<u16> = (0..n as u16).map(|x| 1000 + x).collect();
        // Interleaved, planar, and per xy page (6 samples).
        for block in [1, n, 6] {
            let mut data = Vec::new();
            for g in 0..n / block {
                data.extend_from_slice(&a[g * block..(g + 1) * block]);
                data.extend_from_slice(&b[g * block..(g + 1) * block]);
            }
            let ch = Channels::from_blocks(dims, [1.0; 3], VoxelData::U16(data), 2, block).unwrap();
            assert_eq!(ch.len(), 2);
            let got: Vec<Vec<f32>> = ch
                .volumes()
                .iter()
                .map(|v| (0..n).map(|i| v.value(i % 2, (i / 2) % 3, i / 6)).collect())
                .collect();
            assert_eq!(got[0], a.iter().map(|&x| x as f32).collect::<Vec<_>>());
            assert_eq!(got[1], b.iter().map(|&x| x as f32).collect::<Vec<_>>());
        }
        let e = Channels::from_blocks(dims, [1.0; 3], VoxelData::U8(vec![0; 60]), 5, 1)
            .unwrap_err()
            .to_string();
        assert!(e.contains("5 channels; at most 4"), "{e}");
    }

    #[test]
    fn mismatched_channels_are_refused() {
        let a = Volume::new([2, 2, 2], [1.0; 3], VoxelData::U8(vec![0; 8])).unwrap();
        let b = Volume::new([2, 2, 3], [1.0; 3], VoxelData::U8(vec![0; 12])).unwrap();
        let c = Volume::new([2, 2, 2], [1.0; 3], VoxelData::U16(vec![0; 8])).unwrap();
        let e = Channels::new(vec![a.clone(), b]).unwrap_err().to_string();
        assert!(e.contains("channel 1") && e.contains("dims"), "{e}");
        let e = Channels::new(vec![a.clone(), c]).unwrap_err().to_string();
        assert!(e.contains("voxel type"), "{e}");
        assert!(Channels::new(vec![]).is_err());
        assert!(Channels::new(vec![a.clone(); 5]).is_err());
        assert_eq!(Channels::new(vec![a; 4]).unwrap().len(), 4);
    }

    #[test]
    fn channel_colormap_follows_the_window() {
        let s = ChannelStyle {
            colormap: "magenta".into(),
            lo: 50.0,
            hi: 150.0,
            opacity: 0.5,
        };
        let tf = channel_colormap(&s, (0.0, 255.0), 256).unwrap();
        let at = |v: f32| tf.lookup(v);
        assert_eq!(at(40.0), [0.0, 0.0, 0.0, 0.0]);
        let m = at(100.0);
        assert!((m[0] - 0.5).abs() < 0.01 && m[1] == 0.0 && (m[3] - 0.25).abs() < 0.01);
        assert!((at(200.0)[3] - 0.5).abs() < 1e-6 && at(200.0)[2] == 1.0);
        for bad in [
            ChannelStyle {
                colormap: "mauve".into(),
                ..s.clone()
            },
            ChannelStyle {
                lo: 150.0,
                hi: 50.0,
                ..s.clone()
            },
            ChannelStyle {
                opacity: 1.5,
                ..s.clone()
            },
        ] {
            assert!(
                channel_colormap(&bad, (0.0, 255.0), 256).is_err(),
                "{bad:?}"
            );
        }
        let e = channel_colormap(
            &ChannelStyle {
                colormap: "mauve".into(),
                ..s
            },
            (0.0, 255.0),
            256,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("`mauve`") && e.contains("magenta"), "{e}");
    }

    /// Two channels in disjoint halves: the union's bricks cover every cell that
    /// either channel alone makes relevant, and one channel's bricks alone miss the
    /// other's cells.
    #[test]
    fn union_bricks_cover_both_channels() {
        let d = [24usize, 20, 18];
        let n = d[0] * d[1] * d[2];
        let mut a = vec![0u8; n];
        let mut b = vec![0u8; n];
        for k in 0..d[2] {
            for j in 0..d[1] {
                for i in 0..d[0] {
                    let idx = i + d[0] * (j + d[1] * k);
                    if (3..9).contains(&i) && (4..12).contains(&j) && (5..11).contains(&k) {
                        a[idx] = 200;
                    }
                    if (15..21).contains(&i) && (8..16).contains(&j) && (6..14).contains(&k) {
                        b[idx] = 220;
                    }
                }
            }
        }
        let vols = vec![
            Volume::new(d, [1.0; 3], VoxelData::U8(a)).unwrap(),
            Volume::new(d, [1.0; 3], VoxelData::U8(b)).unwrap(),
        ];
        let ch = Channels::new(vols).unwrap();
        let popts = PyramidOptions {
            min_extent: 2,
            ..Default::default()
        };
        let pyrs: Vec<Pyramid> = ch
            .volumes()
            .iter()
            .map(|v| Pyramid::build(v, popts, &|_, _| {}).unwrap())
            .collect();
        let tfs: Vec<TransferFunction> = (0..2)
            .map(|c| {
                channel_colormap(
                    &ChannelStyle::default_for(c, 2, (0.0, 255.0)),
                    (0.0, 255.0),
                    256,
                )
                .unwrap()
            })
            .collect();
        for method in [bricking::Method::Amr, bricking::Method::Octree] {
            let opts = BrickingOptions {
                method,
                ..Default::default()
            };
            let p = prepare(&ch, &pyrs, &tfs, &opts).unwrap();
            let union = union_tags(&ch, &pyrs, &tfs, opts.alpha_thres);
            let cd = ch.first().cell_dims();
            let mut covered = vec![0u32; union.len()];
            for br in &p.tree.bricks {
                for k in br.cells.lo[2]..br.cells.hi[2] {
                    for j in br.cells.lo[1]..br.cells.hi[1] {
                        for i in br.cells.lo[0]..br.cells.hi[0] {
                            covered[i as usize + cd[0] * (j as usize + cd[1] * k as usize)] += 1;
                        }
                    }
                }
            }
            let relevant = union.iter().filter(|&&t| t).count();
            assert!(relevant > 100, "vacuous: {relevant}");
            for (i, (&t, &c)) in union.iter().zip(&covered).enumerate() {
                assert!(
                    !t || c == 1,
                    "{method}: relevant cell {i} covered {c} times"
                );
                assert!(c <= 1, "{method}: cell {i} covered {c} times");
            }
            // Each channel alone: its relevant cells are a strict part of the union.
            for c in 0..2 {
                let one = union_tags(
                    &Channels::new(vec![ch.volumes()[c].clone()]).unwrap(),
                    &pyrs[c..c + 1],
                    &tfs[c..c + 1],
                    opts.alpha_thres,
                );
                let k = one.iter().filter(|&&t| t).count();
                assert!(k > 0 && k < relevant, "channel {c}: {k} of {relevant}");
            }
        }
    }
}
