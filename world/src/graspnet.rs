//! GraspNet-1Billion rectangle grasps: a `.npy` array of N × 7 rows
//! `(center_x, center_y, open_x, open_y, height, score, object_id)`. The open point is one end of
//! the opening segment, so `w = 2·|open − center|`, θ is the direction centre → open point, and
//! `h = height`. Read with `npyz` (f32 or f64, C order).

use crate::LoadError;
use sketchgrasp_model::grasp::{wrap_angle_deg, Grasp};
use std::path::Path;

/// One GraspNet rectangle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GraspNetRect {
    pub grasp: Grasp,
    pub object_id: i64,
}

/// Brackets a header may nest: the dict, the shape tuple, and room for a structured dtype's list.
const MAX_HEADER_NESTING: usize = 4;

/// Checks that a `.npy` header's stated length lies inside the file before `npyz` allocates it:
/// magic, version 1.x (u16 length at byte 8) or 2.x/3.x (u32 at byte 8), and that it is not
/// nested deeper than [`MAX_HEADER_NESTING`].
fn npy_header_fits(bytes: &[u8]) -> Result<(), String> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err("not a .npy file: no \\x93NUMPY magic".into());
    }
    let (start, len) = match bytes[6] {
        1 => (10, u16::from_le_bytes([bytes[8], bytes[9]]) as usize),
        2 | 3 if bytes.len() >= 12 => (
            12,
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
        ),
        v => {
            return Err(format!(
                "not a .npy file: format version {v} unknown or cut short"
            ))
        }
    };
    if start + len > bytes.len() {
        return Err(format!(
            "not a .npy file: its header says {len} bytes, the file has {} after the preamble",
            bytes.len() - start
        ));
    }
    // A plain array's header is a dict holding a shape tuple: two levels. npyz's literal parser
    // takes time that grows steeply with nesting, so deep brackets are refused before it runs.
    let mut depth = 0usize;
    for &b in &bytes[start..start + len] {
        match b {
            b'{' | b'(' | b'[' => depth += 1,
            b'}' | b')' | b']' => depth = depth.saturating_sub(1),
            _ => {}
        }
        if depth > MAX_HEADER_NESTING {
            return Err(format!(
                "not a GraspNet .npy: its header is nested more than {MAX_HEADER_NESTING} deep"
            ));
        }
    }
    Ok(())
}

/// Parses the bytes of a GraspNet rectangle `.npy`; errors name the file and, for bad values, the
/// row.
pub fn parse_graspnet_npy(bytes: &[u8], file: &str) -> Result<Vec<GraspNetRect>, LoadError> {
    let invalid = |message: String| LoadError::Invalid {
        file: file.to_string(),
        message,
    };
    npy_header_fits(bytes).map_err(invalid)?;
    let npy = npyz::NpyFile::new(bytes).map_err(|e| invalid(format!("not a .npy file: {e}")))?;
    let shape = npy.shape().to_vec();
    if shape.len() != 2 || shape[1] != 7 {
        return Err(invalid(format!(
            "expected an N×7 array, found shape {shape:?}"
        )));
    }
    // npyz allocates what the shape says: the data must be in the file first.
    let stated = shape[0].saturating_mul(7).saturating_mul(4);
    if stated > bytes.len() as u64 {
        return Err(invalid(format!(
            "the shape {shape:?} needs at least {stated} bytes of data, the file has {}",
            bytes.len()
        )));
    }
    if npy.order() != npyz::Order::C {
        return Err(invalid("expected C (row-major) order".into()));
    }
    let dtype = npy.dtype();
    let values: Vec<f64> = match &dtype {
        npyz::DType::Plain(t) if t.type_char() == npyz::TypeChar::Float && t.size_field() == 4 => {
            npy.into_vec::<f32>()
                .map_err(|e| invalid(e.to_string()))?
                .into_iter()
                .map(f64::from)
                .collect()
        }
        npyz::DType::Plain(t) if t.type_char() == npyz::TypeChar::Float && t.size_field() == 8 => {
            npy.into_vec::<f64>().map_err(|e| invalid(e.to_string()))?
        }
        other => {
            return Err(invalid(format!(
                "expected float32 or float64, found {}",
                other.descr()
            )))
        }
    };
    let mut out = Vec::with_capacity(shape[0] as usize);
    for (r, row) in values.chunks_exact(7).enumerate() {
        if row.iter().any(|v| !v.is_finite()) {
            return Err(invalid(format!("row {r} has a non-finite value: {row:?}")));
        }
        let (cx, cy, ox, oy, h, score, id) =
            (row[0], row[1], row[2], row[3], row[4], row[5], row[6]);
        let (dx, dy) = (ox - cx, oy - cy);
        let half = (dx * dx + dy * dy).sqrt();
        if half <= 0.0 || h <= 0.0 {
            return Err(invalid(format!(
                "row {r}: open point equals the centre or height ≤ 0"
            )));
        }
        if id.fract() != 0.0 {
            return Err(invalid(format!(
                "row {r}: object id {id} is not an integer"
            )));
        }
        out.push(GraspNetRect {
            grasp: Grasp {
                x: cx as f32,
                y: cy as f32,
                w: (2.0 * half) as f32,
                h: h as f32,
                theta_deg: wrap_angle_deg((-dy).atan2(dx).to_degrees() as f32),
                score: score as f32,
            },
            object_id: id as i64,
        });
    }
    Ok(out)
}

