//! Every numeric flag's range, parser and help text, in one place and shared by all
//! commands. A value outside its range is refused by clap with the range in the
//! message (exit 2); the range also shows as the flag's value name in `--help`
//! (`--step <0.01..=1e6>`). Ranges are what the machine can do: steps and slice
//! counts beyond them only repeat samples or run for hours, extents beyond them
//! overflow 32-bit arithmetic. Caps that depend on the data (slices per volume
//! diagonal, memory) are checked later in [`sparsevol::core::budget`].

use anyhow::Result;

use sparsevol::core::Volume;
use sparsevol::core::anatomy::Side;
use sparsevol::core::bricking::BrickingOptions;
use sparsevol::core::camera::{Orbit, ViewFrame};
use sparsevol::core::shade::Shading;

/// A closed or half-open range of a float flag.
pub struct FloatRange {
    pub lo: f64,
    pub hi: f64,
    /// True when `lo` itself is excluded.
    pub lo_open: bool,
    /// True when `hi` itself is excluded.
    pub hi_open: bool,
    /// The range as shown in `--help` and errors.
    pub text: &'static str,
}

impl FloatRange {
    fn check(&self, x: f64) -> bool {
        x.is_finite()
            && (if self.lo_open {
                x > self.lo
            } else {
                x >= self.lo
            })
            && (if self.hi_open {
                x < self.hi
            } else {
                x <= self.hi
            })
    }

    /// Parses a value and checks it.
    pub fn parse(&self, s: &str) -> std::result::Result<f64, String> {
        let x: f64 = s
            .trim()
            .parse()
            .map_err(|_| format!("`{s}` is not a number; expected {}", self.text))?;
        // Name the value as written (1e-30, not its 31-digit decimal expansion).
        self.validate(x)
            .map_err(|_| format!("{} is outside {}", s.trim(), self.text))
    }

    /// Checks a value (from a flag or a strategy spec).
    pub fn validate(&self, x: f64) -> std::result::Result<f64, String> {
        if self.check(x) {
            Ok(x)
        } else {
            Err(format!("{x} is outside {}", self.text))
        }
    }
}

/// An inclusive range of an integer flag.
pub struct IntRange {
    pub lo: u64,
    pub hi: u64,
    pub text: &'static str,
}

impl IntRange {
    /// Parses a value and checks it.
    pub fn parse(&self, s: &str) -> std::result::Result<u64, String> {
        let x: u64 = s
            .trim()
            .parse()
            .map_err(|_| format!("`{s}` is not a whole number; expected {}", self.text))?;
        self.validate(x)
    }

    /// Checks a value.
    pub fn validate(&self, x: u64) -> std::result::Result<u64, String> {
        if (self.lo..=self.hi).contains(&x) {
            Ok(x)
        } else {
            Err(format!("{x} is outside {}", self.text))
        }
    }
}

