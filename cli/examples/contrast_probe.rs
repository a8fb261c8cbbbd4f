//! Probe: re-score each query's ROIs by how much more its sketch lights them up than the mean
//! sketch of every category does (category prototypes from train sketches).
//!
//! `cargo run --release -p sketchgrasp --example contrast_probe -- MODEL DATA IMAGE_SET SPLIT
//! PROTOS_PER_CATEGORY TOP_N`

use anyhow::Context;
use sketchgrasp_detector::decode::{decode_grasps, softmax};
use sketchgrasp_detector::Network;
use sketchgrasp_model::grasp::Grasp;
use sketchgrasp_sketch::{Sketch, Stroke};
use sketchgrasp_world::eval::{EvalSet, Query};
use sketchgrasp_world::{generate_sketch, Category, SketchSplit};

fn sketch_of(strokes: &[Vec<[f32; 2]>]) -> Sketch {
    Sketch::new(strokes.iter().map(|s| Stroke::new(s.clone())).collect())
}

struct Scored {
    boxes: Vec<sketchgrasp_detector::boxes::BoxXyxy>,
    fg_dist: Vec<Vec<f32>>,
    deltas: Vec<f32>,
    p_query: Vec<f32>,
    p_protos: Vec<Vec<f32>>,
    seen: (usize, usize),
    frame: (usize, usize),
}

/// An image's id, its Fc, the size the network ran at and the image's.
type Encoded = (
    String,
    sketchgrasp_model::Tensor,
    (usize, usize),
    (usize, usize),
);

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let net = Network::load(a[1].as_ref())?;
    let (set, _) = EvalSet::load(a[2].as_ref(), &a[3], SketchSplit::from_name(&a[4]).unwrap())?;
    let per_cat: u64 = a[5].parse()?;
    let top_n: usize = a[6].parse()?;
    let head = net.head();
    let k = net.config().roi_head.num_classes;
    // Prototypes: the mean Fs of train sketches per category.
    let mut protos = Vec::new();
    for c in Category::ALL {
        let mut mean = Vec::new();
        for i in 0..per_cat {
            let fs = net.encode_sketch(&sketch_of(&generate_sketch(c, SketchSplit::Train, i)))?;
            if mean.is_empty() {
                mean = vec![0.0f32; fs.len()];
            }
            for (m, v) in mean.iter_mut().zip(&fs) {
                *m += v / per_cat as f32;
            }
        }
        protos.push(net.fold_query(&mean)?);
    }
    let mut cached: Option<Encoded> = None;
    let mut all = Vec::new();
    let fg = |logits: &[f32]| -> Vec<f32> {
        logits
            .chunks_exact(k)
            .map(|l| 1.0 - softmax(l)[0])
            .collect()
    };
    let n_q = set.num_queries();
    set.evaluate(|q: &Query| -> anyhow::Result<Vec<Grasp>> {
        if cached.as_ref().is_none_or(|c| c.0 != q.image_id) {
            let img = image::open(&q.image_path)?.to_rgb8();
            let (w, h) = (img.width() as usize, img.height() as usize);
            let (fc, seen) = net.encode_frame_single(img.as_raw(), w, h)?;
            cached = Some((q.image_id.to_string(), fc, seen, (w, h)));
        }
        let (_, fc, seen, frame) = cached.as_ref().unwrap();
        let fq = net.fold_query(&net.encode_sketch(&sketch_of(q.sketch))?)?;
        let rpn = head.rpn_forward(fc.view(), &fq)?;
        let props = head.proposals(&rpn);
        let feats = head.roi_features(fc.view(), &fq, &props.boxes)?;
        let roi = head.roi_predict(&feats, props.boxes.len());
        let p = fg(&roi.class_logits);
        let mut order: Vec<usize> = (0..p.len()).collect();
        order.sort_by(|&x, &y| p[y].total_cmp(&p[x]));
        order.truncate(top_n);
        let boxes: Vec<_> = order.iter().map(|&i| props.boxes[i]).collect();
        let mut p_protos = Vec::new();
        for pq in &protos {
            let f = head.roi_features(fc.view(), pq, &boxes).context("proto")?;
            p_protos.push(fg(&head.roi_predict(&f, boxes.len()).class_logits));
        }
        let fg_dist = order
            .iter()
            .map(|&i| softmax(&roi.class_logits[i * k..(i + 1) * k]))
            .collect();
        let deltas = order
            .iter()
            .flat_map(|&i| roi.box_deltas[i * 4 * k..(i + 1) * 4 * k].to_vec())
            .collect();
        all.push(Scored {
            boxes,
            fg_dist,
            deltas,
            p_query: order.iter().map(|&i| p[i]).collect(),
            p_protos,
            seen: *seen,
            frame: *frame,
        });
        if all.len() % 100 == 0 {
            eprintln!("{} / {n_q}", all.len());
        }
        Ok(Vec::new())
    })?;
    let cfg = &net.config().roi_head;
    for mode in ["share", "margin"] {
        for alpha in [0.0f32, 0.25, 0.5, 1.0, 2.0] {
            let mut idx = 0;
            let (m, _) = set.evaluate(|_q: &Query| -> anyhow::Result<Vec<Grasp>> {
                let s = &all[idx];
                idx += 1;
                let n = s.boxes.len();
                let mut logits = Vec::with_capacity(n * k);
                for i in 0..n {
                    let pq = s.p_query[i];
                    let sum: f32 = s.p_protos.iter().map(|p| p[i]).sum();
                    let max = s.p_protos.iter().map(|p| p[i]).fold(0.0f32, f32::max);
                    let score = match mode {
                        "share" => pq * (pq / (sum + 1e-6)).powf(alpha),
                        _ => (pq - alpha * (sum - max) / 7.0).max(1e-6),
                    }
                    .clamp(1e-6, 1.0 - 1e-6);
                    let d = &s.fg_dist[i];
                    let fg_sum: f32 = d[1..].iter().sum();
                    logits.push((1.0 - score).ln());
                    for c in 1..k {
                        logits.push((score * d[c] / fg_sum).max(1e-30).ln());
                    }
                }
                let g = decode_grasps(
                    cfg,
                    &s.boxes,
                    &logits,
                    &s.deltas,
                    s.seen.0 as f32,
                    s.seen.1 as f32,
                    10,
                );
                Ok(g.iter()
                    .map(|g| sketchgrasp_detector::resize::to_frame(g, s.seen, s.frame))
                    .collect())
            })?;
            println!(
                "{mode} alpha {alpha}: R@1 {:.1} R@3 {:.1} R@5 {:.1}",
                100.0 * m.recall[0],
                100.0 * m.recall[1],
                100.0 * m.recall[2]
            );
        }
    }
    Ok(())
}
