//! VMRD's dataset layout, read and written.
//!
//! ```text
//! JPEGImages/<id>.jpg          colour image
//! Annotations/<id>.xml         Pascal-VOC objects, each with an <index> (1-based, unique per image)
//! Grasps/<id>.txt              one grasp per line: x1 y1 x2 y2 x3 y3 x4 y4 <object index> [tag]
//! ImageSets/Main/<set>.txt     image ids, one per line (trainval, test)
//! ```
//!
//! Corner convention (VMRD, Cornell): the four corners go round the rectangle; the first edge
//! (corner 1 → 2) runs along the opening `w`, the second (2 → 3) along the jaw `h`. θ is the first
//! edge's direction from the image x axis, counter-clockwise on screen, folded into [0, 180).
//! [`Grasp::corners`] produces the same order, so a grasp survives a round trip.

use crate::LoadError;
use sketchgrasp_model::grasp::{wrap_angle_deg, Grasp};
use std::path::{Path, PathBuf};

/// An object of a VMRD annotation.
#[derive(Clone, Debug, PartialEq)]
pub struct VmrdObject {
    pub name: String,
    pub index: u32,
    /// `[xmin, ymin, xmax, ymax]`.
    pub bbox: [f32; 4],
}

/// One `Annotations/<id>.xml`.
#[derive(Clone, Debug, PartialEq)]
pub struct VmrdAnnotation {
    pub filename: String,
    pub width: u32,
    pub height: u32,
    pub objects: Vec<VmrdObject>,
}

/// One line of `Grasps/<id>.txt`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VmrdGrasp {
    pub grasp: Grasp,
    pub object_index: u32,
}

/// A rectangle from four corners in order (first edge = opening). Degenerate corners give a
/// zero-size grasp, which the metrics treat as matching nothing.
pub fn grasp_from_corners(c: [[f32; 2]; 4]) -> Grasp {
    let d = |a: [f32; 2], b: [f32; 2]| ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
    let x = (c[0][0] + c[1][0] + c[2][0] + c[3][0]) / 4.0;
    let y = (c[0][1] + c[1][1] + c[2][1] + c[3][1]) / 4.0;
    let w = (d(c[0], c[1]) + d(c[2], c[3])) / 2.0;
    let h = (d(c[1], c[2]) + d(c[3], c[0])) / 2.0;
    // Average the two opening edges' directions (they point opposite ways round the rectangle).
    let ex = (c[1][0] - c[0][0]) + (c[2][0] - c[3][0]);
    let ey = (c[1][1] - c[0][1]) + (c[2][1] - c[3][1]);
    Grasp {
        x,
        y,
        w,
        h,
        theta_deg: wrap_angle_deg((-ey).atan2(ex).to_degrees()),
        score: 1.0,
    }
}

/// Parses a `Grasps/<id>.txt`; blank lines are skipped, anything else malformed is an error
/// naming the file and line.
pub fn parse_grasps(text: &str, file: &str) -> Result<Vec<VmrdGrasp>, LoadError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.is_empty() {
            continue;
        }
        let bad = |message: String| LoadError::Parse {
            file: file.to_string(),
            line: i + 1,
            message,
        };
        if fields.len() < 9 || fields.len() > 10 {
            return Err(bad(format!(
                "expected 8 corner coordinates and an object index (optionally a tag), found {} fields",
                fields.len()
            )));
        }
        let mut v = [0f32; 8];
        for k in 0..8 {
            v[k] = fields[k]
                .parse::<f32>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| {
                    bad(format!(
                        "field {} '{}' is not a finite number",
                        k + 1,
                        fields[k]
                    ))
                })?;
        }
        let object_index = fields[8]
            .parse::<f32>()
            .ok()
            .filter(|x| x.fract() == 0.0 && *x >= 0.0)
            .ok_or_else(|| {
                bad(format!(
                    "object index '{}' is not a non-negative integer",
                    fields[8]
                ))
            })? as u32;
        let corners = [[v[0], v[1]], [v[2], v[3]], [v[4], v[5]], [v[6], v[7]]];
        out.push(VmrdGrasp {
            grasp: grasp_from_corners(corners),
            object_index,
        });
    }
    Ok(out)
}

