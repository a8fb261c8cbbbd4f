//! The stroke graph of the handwritten fixtures, computed by hand.

use sketchgrasp_sketch::formats::Format;
use sketchgrasp_sketch::{load_file, preprocess, PreprocessConfig, Selector, Sketch, Stroke};
use std::path::PathBuf;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn simplified(key: &str) -> Sketch {
    let file = load_file(&fixture("simplified.ndjson"), Format::QuickDrawSimplified).unwrap();
    file.select(&Selector::Key(key.into())).unwrap().clone()
}

#[test]
fn knife_graph_by_hand() {
    // Blade outline (a closed 120×20 box) then the tip; the drawing spans x 0..255, y 40..60, so it
    // moves up by 40 and keeps scale 1. RDP ε = 2 keeps every corner (box corners are ≈ 19.7 off
    // their chords, the tip 135).
    let g = preprocess(&simplified("1002"), &PreprocessConfig::default()).unwrap();
    let (a, b) = (120.0 / 255.0, 20.0 / 255.0);
    assert_eq!(
        g.nodes,
        vec![
            [0.0, 0.0],
            [a, 0.0],
            [a, b],
            [0.0, b],
            [0.0, 0.0],
            [a, 0.0],
            [1.0, 10.0 / 255.0],
            [a, b]
        ]
    );
    assert_eq!(g.stroke_ids, vec![0, 0, 0, 0, 0, 1, 1, 1]);
    assert_eq!(
        g.edges,
        vec![
            [0, 1],
            [1, 0],
            [1, 2],
            [2, 1],
            [2, 3],
            [3, 2],
            [3, 4],
            [4, 3],
            [5, 6],
            [6, 5],
            [6, 7],
            [7, 6]
        ]
    );
    // No edge joins the strokes, even where they touch (node 4 and 5 are the same point).
    let nb = g.neighbours();
    assert_eq!(nb.of(4), &[4, 3]);
    assert_eq!(nb.of(5), &[5, 6]);
}

#[test]
fn apple_dot_is_a_lonely_node_and_rdp_thins_the_outline() {
    let sketch = simplified("1003");
    let g = preprocess(&sketch, &PreprocessConfig::default()).unwrap();
    let last = g.num_nodes() - 1;
    assert_eq!(g.stroke_ids[last], 3);
    // The apple spans 0..240 × 0..250: the dot at (200, 200) lands at 200 / 250.
    assert!(
        g.nodes[last].iter().all(|v| (v - 0.8).abs() < 1e-6),
        "{:?}",
        g.nodes[last]
    );
    assert_eq!(g.neighbours().of(last), &[last as u32]);
    assert_eq!(g.num_strokes(), 4);
    let all = preprocess(
        &sketch,
        &PreprocessConfig {
            rdp_epsilon: 0.0,
            max_nodes: 1000,
        },
    )
    .unwrap();
    assert_eq!(all.num_nodes(), sketch.num_points());
    let coarse = preprocess(
        &sketch,
        &PreprocessConfig {
            rdp_epsilon: 30.0,
            max_nodes: 1000,
        },
    )
    .unwrap();
    assert!(coarse.num_nodes() < g.num_nodes() && g.num_nodes() <= all.num_nodes());
}

#[test]
fn cup_stroke_json_counts() {
    let file = load_file(&fixture("cup.json"), Format::Auto).unwrap();
    let g = preprocess(
        &file.sketches[0],
        &PreprocessConfig {
            rdp_epsilon: 0.0,
            max_nodes: 256,
        },
    )
    .unwrap();
    assert_eq!(g.num_nodes(), 6 + 2 + 5);
    assert_eq!(g.edges.len(), 2 * (5 + 1 + 4));
    // Pixels 40..210 × 60..220: the longer side (170) becomes [0, 1].
    let max_x = g.nodes.iter().map(|p| p[0]).fold(0.0, f32::max);
    let max_y = g.nodes.iter().map(|p| p[1]).fold(0.0, f32::max);
    assert_eq!(max_x, 1.0);
    assert!((max_y - 160.0 / 170.0).abs() < 1e-6);
}

#[test]
fn the_cap_gives_exactly_n_s_nodes_in_range() {
    // A zig-zag of 2,000 points every RDP pass keeps.
    let zig: Vec<[f32; 2]> = (0..2000)
        .map(|i| [i as f32, (i % 2) as f32 * 50.0])
        .collect();
    let sketch = Sketch::new(vec![
        Stroke::new(zig),
        Stroke::new(vec![[5.0, 5.0], [9.0, 40.0]]),
    ]);
    let g = preprocess(&sketch, &PreprocessConfig::default()).unwrap();
    assert_eq!(g.num_nodes(), 256);
    assert!(g.nodes.iter().flatten().all(|v| (0.0..=1.0).contains(v)));
    // Both strokes keep their endpoints.
    assert_eq!(g.nodes[0], [0.0, 0.0]);
    assert_eq!(g.stroke_ids[254..], [1, 1]);
}
