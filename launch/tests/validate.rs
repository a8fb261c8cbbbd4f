//! Validation: every bad graph file is rejected before anything starts, with an error that
//! names the node and the field.

use std::os::unix::fs::PermissionsExt;
use std::path::Path;

use sketchgrasp_launch::{
    Plan, PlanContext, PlanError, Problem, ReadyCondition, RestartPolicy, ValidationError,
};

/// A temp dir holding an executable script `tool` (and nothing on the launcher/PATH search).
fn setup() -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("temp dir");
    let tool = dir.path().join("tool");
    std::fs::write(&tool, "#!/bin/sh\nexit 0\n").expect("write tool");
    std::fs::set_permissions(&tool, std::fs::Permissions::from_mode(0o755)).expect("chmod");
    std::fs::write(dir.path().join("plain.txt"), "not a program").expect("write plain");
    dir
}

fn ctx(dir: &Path) -> PlanContext {
    PlanContext {
        origin: "test.toml".into(),
        graph_dir: dir.to_path_buf(),
        launcher_dir: Some(dir.to_path_buf()),
        path: None,
    }
}

fn errors(text: &str) -> Vec<ValidationError> {
    let dir = setup();
    match Plan::parse(text, &ctx(dir.path())) {
        Ok(plan) => panic!("expected errors, got a plan: {plan:?}"),
        Err(e @ PlanError::Read { .. }) => panic!("unexpected read error {e}"),
        Err(e) => {
            eprintln!("{e}");
            e.errors().to_vec()
        }
    }
}

/// The single error of `text`, checked to name `node` and `field`.
fn single(text: &str, node: Option<&str>, field: &str) -> ValidationError {
    let errs = errors(text);
    assert_eq!(errs.len(), 1, "expected one error, got {errs:#?}");
    let e = errs.into_iter().next().unwrap();
    assert_eq!(e.node.as_deref(), node, "wrong node in {e}");
    assert_eq!(e.field, field, "wrong field in {e}");
    assert!(e.location.is_some(), "no location in {e}");
    e
}

/// For each `(from, to, node, field)`: [`GOOD`] with `from` replaced by `to` has the single
/// error naming `node` and `field`.
fn each_single(cases: &[(&str, &str, Option<&str>, &str)]) {
    for (from, to, node, field) in cases {
        single(&GOOD.replace(from, to), *node, field);
    }
}

const GOOD: &str = r#"
[graph]
name = "demo"
prefix = "sg_test_"
external_inputs = ["sketch/query"]

[[node]]
name = "camera"
executable = "tool"
args = ["--prefix", "{prefix}", "--name", "{node}"]
outputs = ["camera/frame"]
restart = "on-failure"
restart_delay_s = 0.1

[[node]]
name = "image-encoder"
executable = "./tool"
after = ["camera"]
inputs = ["camera/frame"]
outputs = ["image/features"]
ready = { log_line = "ready", timeout_s = 2.0 }

[[node]]
name = "detector"
executable = "tool"
after = ["image-encoder"]
inputs = ["image/features", "sketch/query"]
required = true
"#;

#[test]
fn a_good_graph_becomes_a_plan_in_start_order() {
    let dir = setup();
    // Reorder the nodes in the file: start order must still follow `after`.
    let text = GOOD.replace("name = \"detector\"", "name = \"det\"");
    let plan = Plan::parse(&text, &ctx(dir.path())).expect("valid");
    let names: Vec<_> = plan.nodes.iter().map(|n| n.name.as_str()).collect();
    assert_eq!(names, ["camera", "image-encoder", "det"]);
    let cam = plan.node("camera").unwrap();
    assert_eq!(cam.executable, dir.path().join("tool"));
    assert_eq!(cam.restart.policy, RestartPolicy::OnFailure);
    assert_eq!(
        plan.node("image-encoder").unwrap().ready,
        ReadyCondition::LogLine("ready".into())
    );
    assert!(plan.node("det").unwrap().required);
}

