//! A graph split across machines: each node names its `host`, each host has a `[hosts.NAME]`
//! table with its bridge's Zenoh endpoints, and `sketchgrasp launch FILE --host NAME` starts one
//! host's part. That part is an ordinary graph: this host's nodes, plus a `bridge` node that
//! carries the topics crossing to and from the other hosts; topics that stay on the host stay in
//! its shared memory.
//!
//! ```toml
//! [hosts.a]
//! listen = ["tcp/10.0.0.1:7447"]
//! [hosts.b]
//! connect = ["tcp/10.0.0.1:7447"]
//!
//! [[node]]
//! name = "camera"
//! host = "a"
//! # ...
//! ```
//!
//! In a host's part, `after` entries naming another host's nodes become `after = ["bridge"]`:
//! the bridge is ready once every peer host answers, and a peer's bridge starts only after that
//! host's own nodes are ready.

use std::collections::{BTreeMap, BTreeSet};

use crate::error::{Problem, ValidationError};
use crate::spec::{GraphFile, NodeSpec, ReadySpec, RestartPolicy};

/// The name of the node a host's part adds.
pub const BRIDGE_NODE: &str = "bridge";
/// What the bridge prints once every peer answers.
pub const BRIDGE_READY: &str = "bridge ready";

fn error(node: Option<&str>, field: &str, problem: String) -> ValidationError {
    ValidationError {
        node: node.map(str::to_string),
        field: field.to_string(),
        location: None,
        problem: Problem::Invalid(problem),
    }
}

/// Graph-file text with `host = "…"` added to every `[[node]]` (after its `name = "…"` line),
/// the host chosen by node name; for graph files written by a program, one node per table.
pub fn place_nodes(text: &str, host_of: impl Fn(&str) -> &'static str) -> String {
    let mut out = String::with_capacity(text.len() + 256);
    let mut in_node = false;
    for line in text.lines() {
        out += line;
        out.push('\n');
        let table = line.trim_start();
        if table.starts_with('[') {
            in_node = table == "[[node]]";
        } else if in_node {
            if let Some(name) = table.strip_prefix("name = ") {
                out += &format!("host = \"{}\"\n", host_of(name.trim().trim_matches('"')));
                in_node = false;
            }
        }
    }
    out
}

/// The `[bridge]` and `[hosts]` tables of two hosts on one link: `a` listens on
/// `tcp/ADDR_A:PORT`, `b` dials it; the bridge is `executable args…` with `token_file`.
pub fn two_host_tables(
    executable: &str,
    args: &[&str],
    token_file: &str,
    addr_a: &str,
    port: u16,
) -> String {
    let quote = |s: &str| format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""));
    let args: Vec<String> = args.iter().map(|a| quote(a)).collect();
    let endpoint = quote(&format!("tcp/{addr_a}:{port}"));
    format!(
        "\n[bridge]\nexecutable = {}\nargs = [{}]\ntoken_file = {}\n\n[hosts.a]\nlisten = [{endpoint}]\n\n[hosts.b]\nconnect = [{endpoint}]\n",
        quote(executable),
        args.join(", "),
        quote(token_file)
    )
}

/// The hosts the file's nodes name, sorted.
pub fn hosts_of(file: &GraphFile) -> BTreeSet<String> {
    file.nodes.iter().filter_map(|n| n.host.clone()).collect()
}

/// The topics that leave `host`, and those that come to it with the host that publishes each.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Crossing {
    pub outs: BTreeSet<String>,
    pub ins: BTreeMap<String, String>,
    pub peers: BTreeSet<String>,
}

/// Which topics cross into and out of `host`.
pub fn crossing(file: &GraphFile, host: &str) -> Crossing {
    let publisher: BTreeMap<&str, &str> = file
        .nodes
        .iter()
        .flat_map(|n| {
            let h = n.host.as_deref().unwrap_or_default();
            n.outputs.iter().map(move |t| (t.as_str(), h))
        })
        .collect();
    let mut c = Crossing::default();
    for n in &file.nodes {
        let h = n.host.as_deref().unwrap_or_default();
        for t in &n.inputs {
            let Some(&from) = publisher.get(t.as_str()) else {
                continue;
            };
            if h == host && from != host {
                c.ins.insert(t.clone(), from.to_string());
                c.peers.insert(from.to_string());
            } else if from == host && h != host {
                c.outs.insert(t.clone());
                c.peers.insert(h.to_string());
            }
        }
    }
    c
}

