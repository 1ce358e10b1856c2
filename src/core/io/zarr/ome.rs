//! OME-NGFF `multiscales` metadata (versions 0.4 and 0.5, and the axis-name lists of
//! 0.3): the resolution levels, their axes, and each level's scale and translation,
//! parsed from the group attributes as plain JSON (no dependency on a metadata crate:
//! we read three fields).
//!
//! NGFF lists axes slowest first (`t c z y x`, C order); [`AxisMap`] maps them to our
//! x-fastest volume axes by name, wherever they stand.

use serde_json::Value;

/// One axis of a multiscale image, as the metadata names it.
#[derive(Clone, Debug, PartialEq)]
pub struct Axis {
    pub name: String,
    /// `space`, `time`, `channel` or a custom type; `None` when not given.
    pub kind: Option<String>,
    pub unit: Option<String>,
}

/// One resolution level: its array path (relative to the group) and the scale and
/// translation (per array axis, slowest first) from its array indices to world,
/// with the multiscale-wide transformations already applied.
#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    pub path: String,
    pub scale: Vec<f64>,
    pub translation: Vec<f64>,
}

/// The first `multiscales` entry of a group.
#[derive(Clone, Debug, PartialEq)]
pub struct Multiscale {
    /// The NGFF version the metadata declares (`"0.4"`, `"0.5"`, ...; empty when none).
    pub version: String,
    pub name: Option<String>,
    /// The axes, slowest first; `None` for metadata older than 0.3 that has none.
    pub axes: Option<Vec<Axis>>,
    /// The levels, finest first (as NGFF orders them).
    pub datasets: Vec<Dataset>,
    /// Remarks for the user (a second multiscale ignored, ...).
    pub notes: Vec<String>,
}

/// Why the metadata could not be used: the JSON field and what is wrong with it.
#[derive(Clone, Debug, PartialEq)]
pub struct MetaError {
    pub field: String,
    pub message: String,
}

fn err(field: impl Into<String>, message: impl Into<String>) -> MetaError {
    MetaError {
        field: field.into(),
        message: message.into(),
    }
}

/// The `multiscales` list of group attributes: under `ome` (NGFF 0.5, Zarr v3) or at
/// the top level (0.4 and earlier). `None` when the group has none.
pub fn find_multiscales(attrs: &Value) -> Option<&Value> {
    attrs
        .get("ome")
        .and_then(|o| o.get("multiscales"))
        .or_else(|| attrs.get("multiscales"))
}

/// The NGFF version of `attrs` (`ome.version` in 0.5, else the multiscale's
/// `version`).
fn version_of(attrs: &Value, ms: &Value) -> String {
    attrs
        .get("ome")
        .and_then(|o| o.get("version"))
        .or_else(|| ms.get("version"))
        .and_then(Value::as_str)
        .unwrap_or("")
        .to_string()
}