#[test]
fn start_order_follows_after_even_against_file_order() {
    let dir = setup();
    let text = r#"
[[node]]
name = "b"
executable = "tool"
after = ["a"]
[[node]]
name = "a"
executable = "tool"
"#;
    let plan = Plan::parse(text, &ctx(dir.path())).expect("valid");
    let names: Vec<_> = plan.nodes.iter().map(|n| n.name.as_str()).collect();
    assert_eq!(names, ["a", "b"]);
}

#[test]
fn unknown_variant_names_node_and_field() {
    let text = GOOD.replace("restart = \"on-failure\"", "restart = \"sometimes\"");
    let e = single(&text, Some("camera"), "restart");
    assert!(
        matches!(&e.problem, Problem::Syntax(m) if m.contains("sometimes")),
        "{e}"
    );
    let shown = e.to_string();
    assert!(
        shown.contains("node \"camera\": field \"restart\""),
        "{shown}"
    );
}

#[test]
fn unknown_field_in_a_node() {
    let text = GOOD.replace("required = true", "required = true\nrestrat = \"always\"");
    let e = single(&text, Some("detector"), "restrat");
    assert!(
        matches!(&e.problem, Problem::Syntax(m) if m.contains("unknown field")),
        "{e}"
    );
}

#[test]
fn unknown_field_in_graph_and_in_ready() {
    each_single(&[
        (
            "name = \"demo\"",
            "name = \"demo\"\nprefx = \"x\"",
            None,
            "graph.prefx",
        ),
        (
            "timeout_s = 2.0",
            "timeout = 2.0",
            Some("image-encoder"),
            "ready.timeout",
        ),
    ]);
}

#[test]
fn wrong_type_names_node_and_field() {
    let text = GOOD.replace("required = true", "required = \"yes\"");
    single(&text, Some("detector"), "required");
}

#[test]
fn missing_executable_names_the_node() {
    let text = GOOD.replace("executable = \"./tool\"\n", "");
    let errs = errors(&text);
    assert_eq!(errs.len(), 1, "{errs:#?}");
    assert_eq!(errs[0].node.as_deref(), Some("image-encoder"));
    assert!(
        matches!(&errs[0].problem, Problem::Syntax(m) if m.contains("executable")),
        "{}",
        errs[0]
    );
}

#[test]
fn toml_syntax_error_has_a_location() {
    let errs = errors("[[node]\nname = 1");
    assert_eq!(errs.len(), 1);
    assert!(errs[0].location.is_some(), "{}", errs[0]);
}

#[test]
fn unknown_executable() {
    let text = GOOD.replace(
        "executable = \"tool\"\nargs",
        "executable = \"no-such-tool\"\nargs",
    );
    let e = single(&text, Some("camera"), "executable");
    assert!(
        matches!(&e.problem, Problem::ExecutableNotFound { name, .. } if name == "no-such-tool"),
        "{e}"
    );
    let text = GOOD.replace("executable = \"./tool\"", "executable = \"./plain.txt\"");
    let e = single(&text, Some("image-encoder"), "executable");
    assert!(matches!(&e.problem, Problem::NotExecutable { .. }), "{e}");
}

#[test]
fn search_path_and_path_resolve_bare_names() {
    let dir = setup();
    let bin = dir.path().join("bin");
    std::fs::create_dir(&bin).unwrap();
    let tool = bin.join("other");
    std::fs::write(&tool, "#!/bin/sh\n").unwrap();
    std::fs::set_permissions(&tool, std::fs::Permissions::from_mode(0o755)).unwrap();
    let text = "[graph]\nsearch_path = [\"bin\"]\n[[node]]\nname = \"a\"\nexecutable = \"other\"\n";
    let plan = Plan::parse(text, &ctx(dir.path())).expect("found through search_path");
    assert_eq!(
        plan.nodes[0].executable,
        dir.path().join("bin").join("other")
    );
    let mut c = ctx(dir.path());
    c.path = Some(bin.into_os_string());
    let text = "[[node]]\nname = \"a\"\nexecutable = \"other\"\n";
    let plan = Plan::parse(text, &c).expect("found through PATH");
    assert_eq!(
        plan.nodes[0].executable,
        dir.path().join("bin").join("other")
    );
}

