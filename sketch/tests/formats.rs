//! The parsers on the handwritten fixtures and on every kind of bad input the issue lists.

use proptest::prelude::*;
use sketchgrasp_sketch::formats::{self, parse_bin, parse_text, write_bin, Format};
use sketchgrasp_sketch::{
    load_file, load_one, LoadError, RecordLocation, Selector, Sketch, SketchError, Stroke,
};
use std::path::PathBuf;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

#[test]
fn simplified_ndjson_loads_with_words_and_keys() {
    let file = load_file(&fixture("simplified.ndjson"), Format::QuickDrawSimplified).unwrap();
    assert!(file.skipped.is_empty(), "{:?}", file.skipped);
    let words: Vec<_> = file
        .sketches
        .iter()
        .map(|s| s.word.as_deref().unwrap())
        .collect();
    assert_eq!(words, ["banana", "knife", "apple"]);
    let knife = file.select(&Selector::Key("1002".into())).unwrap();
    assert_eq!(knife.strokes.len(), 2);
    assert_eq!(
        knife.strokes[1].points,
        vec![[120.0, 40.0], [255.0, 50.0], [120.0, 60.0]]
    );
    assert_eq!(file.select(&Selector::Index(2)).unwrap().strokes.len(), 4);
    let err = load_one(
        &fixture("simplified.ndjson"),
        Format::Auto,
        &Selector::Index(3),
    )
    .unwrap_err();
    assert!(
        matches!(err, LoadError::NotFound { loaded: 3, .. }),
        "{err}"
    );
}

#[test]
fn raw_ndjson_skips_bad_lines_and_keeps_good_ones() {
    let file = load_file(&fixture("raw.ndjson"), Format::QuickDrawRaw).unwrap();
    assert_eq!(file.sketches.len(), 1);
    // The time arrays are ignored, x and y kept as real values.
    assert_eq!(file.sketches[0].strokes[0].points[0], [312.5, 201.0]);
    assert_eq!(file.sketches[0].key.as_deref(), Some("2001"));
    let got: Vec<(RecordLocation, SketchError)> = file
        .skipped
        .iter()
        .map(|e| (e.location, e.error.clone()))
        .collect();
    assert_eq!(got.len(), 4);
    assert!(matches!(
        got[0],
        (RecordLocation::Line(2), SketchError::NotJson(_))
    ));
    assert_eq!(
        got[1],
        (
            RecordLocation::Line(3),
            SketchError::LengthMismatch {
                stroke: 0,
                x_len: 3,
                y_len: 2
            }
        )
    );
    assert_eq!(got[2], (RecordLocation::Line(4), SketchError::EmptyDrawing));
    assert_eq!(
        got[3],
        (
            RecordLocation::Line(5),
            SketchError::EmptyStroke { stroke: 1 }
        )
    );
    // The report names the line and the stroke.
    assert_eq!(
        file.skipped[3].to_string(),
        "line 5: stroke 1 has no points"
    );
}

#[test]
fn stroke_json_single_object_and_array() {
    let cup = load_one(&fixture("cup.json"), Format::Auto, &Selector::Index(0)).unwrap();
    assert_eq!(cup.word.as_deref(), Some("cup"));
    assert_eq!(cup.key.as_deref(), Some("cup-hand-1"));
    assert_eq!(
        cup.strokes
            .iter()
            .map(|s| s.points.len())
            .collect::<Vec<_>>(),
        [6, 2, 5]
    );
    let text = format!(
        "[{}, {{\"strokes\": [[[1, 2]]]}}, {}]",
        formats::to_stroke_json(&cup),
        r#"{"strokes": [[[1, 2, 99], [3, 4, 100]]], "key": "b"}"#
    );
    let file = parse_text(&text, Format::StrokeJson);
    assert_eq!(file.sketches.len(), 2);
    assert_eq!(file.sketches[0], cup);
    assert_eq!(
        file.sketches[1].strokes[0].points,
        vec![[1.0, 2.0], [3.0, 4.0]]
    );
    assert_eq!(file.skipped.len(), 1);
    assert_eq!(file.skipped[0].location, RecordLocation::Element(1));
    assert_eq!(file.skipped[0].error, SketchError::SinglePoint);
}

fn one_line(line: &str, format: Format) -> Result<Sketch, SketchError> {
    let file = parse_text(line, format);
    match (file.sketches.first(), file.skipped.first()) {
        (Some(s), None) => Ok(s.clone()),
        (None, Some(e)) => Err(e.error.clone()),
        other => panic!("one record expected, got {other:?}"),
    }
}

