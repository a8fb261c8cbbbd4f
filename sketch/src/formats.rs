//! Readers and writers for the formats sketches come in.
//!
//! - QuickDraw ndjson, one drawing per line: `{"word": .., "key_id": .., "drawing": [stroke, ..]}`
//!   with each stroke `[[x, ..], [y, ..]]` (simplified: integers 0-255) or `[[x, ..], [y, ..],
//!   [t, ..]]` (raw: real-valued, times in ms). Arrays after x and y are ignored.
//! - QuickDraw `.bin` (little endian), per drawing: `key_id u64, countrycode [u8; 2], recognized i8,
//!   timestamp u32, n_strokes u16`, then per stroke `n_points u16, x [u8; n], y [u8; n]`.
//! - Our stroke JSON, for the CLI and the sketch pad: `{"word"?: str, "key"?: str, "strokes":
//!   [[[x, y], ..], ..]}` (points may carry extra numbers, e.g. a time, which are ignored), either one
//!   object or an array of them, or one object per line.
//!
//! A file holds many sketches. Bad records are skipped and reported ([`SketchFile::skipped`]); the
//! good ones still load. A truncated `.bin` keeps the records before the cut.

use crate::types::{CoordRange, RecordError, RecordLocation, Sketch, SketchError, Stroke};
use serde_json::Value;
use std::path::{Path, PathBuf};

/// Which parser to use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// `.bin` by extension; otherwise JSON, each line or document by its keys (`drawing` or
    /// `strokes`), with real-valued coordinates allowed.
    Auto,
    /// QuickDraw ndjson, real-valued coordinates.
    QuickDrawRaw,
    /// QuickDraw ndjson whose coordinates must be 0-255.
    QuickDrawSimplified,
    QuickDrawBin,
    StrokeJson,
}

/// The sketches of one file and the records that could not be used.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SketchFile {
    pub sketches: Vec<Sketch>,
    pub skipped: Vec<RecordError>,
}

/// How to pick one sketch from a file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Selector {
    /// 0-based, counting the sketches that loaded (skipped records do not count).
    Index(usize),
    /// The source's key (QuickDraw `key_id`, stroke JSON `key`).
    Key(String),
}

#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("cannot read {path}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: no sketch could be loaded ({} bad records{})", skipped.len(), first_reason(skipped))]
    NoSketches {
        path: PathBuf,
        skipped: Vec<RecordError>,
    },
    #[error(
        "{path}: no sketch {selector} among the {loaded} that loaded ({skipped} records skipped)"
    )]
    NotFound {
        path: PathBuf,
        selector: String,
        loaded: usize,
        skipped: usize,
    },
}

fn first_reason(skipped: &[RecordError]) -> String {
    skipped
        .first()
        .map(|e| format!("; the first: {e}"))
        .unwrap_or_default()
}

impl SketchFile {
    pub fn select(&self, selector: &Selector) -> Option<&Sketch> {
        match selector {
            Selector::Index(i) => self.sketches.get(*i),
            Selector::Key(k) => self
                .sketches
                .iter()
                .find(|s| s.key.as_deref() == Some(k.as_str())),
        }
    }
}

