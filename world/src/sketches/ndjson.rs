//! QuickDraw simplified ndjson: the record, its writer and its reader.

use super::Strokes;
use serde::{Deserialize, Serialize};
use std::io::{BufRead, Write};

/// One line of a QuickDraw simplified ndjson file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QuickDrawRecord {
    pub word: String,
    #[serde(default)]
    pub countrycode: String,
    #[serde(default)]
    pub timestamp: String,
    #[serde(default = "yes")]
    pub recognized: bool,
    pub key_id: String,
    /// Strokes as `[[x...], [y...]]`.
    pub drawing: Vec<Vec<Vec<f32>>>,
}

fn yes() -> bool {
    true
}

impl QuickDrawRecord {
    /// A record for our strokes (coordinates rounded to QuickDraw's integers).
    pub fn new(word: &str, key_id: String, strokes: &Strokes) -> Self {
        Self {
            word: word.to_string(),
            countrycode: "ZZ".to_string(),
            timestamp: "2026-01-01 00:00:00.00000 UTC".to_string(),
            recognized: true,
            key_id,
            drawing: strokes
                .iter()
                .map(|s| {
                    vec![
                        s.iter().map(|p| p[0].round()).collect(),
                        s.iter().map(|p| p[1].round()).collect(),
                    ]
                })
                .collect(),
        }
    }

    /// The strokes as points.
    pub fn strokes(&self) -> Strokes {
        self.drawing
            .iter()
            .map(|s| s[0].iter().zip(&s[1]).map(|(&x, &y)| [x, y]).collect())
            .collect()
    }
}

/// Writes records as QuickDraw simplified ndjson, integers for coordinates.
pub fn write_quickdraw_ndjson(
    mut out: impl Write,
    records: &[QuickDrawRecord],
) -> std::io::Result<()> {
    for r in records {
        let drawing: Vec<Vec<Vec<i64>>> = r
            .drawing
            .iter()
            .map(|s| {
                s.iter()
                    .map(|c| c.iter().map(|v| *v as i64).collect())
                    .collect()
            })
            .collect();
        let line = serde_json::json!({
            "word": r.word,
            "countrycode": r.countrycode,
            "timestamp": r.timestamp,
            "recognized": r.recognized,
            "key_id": r.key_id,
            "drawing": drawing,
        });
        writeln!(out, "{line}")?;
    }
    Ok(())
}

#[derive(Debug, thiserror::Error)]
pub enum SketchFileError {
    #[error("{file}: {source}")]
    Io {
        file: String,
        source: std::io::Error,
    },
    #[error("{file}:{line}: {message}")]
    Line {
        file: String,
        line: usize,
        message: String,
    },
}

/// Reads QuickDraw simplified ndjson; blank lines are skipped, anything else malformed is an error
/// naming the file and line.
pub fn read_quickdraw_ndjson(
    input: impl BufRead,
    file: &str,
) -> Result<Vec<QuickDrawRecord>, SketchFileError> {
    let mut out = Vec::new();
    for (i, line) in input.lines().enumerate() {
        let line = line.map_err(|source| SketchFileError::Io {
            file: file.to_string(),
            source,
        })?;
        if line.trim().is_empty() {
            continue;
        }
        let bad = |message: String| SketchFileError::Line {
            file: file.to_string(),
            line: i + 1,
            message,
        };
        let rec: QuickDrawRecord =
            serde_json::from_str(&line).map_err(|e| bad(format!("not a QuickDraw record: {e}")))?;
        for (k, s) in rec.drawing.iter().enumerate() {
            if s.len() < 2 || s[0].len() != s[1].len() || s[0].is_empty() {
                return Err(bad(format!(
                    "stroke {k} must be [[x...], [y...]] with equally many, at least one, points"
                )));
            }
        }
        out.push(rec);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sketches::{generate_sketch, sketch_key_id, SketchSplit};
    use crate::Category;

    #[test]
    fn ndjson_round_trip_and_bad_lines() {
        let s = generate_sketch(Category::Apple, SketchSplit::TestA, 3);
        let rec = QuickDrawRecord::new(
            "apple",
            sketch_key_id(Category::Apple, SketchSplit::TestA, 3),
            &s,
        );
        let mut buf = Vec::new();
        write_quickdraw_ndjson(&mut buf, std::slice::from_ref(&rec)).unwrap();
        let text = String::from_utf8(buf).unwrap();
        assert!(text.starts_with("{\"countrycode\"") || text.contains("\"word\":\"apple\""));
        let back = read_quickdraw_ndjson(text.as_bytes(), "a.ndjson").unwrap();
        assert_eq!(back[0].strokes(), s);
        let bad = format!(
            "{text}\n{{\"word\": \"apple\", \"key_id\": \"1\", \"drawing\": [[[1,2],[3]]]}}\n"
        );
        let err = read_quickdraw_ndjson(bad.as_bytes(), "a.ndjson")
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("a.ndjson:3:"), "{err}");
        let err = read_quickdraw_ndjson("not json\n".as_bytes(), "b.ndjson")
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("b.ndjson:1:"), "{err}");
    }
}
