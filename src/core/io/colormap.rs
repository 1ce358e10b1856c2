//! Colormaps from what users have: CSV control points (`value,r,g,b,a`, data units),
//! ParaView colormap JSON (`RGBPoints`, opacity `Points`), MRIcron/ImageJ `.lut`
//! files (768 bytes planar R, G, B; the 800-byte NIH variant; or text rows of
//! `index r g b`), and named presets (viridis, magma, … via `colorous`).
//!
//! Presets, LUTs and ParaView maps are stretched over the volume's data range (what
//! ParaView does when it applies a preset). Their opacity comes from an
//! [`OpacityRamp`] in data units (`--opacity lo:hi[:max]`), by default
//! [`OpacityRamp::default_for`]; a ParaView file's own `Points` are used when no ramp
//! is given. With a CSV file the ramp, if given, replaces the points' alpha.

use std::path::Path;

use serde_json::Value;

use crate::core::error::{Error, Result};
use crate::core::transfer::{Interpolation, TransferFunction};

/// A linear opacity ramp in data units: 0 at or below `lo`, `max` at or above `hi`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OpacityRamp {
    pub lo: f32,
    pub hi: f32,
    pub max: f32,
}

impl OpacityRamp {
    /// Parses `lo:hi` or `lo:hi:max` (max defaults to 1).
    pub fn parse(s: &str) -> Result<Self> {
        let bad =
            |m: &str| Error::invalid("--opacity", format!("`{s}`: {m}; expected lo:hi[:max]"));
        let parts: Vec<&str> = s.split(':').map(str::trim).collect();
        if !(2..=3).contains(&parts.len()) {
            return Err(bad("need two or three numbers"));
        }
        let mut nums = Vec::new();
        for p in &parts {
            nums.push(
                p.parse::<f32>()
                    .ok()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| bad(&format!("`{p}` is not a finite number")))?,
            );
        }
        let r = OpacityRamp {
            lo: nums[0],
            hi: nums[1],
            max: nums.get(2).copied().unwrap_or(1.0),
        };
        if r.hi < r.lo {
            return Err(bad("hi is below lo"));
        }
        if !(0.0..=1.0).contains(&r.max) {
            return Err(bad("max must lie in 0..1"));
        }
        Ok(r)
    }

    /// The default ramp for a data range: transparent up to a quarter of the range,
    /// rising to 0.6 at the top (the same shape as the built-in grey ramp).
    pub fn default_for(range: (f32, f32)) -> Self {
        let (lo, hi) = range;
        OpacityRamp {
            lo: lo + 0.25 * (hi - lo),
            hi,
            max: 0.6,
        }
    }

    /// Opacity at `v`.
    pub fn alpha(&self, v: f32) -> f32 {
        if v <= self.lo {
            0.0
        } else if v >= self.hi || self.hi <= self.lo {
            self.max
        } else {
            self.max * (v - self.lo) / (self.hi - self.lo)
        }
    }
}

type Gradient = fn(f64) -> [f32; 3];

fn from_colorous(g: colorous::Gradient, t: f64) -> [f32; 3] {
    let c = g.eval_continuous(t.clamp(0.0, 1.0));
    [c.r, c.g, c.b].map(|x| x as f32 / 255.0)
}

macro_rules! presets {
    ($($name:literal => $g:ident),* $(,)?) => {
        /// Names accepted by [`preset`].
        pub const PRESETS: &[&str] = &["grays", $($name),*];

        /// A named colour gradient over t in 0..1 ("grays" / "greys" / "gray" is a
        /// linear black-to-white ramp).
        pub fn preset(name: &str) -> Option<Gradient> {
            match name.to_ascii_lowercase().as_str() {
                "grays" | "greys" | "gray" | "grey" => Some(|t| [t.clamp(0.0, 1.0) as f32; 3]),
                $($name => Some(|t| from_colorous(colorous::$g, t)),)*
                _ => None,
            }
        }
    };
}

