//! Freehand-style sketches of each category, as people draw them (side views, mostly outlines),
//! on QuickDraw's simplified scale, plus a QuickDraw ndjson writer and reader.
//!
//! A sketch is built from a category template with random proportions and optional details
//! (stem, leaf, handle, rivets, ...), in random stroke order. Each stroke is a polyline resampled
//! densely, wobbled (low-frequency drift plus hand tremor), with overshoot at closures and ends,
//! rotated a little, then normalised the way QuickDraw's simplified set is: aligned to the top-left
//! (minimum 0), uniformly scaled to a maximum of 255, Ramer-Douglas-Peucker with ε = 2, rounded.
//!
//! The three sets draw from disjoint seed domains: `(split, category, index)` maps one-to-one onto
//! a seed, so no sketch is shared between train, testA and testB.

mod drawer;
mod ndjson;
mod simplify;
mod templates;

pub use ndjson::{read_quickdraw_ndjson, write_quickdraw_ndjson, QuickDrawRecord, SketchFileError};
pub use simplify::{normalise_to_quickdraw, rdp};

use crate::noise::mix64;
use crate::Category;
use drawer::Drawer;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use templates::{apple, banana, cup, knife, mouse, screwdriver, toothbrush, toothpaste};

/// A sketch: strokes of `[x, y]` points on the 0-255 scale (y down).
pub type Strokes = Vec<Vec<[f32; 2]>>;

/// Which sketch set a sketch belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum SketchSplit {
    #[serde(rename = "train")]
    Train,
    #[serde(rename = "testA")]
    TestA,
    #[serde(rename = "testB")]
    TestB,
}

impl SketchSplit {
    pub const ALL: [SketchSplit; 3] = [SketchSplit::Train, SketchSplit::TestA, SketchSplit::TestB];

    pub fn name(self) -> &'static str {
        match self {
            SketchSplit::Train => "train",
            SketchSplit::TestA => "testA",
            SketchSplit::TestB => "testB",
        }
    }

    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL
            .into_iter()
            .find(|x| x.name().eq_ignore_ascii_case(s))
    }

    fn tag(self) -> u64 {
        match self {
            SketchSplit::Train => 1,
            SketchSplit::TestA => 2,
            SketchSplit::TestB => 3,
        }
    }
}

/// The seed of sketch `index` of `category` in `split`; distinct for distinct triples
/// (`index < 2⁵²`).
pub fn sketch_seed(category: Category, split: SketchSplit, index: u64) -> u64 {
    (split.tag() << 60) | ((category.index() as u64) << 52) | (index & ((1 << 52) - 1))
}

/// A stable QuickDraw-style `key_id` (16 decimal digits) for a sketch.
pub fn sketch_key_id(category: Category, split: SketchSplit, index: u64) -> String {
    format!(
        "{:016}",
        mix64(sketch_seed(category, split, index)) % 10_000_000_000_000_000
    )
}

/// Generates sketch `index` of `category` in `split`.
pub fn generate_sketch(category: Category, split: SketchSplit, index: u64) -> Strokes {
    let mut rng =
        rand_chacha::ChaCha8Rng::seed_from_u64(mix64(sketch_seed(category, split, index)));
    let mut d = Drawer::new(&mut rng);
    match category {
        Category::Apple => apple(&mut d),
        Category::Banana => banana(&mut d),
        Category::Cup => cup(&mut d),
        Category::Knife => knife(&mut d),
        Category::Mouse => mouse(&mut d),
        Category::Screwdriver => screwdriver(&mut d),
        Category::Toothbrush => toothbrush(&mut d),
        Category::Toothpaste => toothpaste(&mut d),
    }
    d.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sketches_are_deterministic_on_the_quickdraw_scale() {
        for c in Category::ALL {
            for i in 0..20 {
                let s = generate_sketch(c, SketchSplit::Train, i);
                assert_eq!(s, generate_sketch(c, SketchSplit::Train, i));
                assert!(!s.is_empty(), "{c} #{i}: no strokes");
                let pts: Vec<&[f32; 2]> = s.iter().flatten().collect();
                assert!(pts
                    .iter()
                    .all(|p| (0.0..=255.0).contains(&p[0]) && (0.0..=255.0).contains(&p[1])));
                assert!(pts
                    .iter()
                    .all(|p| p[0].fract() == 0.0 && p[1].fract() == 0.0));
                let max = pts.iter().map(|p| p[0].max(p[1])).fold(0.0, f32::max);
                // Scaled to 255 before RDP, which may drop the extreme point by up to ε.
                assert!((252.0..=255.0).contains(&max), "{c}: maximum {max}");
                assert!(s.iter().all(|st| !st.is_empty()));
            }
        }
    }

    #[test]
    fn splits_use_disjoint_seeds_and_differ() {
        let mut seeds = std::collections::HashSet::new();
        for split in SketchSplit::ALL {
            for c in Category::ALL {
                for i in 0..200 {
                    assert!(seeds.insert(sketch_seed(c, split, i)));
                }
            }
        }
        let a = generate_sketch(Category::Cup, SketchSplit::TestA, 0);
        let b = generate_sketch(Category::Cup, SketchSplit::TestB, 0);
        assert_ne!(a, b);
    }
}