/// Reads a file of sketches. Fails only when the file cannot be read or holds no usable sketch.
pub fn load_file(path: &Path, format: Format) -> Result<SketchFile, LoadError> {
    let bytes = std::fs::read(path).map_err(|source| LoadError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let format = match format {
        Format::Auto if path.extension().is_some_and(|e| e == "bin") => Format::QuickDrawBin,
        f => f,
    };
    let file = parse_bytes(&bytes, format);
    if file.sketches.is_empty() {
        return Err(LoadError::NoSketches {
            path: path.to_path_buf(),
            skipped: file.skipped,
        });
    }
    Ok(file)
}

/// Reads a file and picks one sketch from it.
pub fn load_one(path: &Path, format: Format, selector: &Selector) -> Result<Sketch, LoadError> {
    let file = load_file(path, format)?;
    file.select(selector)
        .cloned()
        .ok_or_else(|| LoadError::NotFound {
            path: path.to_path_buf(),
            selector: match selector {
                Selector::Index(i) => format!("at index {i}"),
                Selector::Key(k) => format!("with key {k:?}"),
            },
            loaded: file.sketches.len(),
            skipped: file.skipped.len(),
        })
}

/// Parses in-memory file contents. `Format::Auto` treats the bytes as JSON text.
pub fn parse_bytes(bytes: &[u8], format: Format) -> SketchFile {
    match format {
        Format::QuickDrawBin => parse_bin(bytes),
        _ => match std::str::from_utf8(bytes) {
            Ok(text) => parse_text(text, format),
            Err(e) => SketchFile {
                sketches: vec![],
                skipped: vec![RecordError {
                    location: RecordLocation::Line(line_of_byte(bytes, e.valid_up_to())),
                    error: SketchError::NotJson(format!("invalid UTF-8: {e}")),
                }],
            },
        },
    }
}

fn line_of_byte(bytes: &[u8], offset: usize) -> usize {
    1 + bytes[..offset].iter().filter(|&&b| b == b'\n').count()
}

/// Parses JSON text: one document (object or array of objects) or one object per line.
pub fn parse_text(text: &str, format: Format) -> SketchFile {
    let mut file = SketchFile::default();
    let mut push = |location, result: Result<Sketch, SketchError>| match result {
        Ok(s) => file.sketches.push(s),
        Err(error) => file.skipped.push(RecordError { location, error }),
    };
    let trimmed = text.trim_start();
    // A whole-document parse covers pretty-printed stroke JSON; ndjson fails it at line 2.
    if let Ok(doc) = serde_json::from_str::<Value>(text) {
        match doc {
            Value::Array(items) if trimmed.starts_with('[') => {
                for (i, item) in items.iter().enumerate() {
                    push(RecordLocation::Element(i), parse_record(item, format));
                }
            }
            other => push(RecordLocation::Line(1), parse_record(&other, format)),
        }
        return file;
    }
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let location = RecordLocation::Line(i + 1);
        let result = serde_json::from_str::<Value>(line)
            .map_err(|e| SketchError::NotJson(e.to_string()))
            .and_then(|v| parse_record(&v, format));
        push(location, result);
    }
    file
}

/// One JSON record: a QuickDraw drawing (`drawing`) or a stroke-JSON sketch (`strokes`).
pub fn parse_record(value: &Value, format: Format) -> Result<Sketch, SketchError> {
    let obj = value
        .as_object()
        .ok_or_else(|| SketchError::Schema("expected a JSON object".into()))?;
    let (sketch, range) = match (format, obj.get("drawing"), obj.get("strokes")) {
        (Format::QuickDrawRaw | Format::Auto, Some(d), _) => {
            (quickdraw_strokes(d)?, CoordRange::Real)
        }
        (Format::QuickDrawSimplified, Some(d), _) => (quickdraw_strokes(d)?, CoordRange::Byte),
        (Format::StrokeJson | Format::Auto, _, Some(s)) => (point_strokes(s)?, CoordRange::Real),
        (Format::StrokeJson, _, None) => {
            return Err(SketchError::Schema("missing field \"strokes\"".into()))
        }
        (Format::Auto, None, None) => {
            return Err(SketchError::Schema(
                "neither \"drawing\" (QuickDraw) nor \"strokes\" (stroke JSON)".into(),
            ))
        }
        _ => return Err(SketchError::Schema("missing field \"drawing\"".into())),
    };
    let mut sketch = Sketch::new(sketch);
    sketch.word = obj.get("word").and_then(Value::as_str).map(str::to_owned);
    sketch.key = match obj.get("key_id").or_else(|| obj.get("key")) {
        Some(Value::String(s)) => Some(s.clone()),
        Some(Value::Number(n)) => Some(n.to_string()),
        _ => None,
    };
    sketch.validate(range)?;
    Ok(sketch)
}

fn number(v: &Value, what: impl Fn() -> String) -> Result<f32, SketchError> {
    match v {
        // Out-of-f32-range values become infinite and are caught by validation.
        Value::Number(n) => Ok(n.as_f64().unwrap_or(f64::NAN) as f32),
        _ => Err(SketchError::Schema(format!("{} is not a number", what()))),
    }
}