presets! {
    "viridis" => VIRIDIS,
    "magma" => MAGMA,
    "inferno" => INFERNO,
    "plasma" => PLASMA,
    "cividis" => CIVIDIS,
    "turbo" => TURBO,
    "cubehelix" => CUBEHELIX,
    "warm" => WARM,
    "cool" => COOL,
    "spectral" => SPECTRAL,
    "rainbow" => RAINBOW,
    "blues" => BLUES,
    "greens" => GREENS,
    "reds" => REDS,
    "oranges" => ORANGES,
    "purples" => PURPLES,
}

/// A colormap as a ParaView JSON file states it, positions in the file's units.
#[derive(Clone, Debug, PartialEq)]
pub struct ParaViewMap {
    pub name: Option<String>,
    /// `(x, [r, g, b])` from `RGBPoints`, sorted by x.
    pub rgb: Vec<(f64, [f32; 3])>,
    /// `(x, alpha)` from `Points` (midpoint and sharpness ignored), sorted by x.
    pub opacity: Option<Vec<(f64, f32)>>,
    pub color_space: Option<String>,
}

/// Parses a ParaView colormap JSON: a list of presets (the first is used) or one
/// preset object.
pub fn parse_paraview_json(text: &str, source: &str) -> Result<ParaViewMap> {
    let v: Value = serde_json::from_str(text).map_err(|e| {
        Error::format(
            source,
            "json",
            format!("{e}; expected ParaView colormap JSON"),
        )
    })?;
    let obj = match &v {
        Value::Array(a) => a.first().ok_or_else(|| {
            Error::format(
                source,
                "json",
                "an empty list; expected at least one colormap object",
            )
        })?,
        o => o,
    };
    let obj = obj
        .as_object()
        .ok_or_else(|| Error::format(source, "json", "expected an object with RGBPoints"))?;
    let nums = |key: &str, group: usize| -> Result<Option<Vec<f64>>> {
        let Some(arr) = obj.get(key) else {
            return Ok(None);
        };
        let arr = arr
            .as_array()
            .ok_or_else(|| Error::format(source, key, "expected a list of numbers"))?;
        let mut out = Vec::with_capacity(arr.len());
        for x in arr {
            out.push(x.as_f64().filter(|x| x.is_finite()).ok_or_else(|| {
                Error::format(source, key, format!("`{x}` is not a finite number"))
            })?);
        }
        if out.len() % group != 0 {
            return Err(Error::format(
                source,
                key,
                format!("{} numbers; expected groups of {group}", out.len()),
            ));
        }
        Ok(Some(out))
    };
    let rgb = nums("RGBPoints", 4)?
        .ok_or_else(|| Error::format(source, "RGBPoints", "missing; expected [x, r, g, b, ...]"))?;
    if rgb.is_empty() {
        return Err(Error::format(
            source,
            "RGBPoints",
            "the colormap has no points",
        ));
    }
    let mut rgb: Vec<(f64, [f32; 3])> = rgb
        .chunks_exact(4)
        .map(|c| (c[0], [c[1] as f32, c[2] as f32, c[3] as f32]))
        .collect();
    if rgb
        .iter()
        .any(|(_, c)| c.iter().any(|x| !(0.0..=1.0).contains(x)))
    {
        return Err(Error::format(
            source,
            "RGBPoints",
            "r, g, b must lie in 0..1",
        ));
    }
    rgb.sort_by(|a, b| a.0.total_cmp(&b.0));
    let opacity = match nums("Points", 4)? {
        Some(p) if !p.is_empty() => {
            let mut o: Vec<(f64, f32)> = p.chunks_exact(4).map(|c| (c[0], c[1] as f32)).collect();
            if o.iter().any(|(_, a)| !(0.0..=1.0).contains(a)) {
                return Err(Error::format(source, "Points", "opacity must lie in 0..1"));
            }
            o.sort_by(|a, b| a.0.total_cmp(&b.0));
            Some(o)
        }
        _ => None,
    };
    Ok(ParaViewMap {
        name: obj.get("Name").and_then(|n| n.as_str()).map(String::from),
        rgb,
        opacity,
        color_space: obj
            .get("ColorSpace")
            .and_then(|n| n.as_str())
            .map(String::from),
    })
}