/// Reads a GraspNet rectangle `.npy` file.
pub fn load_graspnet_npy(path: &Path) -> Result<Vec<GraspNetRect>, LoadError> {
    let bytes = std::fs::read(path).map_err(|source| LoadError::Io {
        file: path.display().to_string(),
        source,
    })?;
    parse_graspnet_npy(&bytes, &path.display().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use npyz::WriterBuilder;

    fn npy_f32(shape: &[u64], data: &[f32]) -> Vec<u8> {
        let mut buf = Vec::new();
        let mut w = npyz::WriteOptions::new()
            .default_dtype()
            .shape(shape)
            .writer(&mut buf)
            .begin_nd()
            .unwrap();
        w.extend(data.iter().copied()).unwrap();
        w.finish().unwrap();
        buf
    }

    #[test]
    fn a_deeply_nested_header_is_refused_before_the_header_parser_runs() {
        // The fuzzer's input (a 10-minute run timed out in npyz's header parser): a header of
        // nested `{{{{…`, which the parser explores at a cost that grows with the depth.
        let found =
            &include_bytes!("../../fuzz/regressions/dataset_readers-graspnet-npy-nesting-timeout")
                [1..];
        let e = parse_graspnet_npy(found, "fuzz.npy")
            .unwrap_err()
            .to_string();
        assert!(e.contains("fuzz.npy") && e.contains("nested"), "{e}");
        // A real header nests two deep (the dict and the shape tuple) and still parses.
        let ok = npy_f32(&[1, 7], &[100.0, 50.0, 120.0, 50.0, 10.0, 0.9, 3.0]);
        assert_eq!(parse_graspnet_npy(&ok, "ok.npy").unwrap().len(), 1);
    }

    #[test]
    fn a_stated_size_past_the_file_is_an_error_not_an_allocation() {
        // The fuzzer's input (its first byte picked the reader): a format-2 header claiming
        // 3.6 GB.
        let found = &include_bytes!("../../fuzz/regressions/dataset_readers-graspnet-npy-oom")[1..];
        let e = parse_graspnet_npy(found, "fuzz.npy")
            .unwrap_err()
            .to_string();
        assert!(e.contains("fuzz.npy") && e.contains("header says"), "{e}");
        // A well-formed header whose shape asks for 2^40 rows of a 28-byte file's data.
        let plain = npy_f32(&[1, 7], &[0.0; 7]);
        let at = plain.windows(7).position(|w| w == b"(1, 7, ").unwrap();
        let mut huge = plain[..at].to_vec();
        huge.extend_from_slice(b"(1099511627776, 7, ");
        huge.extend_from_slice(&plain[at + 7..]);
        let header_len = u16::from_le_bytes([plain[8], plain[9]]) as usize + 12;
        huge[8..10].copy_from_slice(&(header_len as u16).to_le_bytes());
        let e = parse_graspnet_npy(&huge, "huge.npy")
            .unwrap_err()
            .to_string();
        assert!(e.contains("needs at least"), "{e}");
        for cut in [0, 5, 9, 11] {
            let e = parse_graspnet_npy(&found[..cut], "cut.npy").unwrap_err();
            assert!(e.to_string().contains("not a .npy"), "{cut}: {e}");
        }
    }

    #[test]
    fn rows_become_grasps() {
        let data = [
            100.0, 50.0, 120.0, 50.0, 10.0, 0.9, 3.0, // opening along +x: θ = 0, w = 40
            10.0, 10.0, 10.0, 0.0, 8.0, 0.5, 1.0, // open point up the screen: θ = 90, w = 20
        ];
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("0000.npy");
        std::fs::write(&p, npy_f32(&[2, 7], &data)).unwrap();
        let r = load_graspnet_npy(&p).unwrap();
        assert_eq!(r.len(), 2);
        assert_eq!(r[0].object_id, 3);
        assert!((r[0].grasp.w - 40.0).abs() < 1e-5 && r[0].grasp.theta_deg.abs() < 1e-5);
        assert!((r[1].grasp.theta_deg - 90.0).abs() < 1e-4 && (r[1].grasp.w - 20.0).abs() < 1e-5);
        assert!((r[1].grasp.h - 8.0).abs() < 1e-6 && (r[1].grasp.score - 0.5).abs() < 1e-6);
    }

    #[test]
    fn bad_files_are_named() {
        let err = parse_graspnet_npy(b"hello", "x.npy")
            .unwrap_err()
            .to_string();
        assert!(
            err.starts_with("x.npy:") && err.contains("not a .npy"),
            "{err}"
        );
        let err = parse_graspnet_npy(&npy_f32(&[1, 6], &[0.0; 6]), "y.npy")
            .unwrap_err()
            .to_string();
        assert!(err.contains("N×7") && err.contains("[1, 6]"), "{err}");
        let mut row = [1.0f32, 1.0, 2.0, 1.0, 5.0, 0.5, 0.0];
        row[4] = f32::NAN;
        let err = parse_graspnet_npy(&npy_f32(&[1, 7], &row), "z.npy")
            .unwrap_err()
            .to_string();
        assert!(err.contains("row 0") && err.contains("non-finite"), "{err}");
        let err = load_graspnet_npy(Path::new("/nonexistent/q.npy"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("q.npy"), "{err}");
    }
}