/// The graph to run: `host`'s part of a graph over hosts, or a graph without hosts as it is.
/// A graph over hosts without `host` is refused, naming its hosts.
pub fn select(file: GraphFile, host: Option<&str>) -> Result<GraphFile, Vec<ValidationError>> {
    match host {
        Some(h) => part_for_host(file, h),
        None => {
            let hosts = hosts_of(&file);
            if hosts.is_empty() {
                return Ok(file);
            }
            let hosts: Vec<String> = hosts.into_iter().collect();
            Err(vec![error(
                None,
                "host",
                format!(
                    "this graph places its nodes on hosts {}: start one host's part with --host NAME",
                    hosts.join(", ")
                ),
            )])
        }
    }
}

/// `host`'s part of a graph that places nodes on hosts, as a graph of its own.
pub fn part_for_host(mut file: GraphFile, host: &str) -> Result<GraphFile, Vec<ValidationError>> {
    let mut errors = Vec::new();
    let hosts = hosts_of(&file);
    if hosts.is_empty() {
        return Err(vec![error(
            None,
            "host",
            format!("--host {host}: no node of this graph names a host"),
        )]);
    }
    if !hosts.contains(host) {
        errors.push(error(
            None,
            "host",
            format!(
                "--host {host}: the graph's hosts are {}",
                hosts.iter().cloned().collect::<Vec<_>>().join(", ")
            ),
        ));
    }
    for n in &file.nodes {
        match &n.host {
            None => errors.push(error(
                Some(&n.name),
                "host",
                "every node needs a host once one names a host".into(),
            )),
            Some(h) if !file.hosts.contains_key(h) => errors.push(error(
                Some(&n.name),
                "host",
                format!(
                    "host {h:?} has no [hosts.{h}] table (its bridge's listen / connect endpoints)"
                ),
            )),
            Some(_) => {}
        }
        if n.name == BRIDGE_NODE {
            errors.push(error(
                Some(&n.name),
                "name",
                format!("{BRIDGE_NODE:?} is the name of the node each host's part adds"),
            ));
        }
    }
    let mut publishers: BTreeMap<&str, BTreeSet<&str>> = BTreeMap::new();
    for n in &file.nodes {
        for t in &n.outputs {
            publishers
                .entry(t)
                .or_default()
                .insert(n.host.as_deref().unwrap_or_default());
        }
    }
    for (t, on) in &publishers {
        if on.len() > 1 {
            let on: Vec<&str> = on.iter().copied().collect();
            errors.push(error(
                None,
                "outputs",
                format!(
                    "topic {t} is published on hosts {}: one host per topic",
                    on.join(" and ")
                ),
            ));
        }
    }
    if file.bridge.is_none() {
        errors.push(error(
            None,
            "bridge",
            "a graph over hosts needs a [bridge] table with token_file (the link's shared secret, a 0600 file with the same token on every host)".into(),
        ));
    }
    for (name, spec) in &file.hosts {
        if spec.listen.is_empty() && spec.connect.is_empty() {
            errors.push(error(
                None,
                &format!("hosts.{name}"),
                "needs `listen` or `connect` endpoints".into(),
            ));
        }
    }
    if !errors.is_empty() {
        return Err(errors);
    }

    let crossing = crossing(&file, host);
    let local: BTreeSet<String> = file
        .nodes
        .iter()
        .filter(|n| n.host.as_deref() == Some(host))
        .map(|n| n.name.clone())
        .collect();
    let mut nodes: Vec<NodeSpec> = Vec::new();
    let mut independent = Vec::new();
    for mut n in std::mem::take(&mut file.nodes) {
        if n.host.as_deref() != Some(host) {
            continue;
        }
        let before = n.after.len();
        n.after.retain(|a| local.contains(a));
        if n.after.len() < before {
            n.after.push(BRIDGE_NODE.into());
        } else {
            independent.push(n.name.clone());
        }
        nodes.push(n);
    }
    if !crossing.outs.is_empty() || !crossing.ins.is_empty() {
        nodes.push(bridge_node(&file, host, &crossing, independent));
    }
    file.nodes = nodes;
    Ok(file)
}