/// Parses an MRIcron/ImageJ LUT: 768 bytes (256 R, then 256 G, then 256 B), the
/// 800-byte NIH Image form (32-byte `ICOL` header), or text rows whose last three
/// numbers are r, g, b in 0..255.
pub fn parse_lut(bytes: &[u8], source: &str) -> Result<Vec<[f32; 3]>> {
    let planar = match bytes.len() {
        768 => Some(bytes),
        800 if bytes.starts_with(b"ICOL") => Some(&bytes[32..]),
        _ => None,
    };
    if let Some(p) = planar {
        return Ok((0..256)
            .map(|i| [p[i], p[256 + i], p[512 + i]].map(|x| x as f32 / 255.0))
            .collect());
    }
    if bytes.is_empty() {
        return Err(Error::format(
            source,
            "lut",
            "the file is empty; expected 768 bytes (R, G, B planes) or text rows",
        ));
    }
    let text = std::str::from_utf8(bytes).map_err(|_| {
        Error::format(
            source,
            "lut",
            format!(
                "{} bytes of binary data; expected 768 bytes (256 R, 256 G, 256 B) or a text LUT",
                bytes.len()
            ),
        )
    })?;
    let mut rows = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let nums: Vec<f32> = line
            .split([' ', '\t', ','])
            .filter_map(|t| t.trim().parse::<f32>().ok())
            .collect();
        if nums.len() < 3 {
            continue;
        }
        let c = [
            nums[nums.len() - 3],
            nums[nums.len() - 2],
            nums[nums.len() - 1],
        ];
        if c.iter().any(|x| !(0.0..=255.0).contains(x)) {
            return Err(Error::format(
                source,
                format!("line {}", n + 1),
                "r, g, b must lie in 0..255",
            ));
        }
        rows.push(c.map(|x| x / 255.0));
    }
    if rows.is_empty() {
        return Err(Error::format(
            source,
            "lut",
            format!(
                "the colormap has no points: {} bytes with no rows of r g b; expected 768 bytes \
                 (256 R, 256 G, 256 B) or text rows `index r g b`",
                bytes.len()
            ),
        ));
    }
    Ok(rows)
}

/// Linear interpolation in `colors` (evenly spaced over t in 0..1).
fn sample_colors(colors: &[[f32; 3]], t: f64) -> [f32; 3] {
    if colors.len() == 1 {
        return colors[0];
    }
    let x = t.clamp(0.0, 1.0) * (colors.len() - 1) as f64;
    let i = (x.floor() as usize).min(colors.len() - 2);
    let f = (x - i as f64) as f32;
    [0, 1, 2].map(|c| colors[i][c] + f * (colors[i + 1][c] - colors[i][c]))
}

/// Piecewise-linear interpolation over sorted `(x, value)` points, clamped.
fn sample_points<const N: usize>(pts: &[(f64, [f32; N])], x: f64) -> [f32; N] {
    if x <= pts[0].0 {
        return pts[0].1;
    }
    for w in pts.windows(2) {
        let (a, b) = (w[0], w[1]);
        if x <= b.0 {
            let f = if b.0 > a.0 {
                ((x - a.0) / (b.0 - a.0)) as f32
            } else {
                1.0
            };
            return std::array::from_fn(|c| a.1[c] + f * (b.1[c] - a.1[c]));
        }
    }
    pts[pts.len() - 1].1
}

/// The table domain over a volume's range (whose span is finite: `Volume` refuses
/// others); a constant volume gets the next representable value as its top.
fn domain_of(range: (f32, f32)) -> (f32, f32) {
    crate::core::transfer::domain_of(range.0, range.1).unwrap_or(range)
}

/// A table over the volume's `range` from a colour function of t in 0..1 and an
/// opacity ramp in data units.
pub fn build_table(
    range: (f32, f32),
    entries: usize,
    color: impl Fn(f64) -> [f32; 3],
    alpha: impl Fn(f32) -> f32,
) -> TransferFunction {
    let (lo, hi) = domain_of(range);
    let n = entries.max(2);
    let table = (0..n)
        .map(|i| {
            let t = i as f64 / (n - 1) as f64;
            let v = lo + (hi - lo) * t as f32;
            let [r, g, b] = color(t);
            [r, g, b, alpha(v)]
        })
        .collect();
    TransferFunction::from_table((lo, hi), table, Interpolation::Linear)
}