/// Parses the first multiscale of group attributes `attrs`.
pub fn parse(attrs: &Value) -> Result<Multiscale, MetaError> {
    let list = find_multiscales(attrs).ok_or_else(|| {
        err(
            "multiscales",
            "the group has no OME-NGFF `multiscales` attribute",
        )
    })?;
    let list = list
        .as_array()
        .ok_or_else(|| err("multiscales", "is not a list"))?;
    let ms = list
        .first()
        .ok_or_else(|| err("multiscales", "is an empty list"))?;
    let mut notes = Vec::new();
    if list.len() > 1 {
        notes.push(format!(
            "{} multiscale images in the group: using the first",
            list.len()
        ));
    }
    let version = version_of(attrs, ms);
    let axes = match ms.get("axes") {
        None => None,
        Some(a) => Some(parse_axes(a)?),
    };
    let datasets_v = ms
        .get("datasets")
        .and_then(Value::as_array)
        .ok_or_else(|| err("multiscales[0].datasets", "missing or not a list"))?;
    if datasets_v.is_empty() {
        return Err(err("multiscales[0].datasets", "is an empty list"));
    }
    let ndim = axes.as_ref().map(Vec::len);
    let global = match ms.get("coordinateTransformations") {
        None => Vec::new(),
        Some(t) => parse_transforms(t, "multiscales[0].coordinateTransformations", ndim)?,
    };
    let mut datasets = Vec::with_capacity(datasets_v.len());
    for (i, d) in datasets_v.iter().enumerate() {
        let field = format!("multiscales[0].datasets[{i}]");
        let path = d
            .get("path")
            .and_then(Value::as_str)
            .ok_or_else(|| err(format!("{field}.path"), "missing or not a string"))?;
        if path.is_empty() || path.split('/').any(|p| p == ".." || p == ".") {
            return Err(err(
                format!("{field}.path"),
                format!("`{path}` is not a relative array path"),
            ));
        }
        let own = match d.get("coordinateTransformations") {
            None => Vec::new(),
            Some(t) => parse_transforms(t, &format!("{field}.coordinateTransformations"), ndim)?,
        };
        let n = ndim
            .or_else(|| own.first().map(|t| t.values().len()))
            .unwrap_or(0);
        let (mut scale, mut translation) = (vec![1.0; n], vec![0.0; n]);
        for t in own.iter().chain(&global) {
            t.apply(&mut scale, &mut translation);
        }
        datasets.push(Dataset {
            path: path.trim_matches('/').to_string(),
            scale,
            translation,
        });
    }
    Ok(Multiscale {
        version,
        name: ms.get("name").and_then(Value::as_str).map(str::to_string),
        axes,
        datasets,
        notes,
    })
}

fn parse_axes(v: &Value) -> Result<Vec<Axis>, MetaError> {
    let list = v
        .as_array()
        .ok_or_else(|| err("multiscales[0].axes", "is not a list"))?;
    let mut axes = Vec::with_capacity(list.len());
    for (i, a) in list.iter().enumerate() {
        // 0.3: a list of names; 0.4+: objects with name, type, unit.
        let axis = match a {
            Value::String(s) => Axis {
                name: s.clone(),
                kind: None,
                unit: None,
            },
            Value::Object(o) => Axis {
                name: o
                    .get("name")
                    .and_then(Value::as_str)
                    .ok_or_else(|| {
                        err(
                            format!("multiscales[0].axes[{i}].name"),
                            "missing or not a string",
                        )
                    })?
                    .to_string(),
                kind: o.get("type").and_then(Value::as_str).map(str::to_string),
                unit: o.get("unit").and_then(Value::as_str).map(str::to_string),
            },
            _ => {
                return Err(err(
                    format!("multiscales[0].axes[{i}]"),
                    "is neither a name nor an axis object",
                ));
            }
        };
        if axes.iter().any(|b: &Axis| b.name == axis.name) {
            return Err(err(
                "multiscales[0].axes",
                format!("axis name `{}` appears twice", axis.name),
            ));
        }
        axes.push(axis);
    }
    Ok(axes)
}

/// One coordinate transformation.
#[derive(Clone, Debug, PartialEq)]
enum Transform {
    Scale(Vec<f64>),
    Translation(Vec<f64>),
    Identity,
}

impl Transform {
    fn values(&self) -> &[f64] {
        match self {
            Transform::Scale(v) | Transform::Translation(v) => v,
            Transform::Identity => &[],
        }
    }

    /// Applies this transformation after (scale, translation): x ↦ s·x + t.
    fn apply(&self, scale: &mut [f64], translation: &mut [f64]) {
        match self {
            Transform::Scale(s) => {
                for a in 0..scale.len().min(s.len()) {
                    scale[a] *= s[a];
                    translation[a] *= s[a];
                }
            }
            Transform::Translation(t) => {
                for a in 0..translation.len().min(t.len()) {
                    translation[a] += t[a];
                }
            }
            Transform::Identity => {}
        }
    }
}

