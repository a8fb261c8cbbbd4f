//! Sketches as strokes of points, and the checks every sketch passes before it is used.
//!
//! A [`Sketch`] is whatever a parser produced: strokes in drawing order, each a polyline of `(x, y)`
//! points in the source's own units, y pointing down (screen and QuickDraw convention).
//! [`Sketch::validate`] rejects what the encoder cannot take, naming the stroke and point.

use std::fmt;

/// Most points a sketch may hold before preprocessing (QuickDraw's largest raw drawings have a few
/// thousand); beyond this it is treated as hostile input rather than a drawing.
pub const MAX_POINTS: usize = 100_000;

/// Largest absolute coordinate accepted from real-valued sources (raw QuickDraw, our stroke JSON).
/// Screen pixels are far below this; beyond it `f32` spacing gets coarse enough to matter.
pub const MAX_ABS_COORD: f32 = 1.0e6;

/// One pen-down-to-pen-up polyline.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Stroke {
    pub points: Vec<[f32; 2]>,
}

impl Stroke {
    pub fn new(points: Vec<[f32; 2]>) -> Self {
        Self { points }
    }

    /// Builds a stroke from separate x and y arrays, as QuickDraw stores them.
    pub fn from_xy(xs: &[f32], ys: &[f32], stroke: usize) -> Result<Self, SketchError> {
        if xs.len() != ys.len() {
            return Err(SketchError::LengthMismatch {
                stroke,
                x_len: xs.len(),
                y_len: ys.len(),
            });
        }
        Ok(Self {
            points: xs.iter().zip(ys).map(|(&x, &y)| [x, y]).collect(),
        })
    }
}

/// A freehand sketch: strokes in drawing order plus what its source said about it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Sketch {
    pub strokes: Vec<Stroke>,
    /// The category (QuickDraw `word`), when the source names one.
    pub word: Option<String>,
    /// The source's identifier (QuickDraw `key_id`), used to select a sketch in a file.
    pub key: Option<String>,
}

/// The coordinate range a source promises; checked by [`Sketch::validate`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CoordRange {
    /// QuickDraw simplified data and `.bin`: integers in 0..=255.
    Byte,
    /// Real-valued sources: any finite value with `|v| <= MAX_ABS_COORD`.
    Real,
}

impl CoordRange {
    fn bounds(self) -> (f32, f32) {
        match self {
            CoordRange::Byte => (0.0, 255.0),
            CoordRange::Real => (-MAX_ABS_COORD, MAX_ABS_COORD),
        }
    }
}

impl Sketch {
    pub fn new(strokes: Vec<Stroke>) -> Self {
        Self {
            strokes,
            word: None,
            key: None,
        }
    }

    pub fn num_points(&self) -> usize {
        self.strokes.iter().map(|s| s.points.len()).sum()
    }

    /// Checks that the sketch can be encoded: at least one stroke, no empty stroke, at least two
    /// points in all, every coordinate finite and inside `range`, at most [`MAX_POINTS`] points.
    /// Single-point strokes (dots) are fine; a sketch that is a single point is not.
    pub fn validate(&self, range: CoordRange) -> Result<(), SketchError> {
        if self.strokes.is_empty() {
            return Err(SketchError::EmptyDrawing);
        }
        let total = self.num_points();
        if total > MAX_POINTS {
            return Err(SketchError::TooManyPoints {
                count: total,
                max: MAX_POINTS,
            });
        }
        let (lo, hi) = range.bounds();
        for (s, stroke) in self.strokes.iter().enumerate() {
            if stroke.points.is_empty() {
                return Err(SketchError::EmptyStroke { stroke: s });
            }
            for (p, point) in stroke.points.iter().enumerate() {
                for (axis, &v) in ["x", "y"].iter().zip(point) {
                    if !v.is_finite() {
                        return Err(SketchError::NonFinite {
                            stroke: s,
                            point: p,
                            axis,
                        });
                    }
                    if v < lo || v > hi {
                        return Err(SketchError::OutOfRange {
                            stroke: s,
                            point: p,
                            axis,
                            value: v,
                            min: lo,
                            max: hi,
                        });
                    }
                }
            }
        }
        if total < 2 {
            return Err(SketchError::SinglePoint);
        }
        Ok(())
    }

    /// Axis-aligned bounds `(min, max)` over all points; `None` for a sketch without points.
    pub fn bounds(&self) -> Option<([f32; 2], [f32; 2])> {
        let mut it = self.strokes.iter().flat_map(|s| s.points.iter());
        let first = *it.next()?;
        Some(it.fold((first, first), |(lo, hi), p| {
            (
                [lo[0].min(p[0]), lo[1].min(p[1])],
                [hi[0].max(p[0]), hi[1].max(p[1])],
            )
        }))
    }
}

