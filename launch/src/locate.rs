//! Maps byte offsets of a graph file to `(node, field)` and line:column, so that every error,
//! including serde's, can name the node and the field it is about.

use std::ops::Range;

use toml::de::{DeTable, DeValue};
use toml::Spanned;

use crate::error::Location;

/// 1-based line and column of a byte offset.
pub(crate) fn line_col(text: &str, offset: usize) -> Location {
    let offset = offset.min(text.len());
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let column = before[line_start..].chars().count() + 1;
    Location { line, column }
}

/// A spanned view of the document (absent when the TOML does not even parse).
pub(crate) struct Locator<'a> {
    text: &'a str,
    doc: Option<Spanned<DeTable<'a>>>,
}

/// What an offset falls into.
pub(crate) struct Hit {
    /// Index into the `[[node]]` array.
    pub node_index: Option<usize>,
    /// Node name, if the entry has a string `name`.
    pub node_name: Option<String>,
    /// Dotted field path inside the node (or inside `[graph]`, prefixed with `graph.`).
    pub field: String,
}

fn contains(span: &Range<usize>, offset: usize) -> bool {
    span.start <= offset && offset < span.end.max(span.start + 1)
}

impl<'a> Locator<'a> {
    pub(crate) fn new(text: &'a str) -> Self {
        Locator {
            text,
            doc: DeTable::parse(text).ok(),
        }
    }

    pub(crate) fn location(&self, offset: usize) -> Location {
        line_col(self.text, offset)
    }

    fn nodes(&self) -> Option<&toml::de::DeArray<'a>> {
        let doc = self.doc.as_ref()?;
        doc.get_ref().get("node")?.get_ref().as_array()
    }

    fn node_table(&self, index: usize) -> Option<&Spanned<DeValue<'a>>> {
        self.nodes()?.get(index)
    }

    /// The name of the node at `index`, if it has one.
    pub(crate) fn node_name(&self, index: usize) -> Option<String> {
        let table = self.node_table(index)?.get_ref().as_table()?;
        table.get("name")?.get_ref().as_str().map(str::to_owned)
    }

    /// Where `field` (dotted) of node `index` is written, or the node's own table.
    pub(crate) fn node_field(&self, index: usize, field: &str) -> Option<Location> {
        let node = self.node_table(index)?;
        Some(self.location(field_span(node, field).unwrap_or(node.span()).start))
    }

    /// Where `field` (dotted) of `[graph]` is written.
    pub(crate) fn graph_field(&self, field: &str) -> Option<Location> {
        let doc = self.doc.as_ref()?;
        let graph = doc.get_ref().get("graph")?;
        Some(self.location(field_span(graph, field).unwrap_or(graph.span()).start))
    }

    /// The node (if any) and the field an offset falls into.
    pub(crate) fn hit(&self, offset: usize) -> Hit {
        let mut hit = Hit {
            node_index: None,
            node_name: None,
            field: String::new(),
        };
        let Some(doc) = self.doc.as_ref() else {
            return hit;
        };
        if let Some(nodes) = self.nodes() {
            for (index, node) in nodes.iter().enumerate() {
                if let Some(field) = deepest_key(node, offset) {
                    hit.node_index = Some(index);
                    hit.node_name = self.node_name(index);
                    hit.field = field;
                    return hit;
                }
            }
            // Errors about a whole entry (a missing field) point at its table.
            for (index, node) in nodes.iter().enumerate() {
                if contains(&node.span(), offset) {
                    hit.node_index = Some(index);
                    hit.node_name = self.node_name(index);
                    return hit;
                }
            }
        }
        if let Some(graph) = doc.get_ref().get("graph") {
            if let Some(field) = deepest_key(graph, offset) {
                hit.field = format!("graph.{field}");
                return hit;
            }
        }
        for (key, value) in doc.get_ref() {
            if contains(&key.span(), offset) || contains(&value.span(), offset) {
                hit.field = key.get_ref().to_string();
            }
        }
        hit
    }
}

/// The span of a dotted key inside a table value (the key's own span).
fn field_span(table: &Spanned<DeValue<'_>>, field: &str) -> Option<Range<usize>> {
    let mut current = table;
    let mut span = None;
    for part in field.split('.') {
        let t = current.get_ref().as_table()?;
        let (key, value) = t.get_key_value(part)?;
        span = Some(key.span());
        current = value;
    }
    span
}

/// The dotted path of the innermost key whose key or value contains `offset`.
fn deepest_key(table: &Spanned<DeValue<'_>>, offset: usize) -> Option<String> {
    let t = table.get_ref().as_table()?;
    for (key, value) in t {
        if contains(&key.span(), offset) || contains(&value.span(), offset) {
            let name = key.get_ref().to_string();
            return Some(match deepest_key(value, offset) {
                Some(inner) => format!("{name}.{inner}"),
                None => name,
            });
        }
    }
    None
}