fn parse_transforms(
    v: &Value,
    field: &str,
    ndim: Option<usize>,
) -> Result<Vec<Transform>, MetaError> {
    let list = v.as_array().ok_or_else(|| err(field, "is not a list"))?;
    let mut out = Vec::with_capacity(list.len());
    for (i, t) in list.iter().enumerate() {
        let f = format!("{field}[{i}]");
        let kind = t
            .get("type")
            .and_then(Value::as_str)
            .ok_or_else(|| err(format!("{f}.type"), "missing or not a string"))?;
        let values = |key: &str| -> Result<Vec<f64>, MetaError> {
            if t.get("path").is_some() && t.get(key).is_none() {
                return Err(err(
                    format!("{f}.path"),
                    format!(
                        "a {kind} stored in a separate array is not supported; give `{key}` \
                         as a list of numbers"
                    ),
                ));
            }
            let arr = t
                .get(key)
                .and_then(Value::as_array)
                .ok_or_else(|| err(format!("{f}.{key}"), "missing or not a list"))?;
            let vals: Option<Vec<f64>> = arr.iter().map(Value::as_f64).collect();
            let vals = vals.ok_or_else(|| err(format!("{f}.{key}"), "holds a non-number"))?;
            if let Some(n) = ndim
                && vals.len() != n
            {
                return Err(err(
                    format!("{f}.{key}"),
                    format!("{} values for {n} axes", vals.len()),
                ));
            }
            if vals.iter().any(|x| !x.is_finite()) {
                return Err(err(format!("{f}.{key}"), "holds a non-finite number"));
            }
            Ok(vals)
        };
        out.push(match kind {
            "scale" => {
                let s = values("scale")?;
                if s.iter().any(|&x| x <= 0.0) {
                    return Err(err(
                        format!("{f}.scale"),
                        format!("{s:?}: every scale must be positive"),
                    ));
                }
                Transform::Scale(s)
            }
            "translation" => Transform::Translation(values("translation")?),
            "identity" => Transform::Identity,
            other => {
                return Err(err(
                    format!("{f}.type"),
                    format!(
                        "coordinate transformation `{other}` is not supported (NGFF 0.4/0.5 \
                         define scale, translation and identity)"
                    ),
                ));
            }
        });
    }
    Ok(out)
}

/// What one array axis becomes in the volume.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// Volume axis 0 (x), 1 (y) or 2 (z).
    Space(usize),
    /// A non-spatial axis (time, channel, other): index 0 is read.
    Fixed,
}

/// The array axes (slowest first) mapped to volume axes.
#[derive(Clone, Debug, PartialEq)]
pub struct AxisMap {
    pub roles: Vec<Role>,
    /// For volume axis a (x, y, z): the array axis that feeds it.
    pub array_axis: [usize; 3],
}

