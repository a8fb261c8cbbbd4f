//! Real human sketches from Google's Quick, Draw! (CC BY 4.0), shipped in `data/human-sketches/`
//! and compiled into the binary, so nothing is read from disk or the network at run time.
//!
//! The world's eight categories are split once, deterministically, into train / validation /
//! testA / testB: each category's sketches are ordered by a hash of their `key_id` and cut in that
//! order (testA, testB, validation, the rest train). Categories with at least 100 sketches (apple,
//! cup) give 15 % to each test set and 10 % to validation; the six with 25-39 sketches hold out a
//! third for testA + testB (a sixth each) and a twelfth (at least 2) for validation. The 18
//! pretraining categories are used whole, for the sketch encoder's classification pretraining only.

use crate::noise::mix64;
use crate::sketches::{read_quickdraw_ndjson, Strokes};
use crate::Category;
use std::sync::OnceLock;

/// One human sketch: its Quick, Draw! id and strokes on the 0-255 scale.
#[derive(Clone, Debug, PartialEq)]
pub struct HumanSketch {
    pub key_id: String,
    pub strokes: Strokes,
}

/// The fixed split of the grasp categories' human sketches.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum HumanSplit {
    Train,
    Validation,
    TestA,
    TestB,
}

impl HumanSplit {
    pub const ALL: [HumanSplit; 4] = [
        HumanSplit::Train,
        HumanSplit::Validation,
        HumanSplit::TestA,
        HumanSplit::TestB,
    ];

    pub fn name(self) -> &'static str {
        match self {
            HumanSplit::Train => "train",
            HumanSplit::Validation => "validation",
            HumanSplit::TestA => "testA",
            HumanSplit::TestB => "testB",
        }
    }

    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|x| x.name() == s)
    }
}

macro_rules! shipped {
    ($dir:literal, $($name:literal),+ $(,)?) => {
        &[$(($name, include_str!(concat!(
            "../../data/human-sketches/", $dir, "/", $name, ".ndjson"
        )))),+]
    };
}

/// The grasp categories' files, by category name.
const GRASP_FILES: &[(&str, &str)] = shipped!(
    "grasp-categories",
    "apple",
    "banana",
    "cup",
    "knife",
    "mouse",
    "screwdriver",
    "toothbrush",
    "toothpaste",
);

/// The 18 pretraining categories (not objects of the world).
const PRETRAIN_FILES: &[(&str, &str)] = shipped!(
    "pretrain-categories",
    "airplane",
    "alarm_clock",
    "ambulance",
    "ant",
    "backpack",
    "basket",
    "butterfly",
    "cactus",
    "calculator",
    "campfire",
    "candle",
    "crab",
    "duck",
    "face",
    "ice_cream",
    "pig",
    "pineapple",
    "suitcase",
);

fn parse(name: &str, text: &str, dir: &str) -> Vec<HumanSketch> {
    let file = format!("data/human-sketches/{dir}/{name}.ndjson");
    // The files are part of the source tree and checked by this crate's tests.
    read_quickdraw_ndjson(text.as_bytes(), &file)
        .unwrap_or_else(|e| panic!("shipped sketch file is malformed: {e}"))
        .into_iter()
        .map(|r| HumanSketch {
            strokes: r.strokes(),
            key_id: r.key_id,
        })
        .collect()
}

/// Hash of a key id: the order a category's sketches are split in.
pub fn split_rank(key_id: &str) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for b in key_id.bytes() {
        h = (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3);
    }
    mix64(h)
}

/// How many of `n` sketches go to (testA, testB, validation); the rest is train.
pub fn split_sizes(n: usize) -> (usize, usize, usize) {
    if n >= 100 {
        (n * 15 / 100, n * 15 / 100, n / 10)
    } else {
        let t = (n + 3) / 6;
        (t, t, ((n + 6) / 12).max(2))
    }
}

/// Splits `sketches` (any order) into [train, validation, testA, testB], each in split order.
pub fn split(mut sketches: Vec<HumanSketch>) -> [Vec<HumanSketch>; 4] {
    sketches.sort_by(|a, b| {
        split_rank(&a.key_id)
            .cmp(&split_rank(&b.key_id))
            .then_with(|| a.key_id.cmp(&b.key_id))
    });
    let (a, b, v) = split_sizes(sketches.len());
    let mut rest = sketches.split_off(a.min(sketches.len()));
    let test_a = sketches;
    let mut rest2 = rest.split_off(b.min(rest.len()));
    let test_b = rest;
    let train = rest2.split_off(v.min(rest2.len()));
    [train, rest2, test_a, test_b]
}

type Splits = Vec<[Vec<HumanSketch>; 4]>;

