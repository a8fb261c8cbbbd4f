//! The paper's robot categories, and their names as they appear in annotations, sketches and CLIs.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// An object category of the synthetic world (the paper's robot experiment set).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Category {
    Apple,
    Banana,
    Cup,
    Knife,
    Mouse,
    Screwdriver,
    Toothbrush,
    Toothpaste,
}

impl Category {
    /// Every category, in a fixed order (the order of [`Category::index`]).
    pub const ALL: [Category; 8] = [
        Category::Apple,
        Category::Banana,
        Category::Cup,
        Category::Knife,
        Category::Mouse,
        Category::Screwdriver,
        Category::Toothbrush,
        Category::Toothpaste,
    ];

    /// The lowercase name used in files (VMRD `<name>`, QuickDraw `word`).
    pub fn name(self) -> &'static str {
        match self {
            Category::Apple => "apple",
            Category::Banana => "banana",
            Category::Cup => "cup",
            Category::Knife => "knife",
            Category::Mouse => "mouse",
            Category::Screwdriver => "screwdriver",
            Category::Toothbrush => "toothbrush",
            Category::Toothpaste => "toothpaste",
        }
    }

    /// Position in [`Category::ALL`].
    pub fn index(self) -> usize {
        Category::ALL
            .iter()
            .position(|c| *c == self)
            .expect("ALL lists every variant")
    }

    /// Parses a name case-insensitively.
    pub fn from_name(name: &str) -> Result<Category, UnknownCategory> {
        let lower = name.trim().to_ascii_lowercase();
        Category::ALL
            .into_iter()
            .find(|c| c.name() == lower)
            .ok_or_else(|| UnknownCategory(name.to_string()))
    }
}

impl fmt::Display for Category {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Category {
    type Err = UnknownCategory;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Category::from_name(s)
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown category '{0}' (expected one of apple, banana, cup, knife, mouse, screwdriver, toothbrush, toothpaste)")]
pub struct UnknownCategory(pub String);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for (i, c) in Category::ALL.into_iter().enumerate() {
            assert_eq!(Category::from_name(c.name()).unwrap(), c);
            assert_eq!(c.index(), i);
            let json = serde_json::to_string(&c).unwrap();
            assert_eq!(json, format!("\"{}\"", c.name()));
        }
        assert_eq!("Banana".parse::<Category>().unwrap(), Category::Banana);
        let err = Category::from_name("spoon").unwrap_err();
        assert!(err.to_string().contains("spoon"));
    }
}