/// `value` as an array, each element parsed by `stroke(index, element)`; `not_array` is the error
/// when it is not one.
fn strokes_of(
    value: &Value,
    not_array: &str,
    stroke: impl Fn(usize, &Value) -> Result<Stroke, SketchError>,
) -> Result<Vec<Stroke>, SketchError> {
    let strokes = value
        .as_array()
        .ok_or_else(|| SketchError::Schema(not_array.into()))?;
    strokes
        .iter()
        .enumerate()
        .map(|(s, v)| stroke(s, v))
        .collect()
}

fn quickdraw_strokes(drawing: &Value) -> Result<Vec<Stroke>, SketchError> {
    strokes_of(
        drawing,
        "\"drawing\" is not an array of strokes",
        |s, stroke| {
            let arrays = stroke.as_array().filter(|a| a.len() >= 2).ok_or_else(|| {
                SketchError::Schema(format!("stroke {s} is not [[x, ..], [y, ..], ..]"))
            })?;
            let axis = |k: usize, name: &str| -> Result<Vec<f32>, SketchError> {
                let values = arrays[k].as_array().ok_or_else(|| {
                    SketchError::Schema(format!("stroke {s}: the {name} values are not an array"))
                })?;
                values
                    .iter()
                    .enumerate()
                    .map(|(p, v)| number(v, || format!("stroke {s}, point {p}: {name}")))
                    .collect()
            };
            Stroke::from_xy(&axis(0, "x")?, &axis(1, "y")?, s)
        },
    )
}

fn point_strokes(strokes: &Value) -> Result<Vec<Stroke>, SketchError> {
    strokes_of(strokes, "\"strokes\" is not an array", |s, stroke| {
        let points = stroke.as_array().ok_or_else(|| {
            SketchError::Schema(format!("stroke {s} is not an array of [x, y] points"))
        })?;
        let points = points
            .iter()
            .enumerate()
            .map(|(p, point)| match point.as_array() {
                Some(xy) if xy.len() >= 2 => Ok([
                    number(&xy[0], || format!("stroke {s}, point {p}: x"))?,
                    number(&xy[1], || format!("stroke {s}, point {p}: y"))?,
                ]),
                _ => Err(SketchError::Schema(format!(
                    "stroke {s}, point {p} is not [x, y]"
                ))),
            })
            .collect::<Result<_, _>>()?;
        Ok(Stroke::new(points))
    })
}

/// Parses QuickDraw `.bin` bytes. A record that parses but fails validation is skipped; a cut in
/// the middle of a record ends the file there (the framing is lost) and is reported.
pub fn parse_bin(bytes: &[u8]) -> SketchFile {
    let mut file = SketchFile::default();
    let mut offset = 0;
    let mut index = 0;
    while offset < bytes.len() {
        let start = offset;
        let location = RecordLocation::BinRecord {
            index,
            offset: start,
        };
        match bin_record(bytes, &mut offset) {
            Ok(sketch) => match sketch.validate(CoordRange::Byte) {
                Ok(()) => file.sketches.push(sketch),
                Err(error) => file.skipped.push(RecordError { location, error }),
            },
            Err(error) => {
                file.skipped.push(RecordError { location, error });
                break;
            }
        }
        index += 1;
    }
    file
}

fn take<'a>(bytes: &'a [u8], offset: &mut usize, n: usize) -> Result<&'a [u8], SketchError> {
    let end = offset.checked_add(n).filter(|&e| e <= bytes.len());
    match end {
        Some(end) => {
            let slice = &bytes[*offset..end];
            *offset = end;
            Ok(slice)
        }
        None => Err(SketchError::Truncated {
            offset: *offset,
            needed: n,
            available: bytes.len() - *offset,
        }),
    }
}

fn bin_record(bytes: &[u8], offset: &mut usize) -> Result<Sketch, SketchError> {
    let header = take(bytes, offset, 8 + 2 + 1 + 4 + 2)?;
    let key = u64::from_le_bytes(header[0..8].try_into().expect("8 bytes"));
    let n_strokes = u16::from_le_bytes([header[15], header[16]]) as usize;
    let mut strokes = Vec::with_capacity(n_strokes);
    for _ in 0..n_strokes {
        let n = take(bytes, offset, 2)?;
        let n = u16::from_le_bytes([n[0], n[1]]) as usize;
        let xs = take(bytes, offset, n)?;
        let ys = take(bytes, offset, n)?;
        strokes.push(Stroke::new(
            xs.iter()
                .zip(ys)
                .map(|(&x, &y)| [x as f32, y as f32])
                .collect(),
        ));
    }
    let mut sketch = Sketch::new(strokes);
    sketch.key = Some(key.to_string());
    Ok(sketch)
}