fn grasp_splits() -> &'static Splits {
    static S: OnceLock<Splits> = OnceLock::new();
    S.get_or_init(|| {
        Category::ALL
            .iter()
            .map(|c| {
                let (name, text) = GRASP_FILES
                    .iter()
                    .find(|(n, _)| *n == c.name())
                    .unwrap_or_else(|| panic!("no shipped human sketches for {}", c.name()));
                split(parse(name, text, "grasp-categories"))
            })
            .collect()
    })
}

/// The human sketches of `category` in `split`, in split order (the few-shot setting takes the
/// first K of train).
pub fn human_sketches(category: Category, split: HumanSplit) -> &'static [HumanSketch] {
    let i = HumanSplit::ALL
        .iter()
        .position(|s| *s == split)
        .unwrap_or(0);
    &grasp_splits()[category.index()][i]
}

/// The pretraining categories: `(word, sketches)`, in a fixed order.
pub fn pretrain_sketches() -> &'static [(&'static str, Vec<HumanSketch>)] {
    static S: OnceLock<Vec<(&'static str, Vec<HumanSketch>)>> = OnceLock::new();
    S.get_or_init(|| {
        PRETRAIN_FILES
            .iter()
            .map(|(name, text)| (*name, parse(name, text, "pretrain-categories")))
            .collect()
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    #[test]
    fn the_split_is_disjoint_complete_and_sized_as_documented() {
        let mut seen = HashSet::new();
        for c in Category::ALL {
            let sets: Vec<&[HumanSketch]> = HumanSplit::ALL
                .iter()
                .map(|s| human_sketches(c, *s))
                .collect();
            let total: usize = sets.iter().map(|s| s.len()).sum();
            let (a, b, v) = split_sizes(total);
            assert_eq!(
                [sets[2].len(), sets[3].len(), sets[1].len()],
                [a, b, v],
                "{}",
                c.name()
            );
            assert!(sets[0].len() >= 15, "{}: {} train", c.name(), sets[0].len());
            for s in sets.iter().flat_map(|s| s.iter()) {
                assert!(seen.insert(s.key_id.clone()), "{} in two sets", s.key_id);
            }
            // A third (rounded) of a small category is held out for testing.
            if total < 100 {
                let held = a + b;
                assert!((held as f32 - total as f32 / 3.0).abs() <= 1.0, "{total}");
            }
        }
        assert_eq!(seen.len(), 1705);
        for (_, list) in pretrain_sketches() {
            for s in list {
                assert!(
                    seen.insert(s.key_id.clone()),
                    "{} also a grasp sketch",
                    s.key_id
                );
            }
        }
    }

    #[test]
    fn the_split_depends_on_key_ids_only_not_on_file_order() {
        let list = human_sketches(Category::Banana, HumanSplit::TestA).to_vec();
        let all: Vec<HumanSketch> = HumanSplit::ALL
            .iter()
            .flat_map(|s| human_sketches(Category::Banana, *s).iter().cloned())
            .rev()
            .collect();
        let again = split(all);
        assert_eq!(again[2], list);
        // Pinned (computed independently in Python from the documented rule): the first two
        // testA bananas. A change of the hash would silently reshuffle every split.
        assert_eq!(list[0].key_id, "6231338111729664");
        assert_eq!(list[1].key_id, "5203844831117312");
    }

    #[test]
    fn a_real_file_loads_with_its_strokes_on_the_quickdraw_scale() {
        let apples = human_sketches(Category::Apple, HumanSplit::Train);
        assert!(apples.len() > 400);
        for s in apples {
            assert!(!s.strokes.is_empty());
            for p in s.strokes.iter().flatten() {
                assert!((0.0..=255.0).contains(&p[0]) && (0.0..=255.0).contains(&p[1]));
            }
        }
        assert_eq!(pretrain_sketches().len(), 18);
        assert!(pretrain_sketches().iter().all(|(_, l)| l.len() == 700));
    }

    #[test]
    fn the_files_on_disk_load_through_the_public_reader_as_compiled_in() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../data/human-sketches/grasp-categories/toothpaste.ndjson"
        );
        let f = std::fs::File::open(path).unwrap();
        let records = read_quickdraw_ndjson(std::io::BufReader::new(f), path).unwrap();
        assert_eq!(records.len(), 25);
        assert!(records.iter().all(|r| r.word == "toothpaste"));
        let mut on_disk: Vec<String> = records.iter().map(|r| r.key_id.clone()).collect();
        let mut shipped: Vec<String> = HumanSplit::ALL
            .iter()
            .flat_map(|s| human_sketches(Category::Toothpaste, *s))
            .map(|s| s.key_id.clone())
            .collect();
        on_disk.sort();
        shipped.sort();
        assert_eq!(on_disk, shipped);
    }
}
