//! The `sketch/query` payload: a sketch as strokes, in fixed capacity.

use iceoryx2::prelude::*;

use crate::Category;

/// Points a query can hold (QuickDraw drawings after simplification have a few hundred).
pub const QUERY_MAX_POINTS: usize = 4096;
/// Strokes a query can hold.
pub const QUERY_MAX_STROKES: usize = 256;

/// A sketch as strokes: points in drawing order, `stroke_ends[i]` is one past the last point of
/// stroke `i`. Coordinates in the source's units, y down.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend)]
#[type_name("sketchgrasp::SketchQuery")]
pub struct SketchQuery {
    /// Unique per sketch within a run, from 1; a new id switches the target.
    pub query_id: u64,
    pub category: Category,
    pub stroke_count: u32,
    pub point_count: u32,
    pub stroke_ends: [u32; QUERY_MAX_STROKES],
    pub points: [[f32; 2]; QUERY_MAX_POINTS],
}

impl Default for SketchQuery {
    fn default() -> Self {
        Self {
            query_id: 0,
            category: Category::default(),
            stroke_count: 0,
            point_count: 0,
            stroke_ends: [0; QUERY_MAX_STROKES],
            points: [[0.0; 2]; QUERY_MAX_POINTS],
        }
    }
}

/// A sketch that does not fit a [`SketchQuery`], or a query message that is inconsistent.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum QueryError {
    #[error("the sketch has {0} strokes, a query holds at most {QUERY_MAX_STROKES}")]
    TooManyStrokes(usize),
    #[error("the sketch has {0} points, a query holds at most {QUERY_MAX_POINTS}")]
    TooManyPoints(usize),
    #[error("query stroke {stroke} ends at point {end}, which is before its start or past point_count {count}")]
    BadStrokeEnd { stroke: usize, end: u32, count: u32 },
    #[error("query counts out of range: {strokes} strokes, {points} points")]
    BadCounts { strokes: u32, points: u32 },
}

impl SketchQuery {
    /// Fills a query from strokes; fails when the sketch exceeds the fixed capacity.
    pub fn from_strokes<'a, I>(
        query_id: u64,
        category: Category,
        strokes: I,
    ) -> Result<Self, QueryError>
    where
        I: IntoIterator<Item = &'a [[f32; 2]]>,
    {
        let mut q = Self {
            query_id,
            category,
            ..Self::default()
        };
        let mut n = 0usize;
        let mut s = 0usize;
        let mut strokes = strokes.into_iter();
        while let Some(stroke) = strokes.next() {
            // The error names the sketch's whole size, not where the count crossed the limit.
            if s == QUERY_MAX_STROKES {
                return Err(QueryError::TooManyStrokes(s + 1 + strokes.count()));
            }
            if n + stroke.len() > QUERY_MAX_POINTS {
                let rest: usize = strokes.map(<[_]>::len).sum();
                return Err(QueryError::TooManyPoints(n + stroke.len() + rest));
            }
            q.points[n..n + stroke.len()].copy_from_slice(stroke);
            n += stroke.len();
            q.stroke_ends[s] = n as u32;
            s += 1;
        }
        q.stroke_count = s as u32;
        q.point_count = n as u32;
        Ok(q)
    }

    /// The strokes, checked: a message from shared memory is untrusted input.
    pub fn strokes(&self) -> Result<Vec<&[[f32; 2]]>, QueryError> {
        let (strokes, points) = (self.stroke_count, self.point_count);
        if strokes as usize > QUERY_MAX_STROKES || points as usize > QUERY_MAX_POINTS {
            return Err(QueryError::BadCounts { strokes, points });
        }
        let mut out = Vec::with_capacity(strokes as usize);
        let mut start = 0u32;
        for (i, &end) in self.stroke_ends[..strokes as usize].iter().enumerate() {
            if end < start || end > points {
                return Err(QueryError::BadStrokeEnd {
                    stroke: i,
                    end,
                    count: points,
                });
            }
            out.push(&self.points[start as usize..end as usize]);
            start = end;
        }
        Ok(out)
    }
}
