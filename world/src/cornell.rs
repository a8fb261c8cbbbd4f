//! Cornell grasp rectangles: `pcdNNNNcpos.txt` (and `cneg`), one `x y` corner per line, four lines
//! per rectangle in VMRD's corner order (first edge = opening). Rectangles with a NaN coordinate
//! are skipped and counted, as the dataset contains some.

use crate::vmrd::grasp_from_corners;
use crate::LoadError;
use sketchgrasp_model::grasp::Grasp;

/// The rectangles of one file.
#[derive(Clone, Debug, PartialEq)]
pub struct CornellRects {
    pub grasps: Vec<Grasp>,
    /// Rectangles dropped for a NaN coordinate.
    pub skipped_nan: usize,
}

/// Parses a Cornell rectangle file. Blank lines are ignored; a line that is not two numbers, or a
/// last rectangle with fewer than four corners, is an error naming the file and line.
pub fn parse_cornell(text: &str, file: &str) -> Result<CornellRects, LoadError> {
    let mut grasps = Vec::new();
    let mut skipped_nan = 0;
    let mut corners: Vec<[f32; 2]> = Vec::with_capacity(4);
    let mut last_line = 0;
    for (i, line) in text.lines().enumerate() {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.is_empty() {
            continue;
        }
        last_line = i + 1;
        let bad = |message: String| LoadError::Parse {
            file: file.to_string(),
            line: i + 1,
            message,
        };
        if f.len() != 2 {
            return Err(bad(format!("expected 'x y', found {} fields", f.len())));
        }
        let mut p = [0f32; 2];
        for k in 0..2 {
            p[k] = f[k]
                .parse::<f32>()
                .map_err(|_| bad(format!("'{}' is not a number", f[k])))?;
            if p[k].is_infinite() {
                return Err(bad(format!("'{}' is infinite", f[k])));
            }
        }
        corners.push(p);
        if corners.len() == 4 {
            if corners.iter().flatten().any(|v| v.is_nan()) {
                skipped_nan += 1;
            } else {
                grasps.push(grasp_from_corners([
                    corners[0], corners[1], corners[2], corners[3],
                ]));
            }
            corners.clear();
        }
    }
    if !corners.is_empty() {
        return Err(LoadError::Parse {
            file: file.to_string(),
            line: last_line,
            message: format!("the last rectangle has {} of 4 corners", corners.len()),
        });
    }
    Ok(CornellRects {
        grasps,
        skipped_nan,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rectangles_nan_rows_and_errors() {
        let text = "10 10\n30 10\n30 20\n10 20\nNaN 5\n1 2\n3 4\n5 6\n\n0 0\n0 40\n-10 40\n-10 0\n";
        let r = parse_cornell(text, "pcd0100cpos.txt").unwrap();
        assert_eq!(r.skipped_nan, 1);
        assert_eq!(r.grasps.len(), 2);
        assert!((r.grasps[0].w - 20.0).abs() < 1e-5 && (r.grasps[0].h - 10.0).abs() < 1e-5);
        assert!((r.grasps[0].x - 20.0).abs() < 1e-5 && (r.grasps[0].y - 15.0).abs() < 1e-5);
        // Second: opening along +y in image coordinates, i.e. pointing down the screen → 90°.
        assert!((r.grasps[1].theta_deg - 90.0).abs() < 1e-4 && (r.grasps[1].w - 40.0).abs() < 1e-5);
        let err = parse_cornell("1 2\n3 x\n", "c.txt")
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("c.txt:2:") && err.contains("'x'"), "{err}");
        let err = parse_cornell("1 2 3\n", "c.txt").unwrap_err().to_string();
        assert!(err.starts_with("c.txt:1:"), "{err}");
        let err = parse_cornell("1 2\n3 4\n5 6\n", "c.txt")
            .unwrap_err()
            .to_string();
        assert!(
            err.starts_with("c.txt:3:") && err.contains("3 of 4"),
            "{err}"
        );
    }
}