#[test]
fn unknown_node_in_after() {
    let text = GOOD.replace("after = [\"image-encoder\"]", "after = [\"image-encodr\"]");
    let e = single(&text, Some("detector"), "after");
    assert_eq!(e.problem, Problem::UnknownNode("image-encodr".into()));
}

#[test]
fn start_order_cycle() {
    let text = GOOD.replace(
        "name = \"camera\"\nexecutable = \"tool\"",
        "name = \"camera\"\nexecutable = \"tool\"\nafter = [\"detector\"]",
    );
    let errs = errors(&text);
    assert_eq!(errs.len(), 1, "{errs:#?}");
    match &errs[0].problem {
        Problem::Cycle(path) => {
            assert_eq!(path.first(), path.last());
            for n in ["camera", "image-encoder", "detector"] {
                assert!(path.iter().any(|p| p == n), "{n} missing from {path:?}");
            }
        }
        other => panic!("expected a cycle, got {other:?}"),
    }
    assert_eq!(errs[0].field, "after");
    let self_dep = GOOD.replace("after = [\"camera\"]", "after = [\"image-encoder\"]");
    assert_eq!(
        single(&self_dep, Some("image-encoder"), "after").problem,
        Problem::SelfDependency
    );
}

#[test]
fn dangling_input() {
    let text = GOOD.replace("external_inputs = [\"sketch/query\"]", "");
    let e = single(&text, Some("detector"), "inputs");
    assert_eq!(e.problem, Problem::DanglingInput("sketch/query".into()));
}

#[test]
fn data_cycles_through_services_are_allowed() {
    let dir = setup();
    let text = r#"
[[node]]
name = "a"
executable = "tool"
inputs = ["b/out"]
outputs = ["a/out"]
[[node]]
name = "b"
executable = "tool"
inputs = ["a/out"]
outputs = ["b/out"]
"#;
    Plan::parse(text, &ctx(dir.path())).expect("a service loop does not block a start");
}

#[test]
fn duplicate_and_malformed_names() {
    let text = GOOD.replace("name = \"detector\"", "name = \"camera\"");
    let errs = errors(&text);
    assert!(
        errs.iter().any(|e| e.node.as_deref() == Some("camera")
            && e.field == "name"
            && matches!(e.problem, Problem::DuplicateNode { first_line } if first_line > 0)),
        "{errs:#?}"
    );
    let text = GOOD.replace("name = \"detector\"", "name = \"grasp detector\"");
    let e = single(&text, Some("grasp detector"), "name");
    assert!(matches!(e.problem, Problem::BadNodeName(_)));
}

#[test]
fn inconsistent_restart_fields() {
    // Tuning without a policy.
    let text = GOOD.replace("required = true", "required = true\nmax_restarts = 3");
    let e = single(&text, Some("detector"), "max_restarts");
    assert!(e.to_string().contains("never"), "{e}");
    // Each a bad value of the camera's restart tuning.
    for (to, field) in [
        ("restart_delay_s = -1.0", "restart_delay_s"),
        (
            "restart_delay_s = 0.1\nrestart_backoff = 0.5",
            "restart_backoff",
        ),
        (
            "restart_delay_s = 5.0\nrestart_max_delay_s = 1.0",
            "restart_max_delay_s",
        ),
        (
            "restart_delay_s = 0.1\nrestart_window_s = 0.0",
            "restart_window_s",
        ),
        ("restart_delay_s = 0.1\nmax_restarts = 0", "max_restarts"),
    ] {
        single(
            &GOOD.replace("restart_delay_s = 0.1", to),
            Some("camera"),
            field,
        );
    }
}