/// Why a sketch cannot be written in a byte format.
#[derive(Debug, PartialEq, thiserror::Error)]
pub enum WriteError {
    #[error("sketch {sketch}: {error}")]
    Invalid { sketch: usize, error: SketchError },
    #[error("sketch {sketch}: {what} is {count}, more than .bin's limit of 65535")]
    TooLong {
        sketch: usize,
        what: &'static str,
        count: usize,
    },
}

/// Writes sketches as QuickDraw `.bin`; coordinates must be 0-255 and are rounded. Keys that are not
/// decimal u64 are written as 0; country code "ZZ", recognized 1, timestamp 0.
pub fn write_bin(sketches: &[Sketch]) -> Result<Vec<u8>, WriteError> {
    let mut out = Vec::new();
    for (i, sketch) in sketches.iter().enumerate() {
        sketch
            .validate(CoordRange::Byte)
            .map_err(|error| WriteError::Invalid { sketch: i, error })?;
        let n_strokes = u16::try_from(sketch.strokes.len()).map_err(|_| WriteError::TooLong {
            sketch: i,
            what: "the stroke count",
            count: sketch.strokes.len(),
        })?;
        let key: u64 = sketch
            .key
            .as_deref()
            .and_then(|k| k.parse().ok())
            .unwrap_or(0);
        out.extend_from_slice(&key.to_le_bytes());
        out.extend_from_slice(b"ZZ");
        out.push(1);
        out.extend_from_slice(&0u32.to_le_bytes());
        out.extend_from_slice(&n_strokes.to_le_bytes());
        for stroke in &sketch.strokes {
            let n = u16::try_from(stroke.points.len()).map_err(|_| WriteError::TooLong {
                sketch: i,
                what: "a stroke's point count",
                count: stroke.points.len(),
            })?;
            out.extend_from_slice(&n.to_le_bytes());
            for axis in 0..2 {
                out.extend(stroke.points.iter().map(|p| p[axis].round() as u8));
            }
        }
    }
    Ok(out)
}

fn json_number(v: f32) -> Value {
    if v.fract() == 0.0 && v.abs() < 1e9 {
        Value::from(v as i64)
    } else {
        Value::from(v as f64)
    }
}

/// One QuickDraw ndjson line (simplified layout: x and y arrays, no times), without a newline.
pub fn to_quickdraw_ndjson(sketch: &Sketch) -> String {
    json_line(sketch, "key_id", "drawing", |s| {
        Value::Array(
            (0..2)
                .map(|axis| Value::Array(s.points.iter().map(|p| json_number(p[axis])).collect()))
                .collect(),
        )
    })
}

/// One stroke-JSON object, without a newline.
pub fn to_stroke_json(sketch: &Sketch) -> String {
    json_line(sketch, "key", "strokes", |s| {
        Value::Array(
            s.points
                .iter()
                .map(|p| Value::Array(vec![json_number(p[0]), json_number(p[1])]))
                .collect(),
        )
    })
}

/// The JSON object both text formats write: `word`, the key under `key_field`, and each stroke
/// (as `stroke` lays it out) in an array under `strokes_field`.
fn json_line(
    sketch: &Sketch,
    key_field: &str,
    strokes_field: &str,
    stroke: impl Fn(&Stroke) -> Value,
) -> String {
    let strokes: Vec<Value> = sketch.strokes.iter().map(stroke).collect();
    let mut obj = serde_json::Map::new();
    if let Some(word) = &sketch.word {
        obj.insert("word".into(), Value::from(word.clone()));
    }
    if let Some(key) = &sketch.key {
        obj.insert(key_field.into(), Value::from(key.clone()));
    }
    obj.insert(strokes_field.into(), Value::Array(strokes));
    Value::Object(obj).to_string()
}
