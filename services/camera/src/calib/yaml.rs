//! Reading and writing the YAML of calibration files: tags, keys under their aliases, numbers,
//! matrices and vectors, each checked with an error that names its key; numbers and strings
//! written so that they read back the same.

use saphyr::{Scalar, Yaml};

use super::*;

/// A node without its tag (`!opencv-matrix`; `!!opencv-matrix` has none left after loading).
pub(super) fn untag<'a, 'i>(node: &'a Yaml<'i>) -> &'a Yaml<'i> {
    match node {
        Yaml::Tagged(_, inner) => untag(inner),
        other => other,
    }
}

/// The first of `names` the mapping has, with its value.
pub(super) fn find<'a, 'i>(
    root: &'a Yaml<'i>,
    names: &[&'static str],
) -> Option<(&'static str, &'a Yaml<'i>)> {
    names
        .iter()
        .find_map(|&name| root.as_mapping_get(name).map(|node| (name, untag(node))))
}

/// A value as the user wrote it, for messages.
pub(super) fn shown(node: &Yaml) -> String {
    match untag(node) {
        Yaml::Value(Scalar::String(s)) => format!("{s:?}"),
        Yaml::Value(Scalar::Integer(i)) => i.to_string(),
        Yaml::Value(Scalar::FloatingPoint(f)) => f.to_string(),
        Yaml::Value(Scalar::Boolean(b)) => b.to_string(),
        Yaml::Value(Scalar::Null) => "empty".into(),
        Yaml::Sequence(_) => "a list".into(),
        Yaml::Mapping(_) => "a mapping".into(),
        _ => "not a value".into(),
    }
}

pub(super) fn scalar_string<'a>(node: &'a Yaml) -> Option<&'a str> {
    untag(node).as_str()
}

/// An optional name: a string, or a number written bare (`camera_name: 42`), as text.
pub(super) fn optional_string(root: &Yaml, key: &str) -> Result<Option<String>, CalibError> {
    let Some(node) = root.as_mapping_get(key).map(untag) else {
        return Ok(None);
    };
    match node {
        Yaml::Value(Scalar::String(s)) => Ok(Some(s.to_string())),
        Yaml::Value(Scalar::Integer(i)) => Ok(Some(i.to_string())),
        Yaml::Value(Scalar::FloatingPoint(f)) => Ok(Some(f.to_string())),
        other => Err(invalid(key, format!("{} is not a name", shown(other)))),
    }
}

/// A number: an integer or a float (`.nan` and `.inf` included; they are refused later, by
/// key).
pub(super) fn number(node: &Yaml) -> Option<f64> {
    match untag(node) {
        Yaml::Value(Scalar::Integer(i)) => Some(*i as f64),
        Yaml::Value(Scalar::FloatingPoint(f)) => Some(f.into_inner()),
        _ => None,
    }
}

/// A whole number of at least 0 (a matrix's `rows`, `cols`).
pub(super) fn count(node: &Yaml) -> Option<u64> {
    match untag(node) {
        Yaml::Value(Scalar::Integer(i)) => u64::try_from(*i).ok(),
        _ => None,
    }
}

/// `image_width` or `image_height`: a whole number of pixels, 1 to [`MAX_SIDE`].
pub(super) fn image_side(root: &Yaml, key: &str) -> Result<u32, CalibError> {
    let node = root.as_mapping_get(key).ok_or_else(|| missing(key))?;
    let Yaml::Value(Scalar::Integer(side)) = untag(node) else {
        return Err(invalid(
            key,
            format!("{} is not a whole number of pixels", shown(node)),
        ));
    };
    check_side(key, *side)
}

pub(super) fn check_side(key: &str, side: i64) -> Result<u32, CalibError> {
    match u32::try_from(side) {
        Ok(side @ 1..=MAX_SIDE) => Ok(side),
        _ => Err(invalid(
            key,
            format!("{side} pixels; an image side must be 1 to {MAX_SIDE}"),
        )),
    }
}

/// A focal length: finite and positive.
pub(super) fn focal_length(key: &str, name: &str, f: f64) -> Result<(), CalibError> {
    if f.is_finite() && f > 0.0 {
        Ok(())
    } else {
        Err(invalid(
            key,
            format!("{name} is {f}; a focal length must be finite and positive"),
        ))
    }
}

/// A principal point coordinate: finite and in the image, 0 to `side` pixels.
pub(super) fn principal_point(
    key: &str,
    name: &str,
    c: f64,
    side: u32,
    along: &str,
) -> Result<(), CalibError> {
    if !c.is_finite() {
        Err(invalid(key, format!("{name} is {c}, not a finite number")))
    } else if (0.0..=f64::from(side)).contains(&c) {
        Ok(())
    } else {
        Err(invalid(
            key,
            format!("{name} is {c}, outside the image (0 to {side} pixels {along})"),
        ))
    }
}