#[test]
fn contradictory_ready_conditions() {
    let encoder = Some("image-encoder");
    each_single(&[
        (
            "log_line = \"ready\",",
            "log_line = \"ready\", file_exists = \"x\",",
            encoder,
            "ready",
        ),
        (
            "log_line = \"ready\", timeout_s = 2.0",
            "log_line = \"ready\", timeout_s = -2.0",
            encoder,
            "ready.timeout_s",
        ),
        (
            "log_line = \"ready\", timeout_s = 2.0",
            "process_started = false",
            encoder,
            "ready.process_started",
        ),
    ]);
}

#[test]
fn unknown_placeholder_and_bad_prefix() {
    let text = GOOD.replace("\"{prefix}\", \"--name\"", "\"{prefx}\", \"--name\"");
    let e = single(&text, Some("camera"), "args");
    assert_eq!(e.problem, Problem::UnknownPlaceholder("prefx".into()));
    let text = GOOD.replace("prefix = \"sg_test_\"", "prefix = \"bad/prefix\"");
    single(&text, None, "graph.prefix");
}

#[test]
fn all_problems_are_reported_at_once() {
    let text = GOOD
        .replace(
            "executable = \"tool\"\nargs",
            "executable = \"missing\"\nargs",
        )
        .replace("after = [\"image-encoder\"]", "after = [\"ghost\"]")
        .replace("external_inputs = [\"sketch/query\"]", "");
    let errs = errors(&text);
    assert_eq!(errs.len(), 3, "{errs:#?}");
}

#[test]
fn empty_graph_and_unreadable_file() {
    let errs = errors("[graph]\nname = \"x\"\n");
    assert_eq!(errs.len(), 1);
    match Plan::from_file("/nonexistent-dir/graph.toml") {
        Err(PlanError::Read { .. }) => {}
        other => panic!("expected a read error, got {other:?}"),
    }
}

/// The shipped graph files need only what the README's build makes: the `sketchgrasp` binary
/// (each service through `sketchgrasp demo --service NAME -- ARGS`), no per-service binaries.
#[test]
fn the_shipped_graph_files_run_every_service_through_the_sketchgrasp_binary() {
    let dir = tempfile::tempdir().expect("temp dir");
    let exe = dir.path().join("sketchgrasp");
    std::fs::write(&exe, "#!/bin/sh\nexit 0\n").expect("write");
    std::fs::set_permissions(&exe, std::fs::Permissions::from_mode(0o755)).expect("chmod");
    for file in ["demo.toml", "robot.toml", "station.toml"] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(file);
        let text = std::fs::read_to_string(&path).expect("read the graph file");
        let context = PlanContext {
            origin: file.into(),
            graph_dir: path.parent().unwrap().to_path_buf(),
            launcher_dir: Some(dir.path().to_path_buf()),
            path: None,
        };
        let plan = Plan::parse(&text, &context);
        assert!(plan.is_ok(), "{file}: {:?}", plan.err());
    }
    // The two-host file: each host's part, with its bridge.
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("two-hosts.toml");
    let text = std::fs::read_to_string(&path).expect("read the graph file");
    let context = PlanContext {
        origin: "two-hosts.toml".into(),
        graph_dir: path.parent().unwrap().to_path_buf(),
        launcher_dir: Some(dir.path().to_path_buf()),
        path: None,
    };
    let err = Plan::parse(&text, &context).unwrap_err().to_string();
    assert!(
        err.contains("start one host's part with --host NAME"),
        "{err}"
    );
    for (host, nodes) in [
        ("a", vec!["camera", "image-encoder", "bridge"]),
        (
            "b",
            vec![
                "sketch-encoder",
                "grasp-detector",
                "grasp-executor",
                "bridge",
                "sketch-source",
            ],
        ),
    ] {
        let plan = Plan::parse_for_host(&text, &context, Some(host))
            .unwrap_or_else(|e| panic!("host {host}: {e}"));
        let names: Vec<&str> = plan.nodes.iter().map(|n| n.name.as_str()).collect();
        assert_eq!(names, nodes, "host {host}");
    }
}