fn bridge_node(file: &GraphFile, host: &str, c: &Crossing, after: Vec<String>) -> NodeSpec {
    let bridge = file.bridge.as_ref().expect("checked by part_for_host");
    let executable = bridge.executable.clone();
    let mut args = bridge.args.clone().unwrap_or_else(|| {
        ["demo", "--service", "bridge", "--"]
            .map(String::from)
            .to_vec()
    });
    let graph = file.graph.name.clone().unwrap_or_else(|| "graph".into());
    let spec = &file.hosts[host];
    let mut flag = |name: &str, value: &str| {
        args.push(format!("--{name}"));
        args.push(value.to_string());
    };
    flag("prefix", "{prefix}");
    flag("name", "{node}");
    flag("graph", &graph);
    flag("host", host);
    flag("token-file", &bridge.token_file);
    for p in &c.peers {
        flag("peer", p);
    }
    for e in &spec.listen {
        flag("listen", e);
    }
    for e in &spec.connect {
        flag("connect", e);
    }
    for t in &c.outs {
        flag("out", t);
    }
    for (t, from) in &c.ins {
        flag("in", &format!("{t}@{from}"));
    }
    // Placeholders are the template's: literal braces in endpoints would need escaping, and
    // endpoints have none.
    NodeSpec {
        name: BRIDGE_NODE.into(),
        host: Some(host.into()),
        executable,
        args,
        env: BTreeMap::new(),
        cwd: None,
        restart: Some(RestartPolicy::OnFailure),
        restart_delay_s: Some(0.2),
        restart_backoff: Some(1.0),
        restart_max_delay_s: None,
        max_restarts: Some(20),
        restart_window_s: Some(60.0),
        required: false,
        after,
        inputs: c.outs.iter().cloned().collect(),
        outputs: c.ins.keys().cloned().collect(),
        ready: Some(ReadySpec {
            log_line: Some(BRIDGE_READY.into()),
            // The other host may be started much later.
            timeout_s: Some(3600.0),
            ..ReadySpec::default()
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TWO: &str = r#"
[graph]
name = "demo"
[bridge]
token_file = "link.token"
[hosts.a]
listen = ["tcp/10.0.0.1:7447"]
[hosts.b]
connect = ["tcp/10.0.0.1:7447"]

[[node]]
name = "camera"
host = "a"
executable = "sketchgrasp"
inputs = ["sketch/query"]
outputs = ["camera/frame"]

[[node]]
name = "image-encoder"
host = "a"
executable = "sketchgrasp"
inputs = ["camera/frame"]
outputs = ["image/features"]

[[node]]
name = "detector"
host = "b"
executable = "sketchgrasp"
inputs = ["image/features", "sketch/query"]
outputs = ["grasp/outcome"]

[[node]]
name = "source"
host = "b"
executable = "sketchgrasp"
after = ["camera", "detector"]
inputs = ["grasp/outcome"]
outputs = ["sketch/query"]
"#;

    fn file(text: &str) -> GraphFile {
        toml::from_str(text).unwrap()
    }

    fn arg_after<'a>(n: &'a NodeSpec, flag: &str) -> Vec<&'a str> {
        n.args
            .windows(2)
            .filter(|w| w[0] == flag)
            .map(|w| w[1].as_str())
            .collect()
    }

    #[test]
    fn each_host_gets_its_nodes_and_a_bridge_for_what_crosses() {
        let a = part_for_host(file(TWO), "a").unwrap();
        let names: Vec<&str> = a.nodes.iter().map(|n| n.name.as_str()).collect();
        assert_eq!(names, ["camera", "image-encoder", "bridge"]);
        let bridge = &a.nodes[2];
        assert_eq!(arg_after(bridge, "--out"), ["image/features"]);
        assert_eq!(arg_after(bridge, "--in"), ["sketch/query@b"]);
        assert_eq!(arg_after(bridge, "--listen"), ["tcp/10.0.0.1:7447"]);
        assert_eq!(arg_after(bridge, "--peer"), ["b"]);
        assert_eq!(arg_after(bridge, "--token-file"), ["link.token"]);
        assert_eq!(bridge.executable, "sketchgrasp");
        assert_eq!(bridge.after, ["camera", "image-encoder"]);
        // camera/frame stays on host a: not bridged.
        assert_eq!(bridge.inputs, ["image/features"]);
        assert_eq!(bridge.outputs, ["sketch/query"]);

        let b = part_for_host(file(TWO), "b").unwrap();
        let source = b.nodes.iter().find(|n| n.name == "source").unwrap();
        assert_eq!(source.after, ["detector", "bridge"]);
        let bridge = b.nodes.iter().find(|n| n.name == "bridge").unwrap();
        assert_eq!(arg_after(bridge, "--in"), ["image/features@a"]);
        assert_eq!(arg_after(bridge, "--out"), ["sketch/query"]);
        assert_eq!(arg_after(bridge, "--connect"), ["tcp/10.0.0.1:7447"]);
        assert_eq!(bridge.after, ["detector"]);
    }

    #[test]
    fn placed_text_parses_with_every_node_on_its_host() {
        let text = "[graph]\nname = \"g\"\n\n[[node]]\nname = \"camera\"\nexecutable = \"x\"\n\n[[node]]\nname = \"det\"\nexecutable = \"x\"\n";
        let placed = place_nodes(text, |n| if n == "camera" { "a" } else { "b" })
            + &two_host_tables(
                "/opt/sg \"x\"",
                &["demo", "--service", "bridge", "--"],
                "/t/tok",
                "10.0.0.1",
                7447,
            );
        let f = file(&placed);
        assert_eq!(f.graph.name.as_deref(), Some("g"));
        let hosts: Vec<_> = f.nodes.iter().map(|n| n.host.clone().unwrap()).collect();
        assert_eq!(hosts, ["a", "b"]);
        assert_eq!(f.hosts["a"].listen, ["tcp/10.0.0.1:7447"]);
        assert_eq!(f.hosts["b"].connect, ["tcp/10.0.0.1:7447"]);
        let bridge = f.bridge.unwrap();
        assert_eq!(bridge.executable, "/opt/sg \"x\"");
        assert_eq!(bridge.token_file, "/t/tok");
    }

    #[test]
    fn mistakes_are_named() {
        let e = part_for_host(file(TWO), "c").unwrap_err();
        assert!(e[0].problem.to_string().contains("hosts are a, b"), "{e:?}");

        let e = part_for_host(
            file(&TWO.replace(
                "host = \"b\"\nexecutable = \"sketchgrasp\"\nafter",
                "executable = \"sketchgrasp\"\nafter",
            )),
            "a",
        )
        .unwrap_err();
        assert_eq!(e[0].node.as_deref(), Some("source"));

        let e = part_for_host(
            file(&TWO.replace("[hosts.b]\nconnect = [\"tcp/10.0.0.1:7447\"]", "")),
            "a",
        )
        .unwrap_err();
        assert!(
            e.iter()
                .any(|e| e.problem.to_string().contains("no [hosts.b] table")),
            "{e:?}"
        );

        let twice = TWO.replace(
            "outputs = [\"grasp/outcome\"]",
            "outputs = [\"grasp/outcome\", \"camera/frame\"]",
        );
        let e = part_for_host(file(&twice), "a").unwrap_err();
        assert!(
            e.iter()
                .any(|e| e.problem.to_string().contains("published on hosts a and b")),
            "{e:?}"
        );

        let e = part_for_host(
            file(&TWO.replace("[bridge]\ntoken_file = \"link.token\"", "")),
            "a",
        )
        .unwrap_err();
        assert!(
            e.iter()
                .any(|e| e.problem.to_string().contains("token_file")),
            "{e:?}"
        );

        let plain = "[[node]]\nname = \"x\"\nexecutable = \"sh\"\n";
        let e = part_for_host(file(plain), "a").unwrap_err();
        assert!(e[0]
            .problem
            .to_string()
            .contains("no node of this graph names a host"));
    }
}