fn is_file_like(spec: &str) -> bool {
    spec.contains('/') || spec.contains('\\') || spec.contains('.')
}

/// Resolves `--tf SPEC`: a file (`.csv`, `.json`, `.lut`, or text/binary LUT by
/// content) or a preset name, for a volume with data `range`, as a table of `entries`.
/// Returns notes on what was assumed (rescaling, defaults).
pub fn load_colormap(
    spec: &str,
    range: (f32, f32),
    entries: usize,
    opacity: Option<OpacityRamp>,
) -> Result<(TransferFunction, Vec<String>)> {
    let mut notes = Vec::new();
    let path = Path::new(spec);
    let ramp = |notes: &mut Vec<String>| {
        opacity.unwrap_or_else(|| {
            let r = OpacityRamp::default_for(domain_of(range));
            notes.push(format!(
                "opacity: default ramp {}:{}:{} (give --opacity lo:hi[:max] to change it)",
                r.lo, r.hi, r.max
            ));
            r
        })
    };
    if !path.is_file() {
        if let Some(g) = preset(spec) {
            let r = ramp(&mut notes);
            return Ok((build_table(range, entries, g, |v| r.alpha(v)), notes));
        }
        if is_file_like(spec) {
            // Let the open fail with the OS's reason and the file name.
            std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
        }
        return Err(Error::invalid(
            "--tf",
            format!(
                "`{spec}` is neither a file nor a preset; presets: {}",
                PRESETS.join(", ")
            ),
        ));
    }
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    if bytes.is_empty() {
        return Err(Error::format(
            path,
            "colormap",
            "the file is empty; the colormap has no points",
        ));
    }
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    match ext.as_str() {
        "json" => {
            let text = String::from_utf8_lossy(&bytes);
            let map = parse_paraview_json(&text, spec)?;
            if let Some(cs) = &map.color_space
                && !cs.eq_ignore_ascii_case("RGB")
            {
                notes.push(format!("ColorSpace {cs}: colours interpolated in RGB"));
            }
            let (x0, x1) = (map.rgb[0].0, map.rgb[map.rgb.len() - 1].0);
            notes.push(format!(
                "ParaView map{} RGBPoints {x0}..{x1} stretched over the data range",
                map.name
                    .as_deref()
                    .map(|n| format!(" `{n}`"))
                    .unwrap_or_default()
            ));
            let color = |t: f64| sample_points(&map.rgb, x0 + t * (x1 - x0));
            let tf = match (&opacity, &map.opacity) {
                (None, Some(pts)) => {
                    let (o0, o1) = (pts[0].0, pts[pts.len() - 1].0);
                    let pts: Vec<(f64, [f32; 1])> = pts.iter().map(|&(x, a)| (x, [a])).collect();
                    let (lo, hi) = domain_of(range);
                    build_table(range, entries, color, |v| {
                        let t = ((v - lo) / (hi - lo)) as f64;
                        sample_points(&pts, o0 + t * (o1 - o0))[0]
                    })
                }
                _ => {
                    let r = ramp(&mut notes);
                    build_table(range, entries, color, |v| r.alpha(v))
                }
            };
            Ok((tf, notes))
        }
        "lut" => {
            let colors = parse_lut(&bytes, spec)?;
            let r = ramp(&mut notes);
            Ok((
                build_table(
                    range,
                    entries,
                    |t| sample_colors(&colors, t),
                    |v| r.alpha(v),
                ),
                notes,
            ))
        }
        _ => {
            let text = String::from_utf8_lossy(&bytes);
            let points = TransferFunction::parse_csv(&text, spec)?;
            let tf = TransferFunction::from_points(&points, entries)
                .map_err(|e| Error::format(path, "control points", e.to_string()))?;
            match opacity {
                None => Ok((tf, notes)),
                Some(r) => {
                    notes.push("--opacity replaces the CSV points' alpha".into());
                    let (lo, hi) = tf.domain();
                    let n = tf.table().len();
                    let table = tf
                        .table()
                        .iter()
                        .enumerate()
                        .map(|(i, c)| {
                            let v = lo + (hi - lo) * i as f32 / (n - 1) as f32;
                            [c[0], c[1], c[2], r.alpha(v)]
                        })
                        .collect();
                    Ok((
                        TransferFunction::from_table((lo, hi), table, tf.interpolation()),
                        notes,
                    ))
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramp_parse_and_eval() {
        let r = OpacityRamp::parse("10:20:0.5").unwrap();
        assert_eq!(r.alpha(5.0), 0.0);
        assert_eq!(r.alpha(15.0), 0.25);
        assert_eq!(r.alpha(30.0), 0.5);
        assert_eq!(OpacityRamp::parse("1:2").unwrap().max, 1.0);
        for bad in ["1", "a:2", "2:1", "0:1:2", "1:2:3:4"] {
            let e = OpacityRamp::parse(bad).unwrap_err().to_string();
            assert!(e.contains("--opacity") && e.contains("lo:hi[:max]"), "{e}");
        }
    }

    #[test]
    fn presets_span_the_range() {
        let (tf, _) = load_colormap(
            "viridis",
            (100.0, 200.0),
            256,
            Some(OpacityRamp::parse("150:200").unwrap()),
        )
        .unwrap();
        assert_eq!(tf.domain(), (100.0, 200.0));
        let first = tf.table()[0];
        // viridis starts dark purple (68, 1, 84).
        assert!(
            (first[0] - 68.0 / 255.0).abs() < 0.01 && (first[2] - 84.0 / 255.0).abs() < 0.01,
            "{first:?}"
        );
        assert_eq!(first[3], 0.0);
        assert_eq!(tf.table()[255][3], 1.0);
        let (g, _) = load_colormap("GRAYS", (0.0, 1.0), 3, None).unwrap();
        assert_eq!(g.table()[1][0], 0.5);
        let e = load_colormap("nosuchmap", (0.0, 1.0), 16, None)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("neither a file nor a preset") && e.contains("viridis"),
            "{e}"
        );
    }

    #[test]
    fn paraview_json() {
        let text = r#"[{"Name":"t","ColorSpace":"RGB","RGBPoints":[0,0,0,0, 1,1,0.5,0],
                       "Points":[0,0,0.5,0, 1,1,0.5,0]}]"#;
        let m = parse_paraview_json(text, "t.json").unwrap();
        assert_eq!(m.rgb.len(), 2);
        assert_eq!(m.opacity.as_ref().unwrap()[1], (1.0, 1.0));
        for (bad, field, msg) in [
            (r#"{"RGBPoints":[]}"#, "RGBPoints", "no points"),
            (r#"{"Name":"x"}"#, "RGBPoints", "missing"),
            (r#"{"RGBPoints":[0,1,1]}"#, "RGBPoints", "groups of 4"),
            (r#"[]"#, "json", "empty list"),
            (r#"{"#, "json", "ParaView"),
        ] {
            let e = parse_paraview_json(bad, "t.json").unwrap_err().to_string();
            assert!(
                e.contains(&format!("t.json: {field}: ")) && e.contains(msg),
                "{e}"
            );
        }
    }

    #[test]
    fn luts() {
        let mut b = vec![0u8; 768];
        b[255] = 255; // R of the last entry
        b[512] = 255; // B of the first entry
        let c = parse_lut(&b, "x.lut").unwrap();
        assert_eq!(c[0], [0.0, 0.0, 1.0]);
        assert_eq!(c[255], [1.0, 0.0, 0.0]);
        let t = parse_lut(b"* header\nS\t0\t0\t0\t255\nS\t1\t255\t0\t0\n", "t.lut").unwrap();
        assert_eq!(t, vec![[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]);
        let e = parse_lut(b"no numbers here\n", "t.lut")
            .unwrap_err()
            .to_string();
        assert!(e.contains("no points"), "{e}");
        let e = parse_lut(&[0xff; 700], "t.lut").unwrap_err().to_string();
        assert!(e.contains("768 bytes"), "{e}");
    }
}
