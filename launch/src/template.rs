//! Placeholders in `args`, `env` values and `ready.file_exists`.
//!
//! `{prefix}` is the run's iceoryx2 prefix (nodes pass it to `Config::global.prefix`), `{node}`
//! the node's name, `{graph}` the graph's name, `{graph_dir}` the directory of the graph file.
//! `{{` and `}}` are literal braces. Unknown names are validation errors, so a typo cannot
//! reach a node as a literal string.

use crate::error::Problem;

/// Values substituted for the placeholders.
#[derive(Debug, Clone)]
pub struct Vars<'a> {
    pub prefix: &'a str,
    pub node: &'a str,
    pub graph: &'a str,
    pub graph_dir: &'a str,
}

const KNOWN: [&str; 4] = ["prefix", "node", "graph", "graph_dir"];

enum Piece<'s> {
    Text(&'s str),
    Var(&'s str),
}

fn pieces(s: &str) -> Result<Vec<Piece<'_>>, Problem> {
    let mut out = Vec::new();
    let mut rest = s;
    while let Some(i) = rest.find(['{', '}']) {
        out.push(Piece::Text(&rest[..i]));
        let tail = &rest[i..];
        if let Some(after) = tail.strip_prefix("{{") {
            out.push(Piece::Text("{"));
            rest = after;
        } else if let Some(after) = tail.strip_prefix("}}") {
            out.push(Piece::Text("}"));
            rest = after;
        } else if tail.starts_with('}') {
            return Err(Problem::UnbalancedBrace(s.to_string()));
        } else {
            let end = tail
                .find('}')
                .ok_or_else(|| Problem::UnbalancedBrace(s.to_string()))?;
            let name = &tail[1..end];
            if !KNOWN.contains(&name) {
                return Err(Problem::UnknownPlaceholder(name.to_string()));
            }
            out.push(Piece::Var(name));
            rest = &tail[end + 1..];
        }
    }
    out.push(Piece::Text(rest));
    Ok(out)
}

/// Checks that `s` only uses known placeholders and balanced braces.
pub fn check(s: &str) -> Result<(), Problem> {
    pieces(s).map(|_| ())
}

/// Substitutes the placeholders of a string that passed [`check`].
pub fn render(s: &str, vars: &Vars<'_>) -> Result<String, Problem> {
    let mut out = String::with_capacity(s.len());
    for piece in pieces(s)? {
        match piece {
            Piece::Text(t) => out.push_str(t),
            Piece::Var("prefix") => out.push_str(vars.prefix),
            Piece::Var("node") => out.push_str(vars.node),
            Piece::Var("graph") => out.push_str(vars.graph),
            Piece::Var(_) => out.push_str(vars.graph_dir),
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vars() -> Vars<'static> {
        Vars {
            prefix: "p_",
            node: "cam",
            graph: "demo",
            graph_dir: "/g",
        }
    }

    #[test]
    fn substitutes_known_names_and_literal_braces() {
        assert_eq!(render("--prefix={prefix}", &vars()).unwrap(), "--prefix=p_");
        assert_eq!(
            render("{graph_dir}/{node}.log", &vars()).unwrap(),
            "/g/cam.log"
        );
        assert_eq!(render("{{json}} {graph}", &vars()).unwrap(), "{json} demo");
    }

    #[test]
    fn rejects_unknown_and_unbalanced() {
        assert_eq!(
            check("{prefx}"),
            Err(Problem::UnknownPlaceholder("prefx".into()))
        );
        assert!(matches!(
            check("a{prefix"),
            Err(Problem::UnbalancedBrace(_))
        ));
        assert!(matches!(check("a}b"), Err(Problem::UnbalancedBrace(_))));
    }
}