/// What is wrong with one sketch. Locations are 0-based stroke and point indices.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SketchError {
    #[error("the drawing has no strokes")]
    EmptyDrawing,
    #[error("stroke {stroke} has no points")]
    EmptyStroke { stroke: usize },
    #[error("the drawing is a single point")]
    SinglePoint,
    #[error("all points of the drawing coincide: it has no extent to scale")]
    ZeroExtent,
    #[error("stroke {stroke}, point {point}: {axis} is not finite")]
    NonFinite {
        stroke: usize,
        point: usize,
        axis: &'static str,
    },
    #[error("stroke {stroke}: {x_len} x values but {y_len} y values")]
    LengthMismatch {
        stroke: usize,
        x_len: usize,
        y_len: usize,
    },
    #[error("stroke {stroke}, point {point}: {axis} = {value} is outside [{min}, {max}]")]
    OutOfRange {
        stroke: usize,
        point: usize,
        axis: &'static str,
        value: f32,
        min: f32,
        max: f32,
    },
    #[error("the drawing has {count} points, more than the limit of {max}")]
    TooManyPoints { count: usize, max: usize },
    #[error("not JSON: {0}")]
    NotJson(String),
    #[error("{0}")]
    Schema(String),
    #[error(
        "truncated: needed {needed} more bytes at byte {offset}, the file ends after {available}"
    )]
    Truncated {
        offset: usize,
        needed: usize,
        available: usize,
    },
}

/// Where in a multi-sketch file a record sits.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RecordLocation {
    /// 1-based line of an ndjson file.
    Line(usize),
    /// 0-based record of a `.bin` file, with its byte offset.
    BinRecord { index: usize, offset: usize },
    /// 0-based element of a stroke-JSON array (0 for a single object).
    Element(usize),
}

impl fmt::Display for RecordLocation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RecordLocation::Line(line) => write!(f, "line {line}"),
            RecordLocation::BinRecord { index, offset } => {
                write!(f, "record {index} (byte {offset})")
            }
            RecordLocation::Element(i) => write!(f, "sketch {i}"),
        }
    }
}

/// A bad record and why: the record was skipped, the rest of the file still loads.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{location}: {error}")]
pub struct RecordError {
    pub location: RecordLocation,
    pub error: SketchError,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sketch(strokes: &[&[[f32; 2]]]) -> Sketch {
        Sketch::new(strokes.iter().map(|s| Stroke::new(s.to_vec())).collect())
    }

    #[test]
    fn validation_names_what_is_wrong() {
        let r = CoordRange::Real;
        assert_eq!(
            sketch(&[]).validate(r).unwrap_err(),
            SketchError::EmptyDrawing
        );
        assert_eq!(
            sketch(&[&[[0.0, 0.0], [1.0, 1.0]], &[]])
                .validate(r)
                .unwrap_err(),
            SketchError::EmptyStroke { stroke: 1 }
        );
        assert_eq!(
            sketch(&[&[[3.0, 4.0]]]).validate(r).unwrap_err(),
            SketchError::SinglePoint
        );
        assert_eq!(
            sketch(&[&[[0.0, 0.0], [f32::NAN, 1.0]]])
                .validate(r)
                .unwrap_err(),
            SketchError::NonFinite {
                stroke: 0,
                point: 1,
                axis: "x"
            }
        );
        assert!(matches!(
            sketch(&[&[[0.0, 0.0]], &[[1.0, f32::INFINITY]]]).validate(r),
            Err(SketchError::NonFinite {
                stroke: 1,
                point: 0,
                axis: "y"
            })
        ));
        assert!(matches!(
            sketch(&[&[[0.0, 0.0], [256.0, 1.0]]]).validate(CoordRange::Byte),
            Err(SketchError::OutOfRange {
                stroke: 0,
                point: 1,
                axis: "x",
                ..
            })
        ));
        assert!(matches!(
            sketch(&[&[[0.0, 0.0], [1.0, -2.0e7]]]).validate(r),
            Err(SketchError::OutOfRange { axis: "y", .. })
        ));
        let big = Stroke::new(vec![[1.0, 2.0]; MAX_POINTS + 1]);
        assert_eq!(
            Sketch::new(vec![big]).validate(r).unwrap_err(),
            SketchError::TooManyPoints {
                count: MAX_POINTS + 1,
                max: MAX_POINTS
            }
        );
        assert_eq!(
            Stroke::from_xy(&[1.0, 2.0], &[1.0], 4).unwrap_err(),
            SketchError::LengthMismatch {
                stroke: 4,
                x_len: 2,
                y_len: 1
            }
        );
        // Dots are fine as long as the drawing has two points in all.
        sketch(&[&[[0.0, 0.0]], &[[5.0, 5.0]]]).validate(r).unwrap();
    }

    #[test]
    fn bounds_cover_all_points() {
        let s = sketch(&[&[[1.0, 5.0], [3.0, -2.0]], &[[-4.0, 0.0]]]);
        assert_eq!(s.bounds(), Some(([-4.0, -2.0], [3.0, 5.0])));
        assert_eq!(sketch(&[]).bounds(), None);
    }
}