pub(super) fn all_finite(key: &str, values: &[f64]) -> Result<(), CalibError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(invalid(
            key,
            format!("data[{i}] is {}, not a finite number", values[i]),
        )),
    }
}

/// A matrix `{rows, cols, data}` (ROS's, or OpenCV's `!!opencv-matrix` with its `dt` too), row
/// major, of the shape `want` where given. Its values are numbers, not yet checked finite.
pub(super) fn matrix(
    node: &Yaml,
    key: &str,
    want: Option<(u64, u64)>,
) -> Result<Vec<f64>, CalibError> {
    let node = untag(node);
    if !node.is_mapping() {
        return Err(invalid(
            key,
            format!(
                "{} is not a matrix (a mapping with rows, cols and data)",
                shown(node)
            ),
        ));
    }
    let field = |name: &str| {
        node.as_mapping_get(name)
            .ok_or_else(|| missing(format!("{key}.{name}")))
    };
    let dim = |name: &str| -> Result<u64, CalibError> {
        let value = field(name)?;
        count(value).ok_or_else(|| {
            invalid(
                key,
                format!("{name} is {}, not a whole number", shown(value)),
            )
        })
    };
    let (rows, cols) = (dim("rows")?, dim("cols")?);
    if let Some((want_rows, want_cols)) = want {
        if (rows, cols) != (want_rows, want_cols) {
            return Err(invalid(
                key,
                format!("{rows}×{cols}, it must be {want_rows}×{want_cols}"),
            ));
        }
    }
    let data = field("data")?;
    let Some(items) = untag(data).as_sequence() else {
        return Err(invalid(
            key,
            format!("data is {}, not a list of numbers", shown(data)),
        ));
    };
    let values = items
        .iter()
        .enumerate()
        .map(|(i, item)| {
            number(item)
                .ok_or_else(|| invalid(key, format!("data[{i}] is {}, not a number", shown(item))))
        })
        .collect::<Result<Vec<f64>, _>>()?;
    check_len(key, rows, cols, values.len())?;
    Ok(values)
}

/// The data of a `rows`×`cols` matrix has `rows · cols` values.
pub(super) fn check_len(key: &str, rows: u64, cols: u64, len: usize) -> Result<(), CalibError> {
    let needs = rows.checked_mul(cols);
    if needs == Some(len as u64) {
        Ok(())
    } else {
        let needs = needs.map_or_else(|| "more".to_string(), |n| n.to_string());
        Err(invalid(
            key,
            format!("data has {len} values, a {rows}×{cols} matrix needs {needs}"),
        ))
    }
}

/// A vector: a matrix of one row or one column (OpenCV writes distortion as 5×1, ROS as 1×5).
pub(super) fn vector(node: &Yaml, key: &str) -> Result<Vec<f64>, CalibError> {
    let values = matrix(node, key, None)?;
    let (rows, cols) = (
        untag(node).as_mapping_get("rows").and_then(count),
        untag(node).as_mapping_get("cols").and_then(count),
    );
    match (rows, cols) {
        (Some(r), Some(c)) if r <= 1 || c <= 1 => Ok(values),
        (r, c) => Err(invalid(
            key,
            format!(
                "{}×{}, it must be one row or one column",
                r.unwrap_or(0),
                c.unwrap_or(0)
            ),
        )),
    }
}

/// `v` as YAML that reads back to the same `f64` (Rust's shortest round-trip digits), always
/// with a decimal point and a signed exponent (`1.0e-7`), as YAML 1.1 readers need for a float.
pub(super) fn yaml_f64(v: f64) -> String {
    let s = format!("{v:?}");
    match s.split_once('e') {
        None => s,
        Some((mantissa, exp)) => {
            let dot = if mantissa.contains('.') { "" } else { ".0" };
            let sign = if exp.starts_with('-') { "" } else { "+" };
            format!("{mantissa}{dot}e{sign}{exp}")
        }
    }
}

/// `s` as a YAML scalar that reads back as the same string: bare when it is a plain name, else
/// double-quoted with escapes.
pub(super) fn yaml_string(s: &str) -> String {
    let plain = s
        .chars()
        .next()
        .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "_-./".contains(c))
        && !matches!(
            s.to_ascii_lowercase().as_str(),
            "true" | "false" | "null" | "yes" | "no" | "on" | "off" | "y" | "n"
        );
    if plain {
        return s.to_string();
    }
    let mut out = String::from('"');
    for c in s.chars() {
        match c {
            '"' => out += "\\\"",
            '\\' => out += "\\\\",
            c if c.is_control() => out += &format!("\\u{:04x}", c as u32),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}