/// Writes grasps in VMRD's line format (corners with one decimal).
pub fn format_grasps(grasps: &[VmrdGrasp]) -> String {
    let mut s = String::new();
    for g in grasps {
        for c in g.grasp.corners() {
            s.push_str(&format!("{:.1} {:.1} ", c[0], c[1]));
        }
        s.push_str(&format!("{}\n", g.object_index));
    }
    s
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// Writes an annotation as Pascal-VOC XML with VMRD's `<index>`.
pub fn format_annotation(a: &VmrdAnnotation) -> String {
    let mut s = String::from("<annotation>\n\t<folder>sketchgrasp</folder>\n");
    s.push_str(&format!(
        "\t<filename>{}</filename>\n",
        xml_escape(&a.filename)
    ));
    s.push_str(&format!(
        "\t<size>\n\t\t<width>{}</width>\n\t\t<height>{}</height>\n\t\t<depth>3</depth>\n\t</size>\n",
        a.width, a.height
    ));
    for o in &a.objects {
        s.push_str(&format!(
            "\t<object>\n\t\t<name>{}</name>\n\t\t<pose>Unspecified</pose>\n\t\t<truncated>0</truncated>\n\t\t<difficult>0</difficult>\n\t\t<bndbox>\n\t\t\t<xmin>{:.0}</xmin>\n\t\t\t<ymin>{:.0}</ymin>\n\t\t\t<xmax>{:.0}</xmax>\n\t\t\t<ymax>{:.0}</ymax>\n\t\t</bndbox>\n\t\t<index>{}</index>\n\t</object>\n",
            xml_escape(&o.name), o.bbox[0], o.bbox[1], o.bbox[2], o.bbox[3], o.index
        ));
    }
    s.push_str("</annotation>\n");
    s
}

/// An `<object>` being read: name, index, box fields, and where it started.
type PartialObject = (Option<String>, Option<u32>, [Option<f32>; 4], u64);

/// Parses an `Annotations/<id>.xml`. Errors name the file and the line.
pub fn parse_annotation(text: &str, file: &str) -> Result<VmrdAnnotation, LoadError> {
    use quick_xml::events::Event;
    // Bytes, not `str` slicing: the parser's position need not be on a char boundary (a
    // fuzzed file with a byte-order mark panicked here).
    let line_of = |pos: u64| {
        let end = (pos as usize).min(text.len());
        text.as_bytes()[..end]
            .iter()
            .filter(|&&b| b == b'\n')
            .count()
            + 1
    };
    let bad = |pos: u64, message: String| LoadError::Parse {
        file: file.to_string(),
        line: line_of(pos),
        message,
    };
    let mut reader = quick_xml::Reader::from_str(text);
    let mut path: Vec<String> = Vec::new();
    let mut ann = VmrdAnnotation {
        filename: String::new(),
        width: 0,
        height: 0,
        objects: Vec::new(),
    };
    let mut obj: Option<PartialObject> = None;
    let mut saw_root = false;
    loop {
        let pos = reader.buffer_position();
        let ev = reader
            .read_event()
            .map_err(|e| bad(reader.error_position(), format!("malformed XML: {e}")))?;
        match ev {
            Event::Start(e) => {
                let name = String::from_utf8_lossy(e.local_name().as_ref()).into_owned();
                if path.is_empty() {
                    if name != "annotation" {
                        return Err(bad(
                            pos,
                            format!("root element is <{name}>, expected <annotation>"),
                        ));
                    }
                    saw_root = true;
                }
                if name == "object" && path.len() == 1 {
                    obj = Some((None, None, [None; 4], pos));
                }
                path.push(name);
            }
            Event::End(_) => {
                if path.len() == 2 && path[1] == "object" {
                    let (name, index, bb, at) = obj.take().expect("set at <object>");
                    let missing = |what: &str| bad(at, format!("<object> has no {what}"));
                    let name = name.ok_or_else(|| missing("<name>"))?;
                    let index = index.ok_or_else(|| missing("<index>"))?;
                    let mut bbox = [0f32; 4];
                    for (k, tag) in ["<xmin>", "<ymin>", "<xmax>", "<ymax>"].iter().enumerate() {
                        bbox[k] = bb[k].ok_or_else(|| missing(tag))?;
                    }
                    if ann.objects.iter().any(|o| o.index == index) {
                        return Err(bad(at, format!("object index {index} appears twice")));
                    }
                    ann.objects.push(VmrdObject { name, index, bbox });
                }
                path.pop();
            }
            Event::Text(t) => {
                let value = t
                    .decode()
                    .map_err(|e| bad(pos, format!("bad text: {e}")))?
                    .trim()
                    .to_string();
                if value.is_empty() {
                    continue;
                }
                let p: Vec<&str> = path.iter().map(|s| s.as_str()).collect();
                let num = |v: &str| -> Result<f32, LoadError> {
                    v.parse::<f32>()
                        .ok()
                        .filter(|x| x.is_finite())
                        .ok_or_else(|| {
                            bad(pos, format!("<{}> '{v}' is not a number", p[p.len() - 1]))
                        })
                };
                match p.as_slice() {
                    ["annotation", "filename"] => ann.filename = value,
                    ["annotation", "size", "width"] => ann.width = num(&value)? as u32,
                    ["annotation", "size", "height"] => ann.height = num(&value)? as u32,
                    ["annotation", "object", field @ ..] => {
                        let o = obj.as_mut().expect("inside <object>");
                        match field {
                            ["name"] => o.0 = Some(value),
                            ["index"] => {
                                let v = num(&value)?;
                                if v < 0.0 || v.fract() != 0.0 {
                                    return Err(bad(
                                        pos,
                                        format!("<index> '{value}' is not a non-negative integer"),
                                    ));
                                }
                                o.1 = Some(v as u32);
                            }
                            ["bndbox", "xmin"] => o.2[0] = Some(num(&value)?),
                            ["bndbox", "ymin"] => o.2[1] = Some(num(&value)?),
                            ["bndbox", "xmax"] => o.2[2] = Some(num(&value)?),
                            ["bndbox", "ymax"] => o.2[3] = Some(num(&value)?),
                            _ => {}
                        }
                    }
                    _ => {}
                }
            }
            Event::Eof => break,
            _ => {}
        }
    }
    if !saw_root {
        return Err(bad(0, "no <annotation> element".to_string()));
    }
    if !path.is_empty() {
        return Err(bad(
            text.len() as u64,
            format!("<{}> is never closed", path[path.len() - 1]),
        ));
    }
    Ok(ann)
}

/// A VMRD-layout dataset on disk.
#[derive(Clone, Debug)]
pub struct VmrdDataset {
    pub root: PathBuf,
}

fn read_text(path: &Path) -> Result<String, LoadError> {
    std::fs::read_to_string(path).map_err(|source| LoadError::Io {
        file: path.display().to_string(),
        source,
    })
}

impl VmrdDataset {
    /// Opens a dataset root; it must contain `Annotations/` and `Grasps/`.
    pub fn open(root: impl Into<PathBuf>) -> Result<Self, LoadError> {
        let root = root.into();
        for sub in ["Annotations", "Grasps"] {
            if !root.join(sub).is_dir() {
                return Err(LoadError::Missing {
                    file: root.join(sub).display().to_string(),
                    what: format!("{sub}/ directory of a VMRD dataset"),
                });
            }
        }
        Ok(Self { root })
    }

    /// The ids of `ImageSets/Main/<name>.txt`.
    pub fn image_set(&self, name: &str) -> Result<Vec<String>, LoadError> {
        let path = self.root.join("ImageSets/Main").join(format!("{name}.txt"));
        let text = read_text(&path)?;
        Ok(text
            .lines()
            .map(|l| l.trim())
            .filter(|l| !l.is_empty())
            .map(|l| l.to_string())
            .collect())
    }

    pub fn image_path(&self, id: &str) -> PathBuf {
        self.root.join("JPEGImages").join(format!("{id}.jpg"))
    }

    pub fn annotation(&self, id: &str) -> Result<VmrdAnnotation, LoadError> {
        let path = self.root.join("Annotations").join(format!("{id}.xml"));
        parse_annotation(&read_text(&path)?, &path.display().to_string())
    }

    pub fn grasps(&self, id: &str) -> Result<Vec<VmrdGrasp>, LoadError> {
        let path = self.root.join("Grasps").join(format!("{id}.txt"));
        let grasps = parse_grasps(&read_text(&path)?, &path.display().to_string())?;
        Ok(grasps)
    }

    /// Objects of an image with their grasps; a grasp naming an object the annotation lacks is an
    /// error naming the grasp file and line.
    pub fn ground_truth(&self, id: &str) -> Result<Vec<(VmrdObject, Vec<Grasp>)>, LoadError> {
        let ann = self.annotation(id)?;
        let path = self.root.join("Grasps").join(format!("{id}.txt"));
        let text = read_text(&path)?;
        let grasps = parse_grasps(&text, &path.display().to_string())?;
        let mut out: Vec<(VmrdObject, Vec<Grasp>)> =
            ann.objects.into_iter().map(|o| (o, Vec::new())).collect();
        let lines: Vec<usize> = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty())
            .map(|(i, _)| i + 1)
            .collect();
        for (g, line) in grasps.iter().zip(lines) {
            let Some(slot) = out.iter_mut().find(|(o, _)| o.index == g.object_index) else {
                return Err(LoadError::Parse {
                    file: path.display().to_string(),
                    line,
                    message: format!("object index {} is not in the annotation", g.object_index),
                });
            };
            slot.1.push(g.grasp);
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Found by fuzzing (`fuzz/`, target `dataset_readers`): an error position inside a
    /// multi-byte character panicked while naming the line.
    #[test]
    fn an_error_inside_a_multibyte_character_is_named_not_a_panic() {
        let bytes: &[u8] = &[
            0xef, 0xbb, 0xbf, 0x01, 0x3c, 0x61, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea,
            0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0x16, 0x05, 0x15, 0x15, 0x15,
            0x15, 0x15, 0x1c, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea,
            0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea,
            0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea,
            0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea,
            0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea,
            0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea,
            0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xea, 0xef, 0xbb,
            0xbf, 0x3c, 0x3c, 0x61, 0x01, 0x7b,
        ];
        let text = String::from_utf8_lossy(bytes);
        let _ = parse_annotation(&text, "fuzz.xml"); // an error or not, but no panic
    }

    #[test]
    fn corners_round_trip() {
        for t in [0.0f32, 10.0, 45.0, 90.0, 135.0, 179.0] {
            let g = Grasp {
                x: 100.0,
                y: 50.0,
                w: 40.0,
                h: 15.0,
                theta_deg: t,
                score: 1.0,
            };
            let back = grasp_from_corners(g.corners());
            assert!((back.x - g.x).abs() < 1e-3 && (back.y - g.y).abs() < 1e-3);
            assert!((back.w - g.w).abs() < 1e-3 && (back.h - g.h).abs() < 1e-3);
            let dt = sketchgrasp_model::grasp::angle_difference_deg(back.theta_deg, t);
            assert!(dt < 1e-3, "{t} -> {}", back.theta_deg);
        }
    }

    #[test]
    fn grasp_lines_and_their_errors() {
        let ok = "10 10 30 10 30 20 10 20 1\n\n10 10 30 10 30 20 10 20 2 e\n";
        let g = parse_grasps(ok, "g.txt").unwrap();
        assert_eq!(g.len(), 2);
        assert_eq!(g[1].object_index, 2);
        assert!((g[0].grasp.w - 20.0).abs() < 1e-5 && (g[0].grasp.h - 10.0).abs() < 1e-5);
        assert_eq!(g[0].grasp.theta_deg, 0.0);
        let cases = [
            ("10 10 30 10 30 20 10 20\n", "g.txt:1:", "found 8 fields"),
            (
                "1 1 1 1 1 1 1 1 1\n10 x 30 10 30 20 10 20 1\n",
                "g.txt:2:",
                "'x'",
            ),
            ("10 10 30 10 30 20 10 20 -1\n", "g.txt:1:", "object index"),
            ("10 10 30 10 30 20 10 nan 1\n", "g.txt:1:", "finite"),
        ];
        for (text, at, what) in cases {
            let err = parse_grasps(text, "g.txt").unwrap_err().to_string();
            assert!(err.starts_with(at) && err.contains(what), "{err}");
        }
    }

    #[test]
    fn annotations_round_trip_and_errors_name_the_line() {
        let a = VmrdAnnotation {
            filename: "000001.jpg".into(),
            width: 640,
            height: 480,
            objects: vec![
                VmrdObject {
                    name: "cup".into(),
                    index: 1,
                    bbox: [10.0, 20.0, 110.0, 140.0],
                },
                VmrdObject {
                    name: "knife".into(),
                    index: 2,
                    bbox: [200.0, 20.0, 400.0, 60.0],
                },
            ],
        };
        let text = format_annotation(&a);
        assert_eq!(parse_annotation(&text, "a.xml").unwrap(), a);
        let broken = text.replace("<index>2</index>", "<index>two</index>");
        let err = parse_annotation(&broken, "a.xml").unwrap_err().to_string();
        let line = text
            .lines()
            .position(|l| l.contains("<index>2</index>"))
            .unwrap()
            + 1;
        assert!(err.starts_with(&format!("a.xml:{line}:")), "{err}");
        let no_index = text.replace("<index>1</index>", "");
        let err = parse_annotation(&no_index, "a.xml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("no <index>"), "{err}");
        let err = parse_annotation("<annotation><object>", "a.xml")
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("a.xml:1:"), "{err}");
        let err = parse_annotation("<foo/>", "a.xml").unwrap_err().to_string();
        assert!(err.contains("no <annotation>"), "{err}");
    }
}