#[test]
fn bad_values_are_named() {
    let d = |drawing: &str| format!(r#"{{"drawing": {drawing}}}"#);
    // JSON has no NaN; a literal NaN is not JSON, an overflowing number is not finite.
    assert!(matches!(
        one_line(&d("[[[1, NaN], [1, 2]]]"), Format::Auto),
        Err(SketchError::NotJson(_))
    ));
    assert_eq!(
        one_line(&d("[[[1, 2], [3, 4]], [[1e39, 2], [3, 4]]]"), Format::Auto),
        Err(SketchError::NonFinite {
            stroke: 1,
            point: 0,
            axis: "x"
        })
    );
    for (drawing, format, named) in [
        ("[[[1, 2], [3, -5e7]]]", Format::QuickDrawRaw, "y"),
        ("[[[1, 300], [3, 4]]]", Format::QuickDrawSimplified, "x"),
    ] {
        assert!(matches!(
            one_line(&d(drawing), format),
            Err(SketchError::OutOfRange {
                stroke: 0,
                point: 1,
                axis,
                ..
            }) if axis == named
        ));
    }
    assert_eq!(
        one_line(&d("[[[7], [9]]]"), Format::Auto),
        Err(SketchError::SinglePoint)
    );
    assert!(matches!(
        one_line(&d("[[[1, \"a\"], [3, 4]]]"), Format::Auto),
        Err(SketchError::Schema(m)) if m.contains("stroke 0, point 1: x")
    ));
    assert!(matches!(
        one_line(r#"{"word": "x"}"#, Format::Auto),
        Err(SketchError::Schema(_))
    ));
    assert!(matches!(
        one_line("[1, 2", Format::Auto),
        Err(SketchError::NotJson(_))
    ));
    let n = 100_001;
    let xs = vec!["1"; n].join(",");
    let big = d(&format!("[[[{xs}], [{xs}]]]"));
    assert_eq!(
        one_line(&big, Format::Auto),
        Err(SketchError::TooManyPoints {
            count: n,
            max: 100_000
        })
    );
}

#[test]
fn bin_round_trips_and_truncation_keeps_earlier_records() {
    let file = load_file(&fixture("simplified.ndjson"), Format::Auto).unwrap();
    let bytes = write_bin(&file.sketches).unwrap();
    let back = parse_bin(&bytes);
    assert!(back.skipped.is_empty());
    for (a, b) in back.sketches.iter().zip(&file.sketches) {
        assert_eq!(a.strokes, b.strokes);
        assert_eq!(a.key, b.key);
    }
    // Every cut point: no panic, the records before the cut survive, a cut inside a record is
    // reported once (a cut on a record boundary is a shorter, valid file).
    let ends: Vec<usize> = (1..=file.sketches.len())
        .map(|k| write_bin(&file.sketches[..k]).unwrap().len())
        .collect();
    for cut in 1..bytes.len() {
        let part = parse_bin(&bytes[..cut]);
        let complete = ends.iter().filter(|&&e| e <= cut).count();
        assert_eq!(part.sketches.len(), complete, "cut {cut}");
        let on_boundary = ends.contains(&cut);
        assert_eq!(part.skipped.len(), usize::from(!on_boundary), "cut {cut}");
        if !on_boundary {
            assert!(matches!(
                part.skipped[0].error,
                SketchError::Truncated { .. }
            ));
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.bin");
    std::fs::write(&path, &bytes[..bytes.len() - 3]).unwrap();
    let f = load_file(&path, Format::Auto).unwrap();
    assert_eq!(f.sketches.len(), 2);
    assert!(
        f.skipped[0].to_string().starts_with("record 2 (byte "),
        "{}",
        f.skipped[0]
    );
    // A record that parses but is invalid is skipped without losing the framing.
    let bad = Sketch::new(vec![Stroke::new(vec![[1.0, 1.0]])]);
    let mut mixed = write_bin(&file.sketches[..1]).unwrap();
    let mut bad_bytes =
        write_bin(&[Sketch::new(vec![Stroke::new(vec![[1.0, 1.0], [2.0, 2.0]])])]).unwrap();
    // Patch the second stroke's point count out: one stroke of one point.
    bad_bytes.truncate(bad_bytes.len() - 4);
    bad_bytes[17] = 1;
    bad_bytes.extend_from_slice(&[1, 1]);
    assert_eq!(parse_bin(&bad_bytes).sketches, vec![]);
    mixed.extend_from_slice(&bad_bytes);
    mixed.extend(write_bin(&file.sketches[1..2]).unwrap());
    let m = parse_bin(&mixed);
    assert_eq!(m.sketches.len(), 2);
    assert_eq!(m.skipped.len(), 1);
    assert_eq!(m.skipped[0].error, SketchError::SinglePoint);
    assert_eq!(
        write_bin(&[bad]).unwrap_err().to_string(),
        "sketch 0: the drawing is a single point"
    );
}

#[test]
fn missing_file_and_empty_file_are_errors() {
    let err = load_file(&fixture("nope.ndjson"), Format::Auto).unwrap_err();
    assert!(matches!(err, LoadError::Io { .. }));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("e.ndjson");
    std::fs::write(&path, "not json\n").unwrap();
    let err = load_file(&path, Format::Auto).unwrap_err();
    assert!(err.to_string().contains("line 1: not JSON"), "{err}");
}

#[test]
fn ndjson_writer_round_trips() {
    let file = load_file(&fixture("simplified.ndjson"), Format::Auto).unwrap();
    let text: String = file
        .sketches
        .iter()
        .map(|s| formats::to_quickdraw_ndjson(s) + "\n")
        .collect();
    assert_eq!(parse_text(&text, Format::QuickDrawSimplified), file);
}

proptest! {
    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        let _ = parse_bin(&bytes);
        let _ = formats::parse_bytes(&bytes, Format::Auto);
    }

    #[test]
    fn mangled_json_never_panics(cut in 0usize..200, junk in "[\\[\\]{},:0-9a-z\"e.-]{0,12}") {
        let line = r#"{"word":"knife","key_id":"1","drawing":[[[0,120,120,0],[40,40,60,60]],[[120,255],[40,50]]]}"#;
        let cut = cut.min(line.len());
        let text = format!("{}{}{}", &line[..cut], junk, &line[cut..]);
        let _ = parse_text(&text, Format::Auto);
    }
}
