//! `POST /api/sketch` bodies: `{"strokes": [[[x, y], ...], ...], "word"?: "banana"}` (canvas
//! pixels, any size) or one Quick, Draw! record (`{"word": .., "drawing": [[[x..], [y..]], ..]}`),
//! checked into a [`SketchQuery`] (the sketch crate's parser: empty strokes, a single point,
//! non-finite numbers; then no extent and the query's capacity). Every refusal says what was
//! wrong; nothing here panics.

use sketchgrasp_ipc_types::{Category, SketchQuery, CATEGORY_CAPACITY};
use sketchgrasp_sketch::formats::{parse_record, Format};

/// A checked sketch, ready to publish once it has a query id.
#[derive(Clone, Debug)]
pub struct Submitted {
    pub category: String,
    pub strokes: Vec<Vec<[f32; 2]>>,
}

impl Submitted {
    pub fn to_query(&self, query_id: u64) -> Result<SketchQuery, String> {
        // Checked in `parse`, so these cannot fail here; still reported, never unwrapped.
        let category = Category::new(&self.category).ok_or("the word does not fit")?;
        SketchQuery::from_strokes(
            query_id,
            category,
            self.strokes.iter().map(|s| s.as_slice()),
        )
        .map_err(|e| e.to_string())
    }
}

/// Parses and checks a body; the error is the message for the 400 response.
pub fn parse(body: &[u8]) -> Result<Submitted, String> {
    if body.iter().all(u8::is_ascii_whitespace) {
        return Err("the body is empty: send {\"strokes\": [[[x, y], ...], ...]}".into());
    }
    let value: serde_json::Value =
        serde_json::from_slice(body).map_err(|e| format!("the body is not JSON: {e}"))?;
    // An explicit empty list gets a message that says so.
    if let Some(s) = value.get("strokes").and_then(|s| s.as_array()) {
        if s.is_empty() {
            return Err("the sketch is empty: \"strokes\" has no strokes".into());
        }
    }
    let sketch = parse_record(&value, Format::Auto).map_err(|e| format!("sketch: {e}"))?;
    let category = sketch.word.clone().unwrap_or_default();
    if category.len() > CATEGORY_CAPACITY || category.contains('\0') {
        return Err(format!(
            "\"word\" is {} bytes; at most {CATEGORY_CAPACITY} without NUL",
            category.len()
        ));
    }
    let strokes: Vec<Vec<[f32; 2]>> = sketch.strokes.into_iter().map(|s| s.points).collect();
    // The parser lets coinciding points through; the encoder would have nothing to scale.
    let mut points = strokes.iter().flatten();
    if let Some(first) = points.next() {
        if points.all(|p| p == first) {
            return Err("the sketch has no extent: every point is the same".into());
        }
    }
    let submitted = Submitted { category, strokes };
    // Capacity of the query message, named as the ipc-types error names it.
    submitted.to_query(1).map(|_| submitted)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(body: &str) -> String {
        parse(body.as_bytes()).unwrap_err()
    }

    #[test]
    fn strokes_and_quickdraw_records_are_accepted() {
        let s =
            parse(br#"{"strokes": [[[10, 20], [30, 40.5]], [[1, 1], [2, 3], [4, 4]]]}"#).unwrap();
        assert_eq!(s.strokes.len(), 2);
        assert_eq!(s.strokes[0][1], [30.0, 40.5]);
        assert_eq!(s.category, "");
        let q = parse(br#"{"word": "banana", "drawing": [[[0, 50, 90], [10, 60, 20]]]}"#).unwrap();
        assert_eq!((q.category.as_str(), q.strokes[0].len()), ("banana", 3));
        let query = q.to_query(7).unwrap();
        assert_eq!((query.query_id, query.point_count), (7, 3));
        assert_eq!(query.category.as_str(), "banana");
    }

    #[test]
    fn bad_sketches_say_what_is_wrong() {
        assert!(err("").contains("empty"));
        assert!(err("{").contains("not JSON"));
        assert!(err(r#"{"strokes": []}"#).contains("empty"));
        assert!(err(r#"[1, 2]"#).contains("object"), "{}", err("[1, 2]"));
        assert!(err(r#"{"lines": []}"#).contains("strokes"));
        let e = err(r#"{"strokes": [[["a", 1]]]}"#);
        assert!(e.contains("stroke 0, point 0"), "{e}");
        assert!(err(r#"{"strokes": [[]]}"#).contains("stroke 0"));
        assert!(err(r#"{"strokes": [[[5, 5]]]}"#).contains("single point"));
        assert!(err(r#"{"strokes": [[[5, 5], [5, 5]]]}"#).contains("no extent"));
        let long = format!(
            r#"{{"word": "{}", "strokes": [[[0, 0], [1, 1]]]}}"#,
            "x".repeat(40)
        );
        assert!(err(&long).contains("40 bytes"));
        let many: Vec<String> = (0..5000).map(|i| format!("[{i}, {i}]")).collect();
        let e = err(&format!(r#"{{"strokes": [[{}]]}}"#, many.join(",")));
        assert!(e.contains("points"), "{e}");
    }
}