macro_rules! float_flag {
    ($(#[$m:meta])* $name:ident, $parser:ident, $ty:ty, $lo:expr, $hi:expr, $lo_open:expr, $hi_open:expr, $text:expr) => {
        $(#[$m])*
        pub const $name: FloatRange = FloatRange {
            lo: $lo,
            hi: $hi,
            lo_open: $lo_open,
            hi_open: $hi_open,
            text: $text,
        };
        /// Clap value parser of this flag.
        pub fn $parser(s: &str) -> std::result::Result<$ty, String> {
            $name.parse(s).map(|x| x as $ty)
        }
    };
}

macro_rules! int_flag {
    ($(#[$m:meta])* $name:ident, $parser:ident, $ty:ty, $lo:expr, $hi:expr, $text:expr) => {
        $(#[$m])*
        pub const $name: IntRange = IntRange {
            lo: $lo,
            hi: $hi,
            text: $text,
        };
        /// Clap value parser of this flag.
        pub fn $parser(s: &str) -> std::result::Result<$ty, String> {
            $name.parse(s).map(|x| x as $ty)
        }
    };
}

float_flag!(
    /// `--scale`: shrink factor of a built-in data set.
    SCALE, scale, f32, 0.0, 8.0, true, false, "(0, 8]"
);
float_flag!(
    /// `--alpha-thres`: opacity threshold of relevance.
    ALPHA_THRES, alpha_thres, f32, 0.0, 1.0, false, true, "[0, 1)"
);
float_flag!(
    /// `--efficiency`: AMR acceptance ratio.
    EFFICIENCY, efficiency, f32, 0.0, 1.0, true, false, "(0, 1]"
);
float_flag!(
    /// `--merge-ratio`: octree merge threshold.
    MERGE_RATIO, merge_ratio, f32, 0.0, 1.0, false, false, "[0, 1]"
);
float_flag!(
    /// `--slice-spacing`, in units of the smallest voxel spacing: below 1/16 voxel a
    /// slice adds no detail (the same cap as [`sparsevol::core::budget::SLICES_PER_VOXEL`]).
    SLICE_SPACING, slice_spacing, f32, 0.0625, 1e6, false, false, "0.0625..=1e6"
);
float_flag!(
    /// `--step`, `--initial-step`, `--reference-step`, in voxels.
    STEP, step, f32, 0.01, 1e6, false, false, "0.01..=1e6"
);
float_flag!(
    /// `--ctol`: relative error tolerance of adaptive integration.
    CTOL, ctol, f64, 0.0, 10.0, true, false, "(0, 10]"
);
float_flag!(
    /// `--early-termination`: transparency threshold.
    EARLY_TERMINATION, early_termination, f64, 0.0, 1.0, false, true, "[0, 1)"
);

int_flag!(
    /// `--slices`: at most this many at parse time; the volume caps it further
    /// ([`sparsevol::core::budget::slice_cap`]).
    SLICES, slices, u32, 1, 1 << 20, "1..=1048576"
);
int_flag!(
    /// `--frames`.
    FRAMES, frames, u32, 1, 100_000, "1..=100000"
);
int_flag!(
    /// `render --turntable`: frames around the volume.
    TURNTABLE, turntable, u32, 1, 3600, "1..=3600"
);
int_flag!(
    /// `--repeat`.
    REPEAT, repeat, u32, 1, 1000, "1..=1000"
);
int_flag!(
    /// `--min-extent`, in cells.
    MIN_EXTENT, min_extent, u32, 1, 4096, "1..=4096"
);
int_flag!(
    /// `--leaf-size`, in cells (a power of two).
    LEAF_SIZE, leaf_size, u32, 1, 1024, "1..=1024, a power of two"
);
int_flag!(
    /// `--max-extent`: atlas extent per axis. 2^16 is above every device's
    /// maxImageDimension3D and keeps the packer's doubling far from u32 overflow.
    MAX_EXTENT, max_extent, u32, 2, 1 << 16, "2..=65536"
);
int_flag!(
    /// `--budget-mib`: at most 16 TiB, so that the byte count cannot overflow.
    BUDGET_MIB, budget_mib, u64, 1, 1 << 24, "1..=16777216"
);
int_flag!(
    /// `--max-depth`: bisections per initial interval.
    MAX_DEPTH, max_depth, u8, 0, 24, "0..=24"
);
int_flag!(
    /// `--skip-block`, in cells.
    SKIP_BLOCK, skip_block, u32, 1, 1024, "1..=1024"
);

/// Largest image edge, in pixels.
pub const MAX_IMAGE_EDGE: u32 = 16384;
/// `--size` as shown in `--help`.
pub const SIZE_TEXT: &str = "WxH, 1..=16384 each";

/// Parses `WxH` with both in `1..=MAX_IMAGE_EDGE`.
pub fn parse_size(s: &str) -> std::result::Result<(u32, u32), String> {
    let bad = || format!("`{s}`: expected WxH with 1 <= W, H <= {MAX_IMAGE_EDGE}, e.g. 764x793");
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let (w, h): (u32, u32) = (
        w.trim().parse().map_err(|_| bad())?,
        h.trim().parse().map_err(|_| bad())?,
    );
    if !(1..=MAX_IMAGE_EDGE).contains(&w) || !(1..=MAX_IMAGE_EDGE).contains(&h) {
        return Err(bad());
    }
    Ok((w, h))
}

/// Clap value parser of `--size`: checks it, keeps the text.
pub fn size(s: &str) -> std::result::Result<String, String> {
    parse_size(s).map(|_| s.to_string())
}

/// `--camera` as shown in `--help`.
pub const CAMERA_TEXT: &str = "AZ,EL,DIST (DIST 0.01..=1e4)";

/// Clap value parser of `--camera`: checks it ([`Orbit::parse`]), keeps the text.
pub fn camera(s: &str) -> std::result::Result<String, String> {
    Orbit::parse(s)
        .map(|_| s.to_string())
        .map_err(|e| e.to_string())
}

/// The `--camera` text: the one given, or the default: 30,20,1.6, and 0,0,1.6 with
/// `--view` (straight from that side).
pub fn camera_or_default(camera: Option<&str>, view: bool) -> &str {
    camera.unwrap_or(if view { "0,0,1.6" } else { "30,20,1.6" })
}

/// `--view-up` as shown in `--help`.
pub const VIEW_UP_TEXT: &str = "X,Y,Z (world, non-zero)";

/// Parses `--view-up X,Y,Z`: three finite numbers, not all zero.
pub fn parse_view_up(s: &str) -> std::result::Result<glam::Vec3, String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|p| p.trim().parse::<f32>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| format!("`{s}`: expected three numbers X,Y,Z"))?;
    match v[..] {
        [x, y, z] => ViewFrame::from_up(glam::Vec3::new(x, y, z))
            .map(|f| f.up)
            .map_err(|_| format!("`{s}`: the view-up must be finite and non-zero")),
        _ => Err(format!("`{s}`: expected three numbers X,Y,Z")),
    }
}

/// Clap value parser of `--view-up`: checks it, keeps the text.
pub fn view_up(s: &str) -> std::result::Result<String, String> {
    parse_view_up(s).map(|_| s.to_string())
}

/// `--view` as shown in `--help`.
pub const VIEW_TEXT: &str = "anterior|posterior|left|right|superior|inferior";

/// Clap value parser of `--view`: checks the name, keeps the text.
pub fn view(s: &str) -> std::result::Result<String, String> {
    Side::parse_view(s)
        .map(|_| s.to_string())
        .map_err(|e| e.to_string())
}

/// The orbit frame of `--view` / `--view-up` for `volume` (`name` in errors): the
/// plain convention without either; `--view` needs the volume's named anatomical
/// space and is refused, naming what would give one, when it has none.
pub fn view_frame(
    view: Option<&str>,
    view_up: Option<&str>,
    volume: &Volume,
    name: &str,
) -> Result<ViewFrame> {
    if let Some(v) = view {
        let side = Side::parse_view(v)?;
        let Some(space) = volume.anatomical_space() else {
            anyhow::bail!(
                "--view {v}: {name} has no named anatomical space (NIfTI with an sform or \
                 qform, NRRD `space:`, MetaImage `AnatomicalOrientation` give one); orient \
                 the camera with --view-up X,Y,Z and --camera AZ,EL,DIST instead"
            );
        };
        return Ok(space.view(side));
    }
    match view_up {
        Some(u) => Ok(ViewFrame::from_up(
            parse_view_up(u).map_err(|e| anyhow::anyhow!("--view-up {e}"))?,
        )?),
        None => Ok(ViewFrame::default()),
    }
}

/// `--background` as shown in `--help`.
pub const RGB_TEXT: &str = "R,G,B in 0..=1";

/// Parses `R,G,B` with each in 0..=1.
pub fn parse_rgb(s: &str) -> std::result::Result<[f32; 3], String> {
    let bad = || format!("`{s}`: expected three numbers R,G,B in 0..=1");
    let v: Vec<f32> = s
        .split(',')
        .map(|p| p.trim().parse::<f32>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| bad())?;
    match v[..] {
        [r, g, b] if [r, g, b].iter().all(|c| (0.0..=1.0).contains(c)) => Ok([r, g, b]),
        _ => Err(bad()),
    }
}

/// Clap value parser of `--background`: checks it, keeps the text.
pub fn background(s: &str) -> std::result::Result<String, String> {
    parse_rgb(s).map(|_| s.to_string())
}

/// Checks bricking options from any source (flags, or a `bench --methods` spec)
/// against the same ranges as the flags.
pub fn validate_bricking(o: &BrickingOptions, what: &str) -> Result<()> {
    let f = |r: &FloatRange, x: f32, name: &str| {
        r.validate(x as f64)
            .map(|_| ())
            .map_err(|e| anyhow::anyhow!("{what}: {name} {e}"))
    };
    let i = |r: &IntRange, x: u64, name: &str| {
        r.validate(x)
            .map(|_| ())
            .map_err(|e| anyhow::anyhow!("{what}: {name} {e}"))
    };
    f(&ALPHA_THRES, o.alpha_thres, "alpha threshold")?;
    f(&EFFICIENCY, o.amr.efficiency, "AMR efficiency η")?;
    i(&MIN_EXTENT, o.amr.min_extent as u64, "AMR minimum extent m")?;
    i(&LEAF_SIZE, o.octree.leaf_size as u64, "octree leaf size")?;
    anyhow::ensure!(
        o.octree.leaf_size.is_power_of_two(),
        "{what}: octree leaf size {} is not a power of two",
        o.octree.leaf_size
    );
    f(&MERGE_RATIO, o.octree.merge_ratio, "octree merge ratio")?;
    i(&MAX_EXTENT, o.pack.max_extent as u64, "atlas max extent")?;
    if let Some(b) = o.pack.budget_bytes {
        i(&BUDGET_MIB, b.div_ceil(1 << 20), "atlas budget (MiB)")?;
    }
    Ok(())
}

float_flag!(
    /// `--ambient`, `--diffuse`, `--specular`: Blinn–Phong coefficients.
    LIGHT_COEFFICIENT, light_coefficient, f32, 0.0, 1.0, false, false, "0..=1"
);
float_flag!(
    /// `--shininess`: the specular exponent.
    SHININESS, shininess, f32, 1.0, 256.0, false, false, "1..=256"
);

/// `--shade` and its lighting coefficients, shared by `render` and `raycast`: a
/// headlight (the light at the eye) with Blinn–Phong on the gradient, for composite
/// blending ([`sparsevol::core::shade`]).
#[derive(clap::Args, Debug, Clone)]
pub struct ShadeArgs {
    /// Light the composite with a headlight: Blinn–Phong on the gradient (central
    /// differences); the atlas keeps one ghost voxel around each brick. Composite only.
    #[arg(long)]
    pub shade: bool,
    /// With --shade: ambient coefficient.
    #[arg(long, default_value_t = Shading::default().ambient, requires = "shade", value_parser = light_coefficient, value_name = LIGHT_COEFFICIENT.text)]
    pub ambient: f32,
    /// With --shade: diffuse coefficient.
    #[arg(long, default_value_t = Shading::default().diffuse, requires = "shade", value_parser = light_coefficient, value_name = LIGHT_COEFFICIENT.text)]
    pub diffuse: f32,
    /// With --shade: specular coefficient (white highlights).
    #[arg(long, default_value_t = Shading::default().specular, requires = "shade", value_parser = light_coefficient, value_name = LIGHT_COEFFICIENT.text)]
    pub specular: f32,
    /// With --shade: specular exponent.
    #[arg(long, default_value_t = Shading::default().shininess, requires = "shade", value_parser = shininess, value_name = SHININESS.text)]
    pub shininess: f32,
}

impl ShadeArgs {
    /// The shading asked for, or `None`; refused with a projection blend.
    pub fn shading(&self, blend: BlendArg) -> Result<Option<Shading>> {
        if !self.shade {
            return Ok(None);
        }
        anyhow::ensure!(
            blend == BlendArg::Composite,
            "--shade applies to --blend composite only: a MIP / minIP pixel shows one value, \
             not a lit surface"
        );
        let s = Shading {
            ambient: self.ambient,
            diffuse: self.diffuse,
            specular: self.specular,
            shininess: self.shininess,
        };
        s.validate()?;
        Ok(Some(s))
    }
}

/// `--blend` of `render` and `raycast`: how the samples along a ray become a pixel
/// (VTK's blend modes; SPEC §12).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum BlendArg {
    /// Emission–absorption, back to front (VTK: composite).
    #[default]
    Composite,
    /// Maximum intensity projection: the colormap of the largest value on the ray,
    /// no opacity correction (VTK: maximum intensity).
    Mip,
    /// Minimum intensity projection: the colormap of the smallest value on the ray
    /// (VTK: minimum intensity).
    Minip,
}

impl From<BlendArg> for sparsevol::core::Blend {
    fn from(b: BlendArg) -> Self {
        match b {
            BlendArg::Composite => sparsevol::core::Blend::Composite,
            BlendArg::Mip => sparsevol::core::Blend::Mip,
            BlendArg::Minip => sparsevol::core::Blend::Minip,
        }
    }
}

/// `--channel` as shown in `--help`.
pub const CHANNEL_TEXT: &str = "I:COLORMAP:LO:HI:OPACITY";

/// One `--channel I:COLORMAP:LO:HI:OPACITY`: channel `I` (0-based, 0..=3) drawn with
/// `COLORMAP` (a channel colour — red, green, blue, cyan, magenta, yellow, gray — as a
/// black-to-colour ramp, or a preset such as viridis) stretched over the window
/// `LO..HI` in data units, opacity rising linearly from 0 at `LO` to `OPACITY`
/// (0..=1, per voxel spacing) at `HI`.
#[derive(Clone, Debug, PartialEq)]
pub struct ChannelSpec {
    pub index: usize,
    pub style: sparsevol::core::channels::ChannelStyle,
}

/// Clap value parser of `--channel`: five `:`-separated fields, each checked.
pub fn channel(s: &str) -> std::result::Result<ChannelSpec, String> {
    use sparsevol::core::channels::{ChannelStyle, MAX_CHANNELS};
    let bad = |m: String| format!("`{s}`: {m}; expected {CHANNEL_TEXT}, e.g. 1:magenta:40:255:0.5");
    let parts: Vec<&str> = s.split(':').map(str::trim).collect();
    let [i, cmap, lo, hi, op] = parts[..] else {
        return Err(bad(format!("{} fields given, 5 needed", parts.len())));
    };
    let index: usize = i
        .parse()
        .ok()
        .filter(|&i| i < MAX_CHANNELS)
        .ok_or_else(|| {
            bad(format!(
                "channel index `{i}` is not one of 0..={}",
                MAX_CHANNELS - 1
            ))
        })?;
    let num = |name: &str, t: &str| {
        t.parse::<f32>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| bad(format!("{name} `{t}` is not a finite number")))
    };
    let style = ChannelStyle {
        colormap: cmap.to_string(),
        lo: num("LO", lo)?,
        hi: num("HI", hi)?,
        opacity: num("OPACITY", op)?,
    };
    if style.hi <= style.lo {
        return Err(bad(format!("HI {} is not above LO {}", style.hi, style.lo)));
    }
    if !(0.0..=1.0).contains(&style.opacity) {
        return Err(bad(format!("OPACITY {} is outside 0..=1", style.opacity)));
    }
    style.validate().map_err(|e| bad(e.to_string()))?;
    Ok(ChannelSpec { index, style })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn channel_specs_parse_or_say_which_field() {
        let c = channel("1:magenta:40:255:0.5").unwrap();
        assert_eq!(c.index, 1);
        assert_eq!(c.style.colormap, "magenta");
        assert_eq!(
            (c.style.lo, c.style.hi, c.style.opacity),
            (40.0, 255.0, 0.5)
        );
        assert!(channel("0:viridis:0:1:1").is_ok());
        for (spec, says) in [
            ("1:magenta:40:255", "4 fields given, 5 needed"),
            ("4:green:0:1:1", "channel index `4` is not one of 0..=3"),
            ("-1:green:0:1:1", "channel index `-1`"),
            ("0:mauve:0:1:1", "`mauve` is not a channel colour"),
            ("0:green:x:1:1", "LO `x` is not a finite number"),
            ("0:green:0:nan:1", "HI `nan` is not a finite number"),
            ("0:green:5:5:1", "HI 5 is not above LO 5"),
            ("0:green:0:1:1.5", "OPACITY 1.5 is outside 0..=1"),
        ] {
            let e = channel(spec).unwrap_err();
            assert!(e.contains(says) && e.contains(CHANNEL_TEXT), "{spec}: {e}");
        }
    }

    #[test]
    fn ranges_refuse_their_edges_and_non_numbers() {
        assert!(step("0.01").is_ok() && step("1e-30").is_err() && step("nan").is_err());
        assert!(step("inf").is_err() && step("-1").is_err());
        assert!(alpha_thres("0").is_ok() && alpha_thres("1").is_err());
        assert!(scale("0").is_err() && scale("1").is_ok());
        assert!(max_extent("65536").is_ok() && max_extent("2147483648").is_err());
        assert!(slices("4294967295").is_err() && slices("0").is_err());
        assert!(budget_mib("18446744073709551615").is_err());
        assert!(parse_size("16384x1").is_ok() && parse_size("16385x1").is_err());
        assert!(parse_size("0x5").is_err() && parse_size("5").is_err());
        assert!(camera("30,-20,1.6").is_ok() && camera("30,20,1e-8").is_err());
        assert!(parse_rgb("0,0.5,1").is_ok() && parse_rgb("0,2,0").is_err());
    }

    #[test]
    fn shading_flags_refuse_projections_and_ranges() {
        assert!(light_coefficient("1").is_ok() && light_coefficient("1.01").is_err());
        assert!(light_coefficient("-0.1").is_err() && light_coefficient("nan").is_err());
        assert!(shininess("1").is_ok() && shininess("0.5").is_err() && shininess("257").is_err());
        let d = Shading::default();
        let a = ShadeArgs {
            shade: true,
            ambient: d.ambient,
            diffuse: d.diffuse,
            specular: d.specular,
            shininess: d.shininess,
        };
        assert_eq!(a.shading(BlendArg::Composite).unwrap(), Some(d));
        let e = a.shading(BlendArg::Mip).unwrap_err().to_string();
        assert!(e.contains("--shade") && e.contains("composite"), "{e}");
        let off = ShadeArgs { shade: false, ..a };
        assert_eq!(off.shading(BlendArg::Minip).unwrap(), None);
    }

    #[test]
    fn strategy_specs_get_the_flag_ranges() {
        let mut o = BrickingOptions::default();
        assert!(validate_bricking(&o, "x").is_ok());
        o.amr.efficiency = 2.0;
        o.amr.min_extent = 0;
        let e = validate_bricking(&o, "strategy `amr:2:0`").unwrap_err();
        assert!(e.to_string().contains("η 2 is outside (0, 1]"), "{e}");
    }
}