/// Maps array axes to volume axes. Spatial axes are those of type `space`, or named
/// `x`, `y`, `z` when no type is given; named x/y/z they go to x/y/z wherever they
/// stand, otherwise the last (fastest) is x, then y, then z. Without axes metadata
/// the last three axes are z y x. `shape` (slowest first) is the array's, for the
/// notes about dropped axes.
pub fn map_axes(axes: Option<&[Axis]>, shape: &[u64]) -> Result<(AxisMap, Vec<String>), MetaError> {
    let mut notes = Vec::new();
    let n = shape.len();
    let names: Vec<Axis> = match axes {
        Some(a) => {
            if a.len() != n {
                return Err(err(
                    "multiscales[0].axes",
                    format!(
                        "{} axes for an array of {n} dimensions (shape {shape:?})",
                        a.len()
                    ),
                ));
            }
            a.to_vec()
        }
        None => {
            if n < 3 {
                return Err(err(
                    "shape",
                    format!("{n}-D array (shape {shape:?}); expected a 3-D volume"),
                ));
            }
            let default = ["t", "c", "z", "y", "x"];
            (0..n)
                .map(|d| Axis {
                    name: if n - d <= 5 {
                        default[5 - (n - d)].to_string()
                    } else {
                        format!("dim{d}")
                    },
                    kind: None,
                    unit: None,
                })
                .collect()
        }
    };
    let is_space = |a: &Axis| match a.kind.as_deref() {
        Some(k) => k == "space",
        None => matches!(a.name.as_str(), "x" | "y" | "z"),
    };
    let spatial: Vec<usize> = (0..n).filter(|&d| is_space(&names[d])).collect();
    if spatial.len() != 3 {
        let list: Vec<&str> = names.iter().map(|a| a.name.as_str()).collect();
        return Err(err(
            "multiscales[0].axes",
            format!(
                "{} spatial axes in {list:?}; expected 3 (z y x) for a volume",
                spatial.len()
            ),
        ));
    }
    let by_name = ["x", "y", "z"].map(|w| spatial.iter().copied().find(|&d| names[d].name == w));
    let array_axis: [usize; 3] = if by_name.iter().all(Option::is_some) {
        by_name.map(|d| d.unwrap_or_default())
    } else {
        [spatial[2], spatial[1], spatial[0]]
    };
    let mut roles = vec![Role::Fixed; n];
    for (a, &d) in array_axis.iter().enumerate() {
        roles[d] = Role::Space(a);
    }
    for d in 0..n {
        if roles[d] == Role::Fixed && shape[d] > 1 {
            let axis = &names[d];
            let what = match (axis.kind.as_deref(), axis.name.as_str()) {
                (Some("time"), _) | (None, "t") => "time point",
                (Some("channel"), _) | (None, "c") => "channel",
                _ => "index",
            };
            notes.push(format!(
                "axis `{}` has {} entries: loaded {what} 0 only",
                axis.name, shape[d]
            ));
        }
    }
    Ok((AxisMap { roles, array_axis }, notes))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn v05_scale_translation_and_global_transform_compose() {
        let attrs = json!({"ome": {"version": "0.5", "multiscales": [{
            "axes": [{"name": "z", "type": "space"}, {"name": "y", "type": "space"},
                     {"name": "x", "type": "space", "unit": "micrometer"}],
            "datasets": [
                {"path": "0", "coordinateTransformations": [
                    {"type": "scale", "scale": [2.0, 1.0, 0.5]},
                    {"type": "translation", "translation": [10.0, 20.0, 30.0]}]},
                {"path": "1", "coordinateTransformations": [
                    {"type": "scale", "scale": [4.0, 2.0, 1.0]}]}],
            "coordinateTransformations": [{"type": "scale", "scale": [3.0, 3.0, 3.0]}]
        }]}});
        let m = parse(&attrs).unwrap();
        assert_eq!(m.version, "0.5");
        assert_eq!(m.datasets.len(), 2);
        // (s·x + t)·3
        assert_eq!(m.datasets[0].scale, vec![6.0, 3.0, 1.5]);
        assert_eq!(m.datasets[0].translation, vec![30.0, 60.0, 90.0]);
        assert_eq!(m.datasets[1].scale, vec![12.0, 6.0, 3.0]);
        assert_eq!(m.datasets[1].translation, vec![0.0; 3]);
        assert_eq!(
            m.axes.as_ref().unwrap()[2].unit.as_deref(),
            Some("micrometer")
        );
    }

    #[test]
    fn v04_at_the_top_level_and_v03_axis_names() {
        let attrs = json!({"multiscales": [{"version": "0.4",
            "axes": [{"name": "c", "type": "channel"}, {"name": "z", "type": "space"},
                     {"name": "y", "type": "space"}, {"name": "x", "type": "space"}],
            "datasets": [{"path": "0", "coordinateTransformations": [
                {"type": "scale", "scale": [1.0, 5.0, 0.25, 0.25]}]}]}]});
        let m = parse(&attrs).unwrap();
        assert_eq!(m.version, "0.4");
        assert_eq!(m.datasets[0].scale, vec![1.0, 5.0, 0.25, 0.25]);
        let v03 = json!({"multiscales": [{"version": "0.3", "axes": ["z", "y", "x"],
            "datasets": [{"path": "0"}]}]});
        let m = parse(&v03).unwrap();
        assert_eq!(m.axes.unwrap().len(), 3);
        assert_eq!(m.datasets[0].scale, vec![1.0; 3]);
    }

    #[test]
    fn bad_metadata_names_the_field() {
        let cases = [
            (json!({}), "multiscales"),
            (json!({"multiscales": []}), "multiscales"),
            (
                json!({"multiscales": [{"axes": ["z", "y", "x"]}]}),
                "multiscales[0].datasets",
            ),
            (
                json!({"multiscales": [{"axes": ["z", "y", "x"], "datasets": [
                    {"path": "0", "coordinateTransformations": [
                        {"type": "scale", "scale": [1.0, 1.0]}]}]}]}),
                "multiscales[0].datasets[0].coordinateTransformations[0].scale",
            ),
            (
                json!({"multiscales": [{"axes": ["z", "y", "x"], "datasets": [
                    {"path": "0", "coordinateTransformations": [
                        {"type": "affine", "affine": []}]}]}]}),
                "multiscales[0].datasets[0].coordinateTransformations[0].type",
            ),
            (
                json!({"multiscales": [{"axes": ["z", "y", "x"], "datasets": [
                    {"path": "0", "coordinateTransformations": [
                        {"type": "scale", "scale": [1.0, -1.0, 1.0]}]}]}]}),
                "multiscales[0].datasets[0].coordinateTransformations[0].scale",
            ),
            (
                json!({"multiscales": [{"axes": ["z", "y", "x"], "datasets": [
                    {"path": "../etc"}]}]}),
                "multiscales[0].datasets[0].path",
            ),
            (
                json!({"multiscales": [{"axes": ["z", "z", "x"], "datasets": [
                    {"path": "0"}]}]}),
                "multiscales[0].axes",
            ),
        ];
        for (attrs, field) in cases {
            let e = parse(&attrs).unwrap_err();
            assert_eq!(e.field, field, "{attrs}: {e:?}");
        }
    }

    fn axes(names: &[(&str, &str)]) -> Vec<Axis> {
        names
            .iter()
            .map(|(n, k)| Axis {
                name: n.to_string(),
                kind: Some(k.to_string()),
                unit: None,
            })
            .collect()
    }

    #[test]
    fn axes_map_by_name_in_any_order() {
        let a = axes(&[
            ("x", "space"),
            ("t", "time"),
            ("z", "space"),
            ("c", "channel"),
            ("y", "space"),
        ]);
        let (m, notes) = map_axes(Some(&a), &[8, 3, 6, 2, 7]).unwrap();
        assert_eq!(m.array_axis, [0, 4, 2]);
        assert_eq!(
            m.roles,
            vec![
                Role::Space(0),
                Role::Fixed,
                Role::Space(2),
                Role::Fixed,
                Role::Space(1)
            ]
        );
        assert_eq!(notes.len(), 2, "{notes:?}");
        assert!(notes[0].contains("time point 0"), "{notes:?}");
        assert!(notes[1].contains("channel 0"), "{notes:?}");
    }

    #[test]
    fn unnamed_spatial_axes_are_zyx_in_order_and_bad_counts_fail() {
        let a = axes(&[("a", "space"), ("b", "space"), ("c2", "space")]);
        let (m, _) = map_axes(Some(&a), &[4, 5, 6]).unwrap();
        assert_eq!(m.array_axis, [2, 1, 0]);
        let (m, notes) = map_axes(None, &[1, 2, 4, 5, 6]).unwrap();
        assert_eq!(m.array_axis, [4, 3, 2]);
        assert!(notes.iter().any(|n| n.contains("channel")), "{notes:?}");
        let two = axes(&[("y", "space"), ("x", "space")]);
        assert_eq!(
            map_axes(Some(&two), &[4, 5]).unwrap_err().field,
            "multiscales[0].axes"
        );
        assert_eq!(
            map_axes(Some(&a), &[4, 5]).unwrap_err().field,
            "multiscales[0].axes"
        );
        assert_eq!(map_axes(None, &[4, 5]).unwrap_err().field, "shape");
    }
}
