//! The folded fast head against the literal one, proposals from planted RPN maps, and the shapes of
//! every stage at 640×480 and 1280×720.

mod common;

use common::small_config;
use rand::{Rng, SeedableRng};
use sketchgrasp_detector::boxes::BoxXyxy;
use sketchgrasp_detector::head::{random_head_tensors, GraspHead, RpnMaps};
use sketchgrasp_detector::{reference, Detection, FoldedQuery, Network};
use sketchgrasp_model::config::{ModelConfig, TrunkConfig};
use sketchgrasp_model::{NamedTensor, Nhwc, Tensor, Weights};

fn random_vec(rng: &mut impl Rng, n: usize, scale: f32) -> Vec<f32> {
    (0..n)
        .map(|_| scale * rng.random_range(-1.0f32..1.0))
        .collect()
}

fn assert_close(a: &[f32], b: &[f32], tol: f32, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= tol * scale,
            "{what}: element {i}: {x} vs {y} (max |ref| {scale})"
        );
    }
}

/// A head built from `tensors`, a random Fc (h × w) and Fs drawn from `seed`, and the staged
/// detection (top 20) of that query on that map.
struct Staged {
    head: GraspHead,
    fc: Vec<f32>,
    fs: Vec<f32>,
    fc_t: Tensor,
    q: FoldedQuery,
    det: Detection,
}

fn staged(cfg: &ModelConfig, tensors: &[NamedTensor], seed: u64, h: usize, w: usize) -> Staged {
    let head = GraspHead::new(
        cfg,
        &mut Weights::from_tensors("t", tensors.to_vec()).unwrap(),
    )
    .unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let c = cfg.feature_channels();
    let fc = random_vec(&mut rng, h * w * c, 1.0);
    let fs = random_vec(&mut rng, c, 2.0);
    let fc_t = Tensor::from_vec(Nhwc::new(1, h, w, c), fc.clone()).unwrap();
    let q = head.fold_query(&fs).unwrap();
    let det = head.detect_staged(fc_t.view(), &q, 20).unwrap();
    Staged {
        head,
        fc,
        fs,
        fc_t,
        q,
        det,
    }
}

#[test]
fn folded_head_equals_the_literal_computation() {
    folded_head_equals_the_literal_computation_for(small_config());
    // 16 channels in and 24 out: the RPN conv runs by Winograd.
    let mut cfg = small_config();
    cfg.rpn.mid_channels = 24;
    folded_head_equals_the_literal_computation_for(cfg);
}

fn folded_head_equals_the_literal_computation_for(cfg: ModelConfig) {
    let tensors = random_head_tensors(&cfg, 11).unwrap();
    // Larger score/delta weights than the default init so that the comparison is not trivially ~0.
    let tensors: Vec<_> = tensors
        .into_iter()
        .map(|mut t| {
            if t.name.contains("cls") || t.name.contains("bbox_pred.weight") {
                t.data.iter_mut().for_each(|v| *v *= 30.0);
            }
            t
        })
        .collect();
    let (h, w) = (5, 7);
    let Staged {
        head, fc, fs, det, ..
    } = staged(&cfg, &tensors, 12, h, w);

    let f = reference::fused_map(&tensors, &fc, &fs);
    let rpn_ref = reference::rpn_forward(&cfg, &tensors, &f, h, w);
    assert_close(&det.rpn.objectness, &rpn_ref.objectness, 1e-4, "objectness");
    assert_close(&det.rpn.deltas, &rpn_ref.deltas, 1e-4, "rpn deltas");
    assert!(!det.proposals.boxes.is_empty());

    let roi_ref = reference::roi_head(&cfg, &tensors, &f, h, w, &det.proposals.boxes);
    assert_close(
        &det.roi.class_logits,
        &roi_ref.class_logits,
        1e-4,
        "class logits",
    );
    assert_close(&det.roi.box_deltas, &roi_ref.box_deltas, 1e-4, "roi deltas");
    let spread = roi_ref
        .class_logits
        .iter()
        .fold(0.0f32, |m, v| m.max(v.abs()));
    assert!(
        spread > 1e-3,
        "the reference logits are not trivially zero: {spread}"
    );

    // Decoding the reference outputs gives the same grasps.
    let grasps_ref = head.decode(&det.proposals, &roi_ref, h, w, 20);
    assert_eq!(grasps_ref.len(), det.grasps.len());
    for (a, b) in det.grasps.iter().zip(&grasps_ref) {
        assert!(
            (a.x - b.x).abs() < 1e-2 && (a.w - b.w).abs() < 1e-2 && a.theta_deg == b.theta_deg,
            "{a:?} vs {b:?}"
        );
    }
}

#[test]
fn proposals_from_planted_rpn_maps() {
    let mut cfg = small_config();
    cfg.rpn.pre_nms_top_n = 4;
    let head = GraspHead::random(&cfg, 3).unwrap();
    let (h, w, a) = (4, 6, cfg.rpn.num_anchors());
    let mut objectness = vec![-10.0; h * w * a];
    let deltas = vec![0.0; h * w * 4 * a];
    // Anchor 7 (ratio 1, scale 8: 128×128) at cell (ix 2, iy 1), centre (39.5, 23.5).
    objectness[(w + 2) * a + 7] = 5.0;
    // Its neighbour one cell right: IoU (112/144) > 0.7 → suppressed.
    objectness[(w + 3) * a + 7] = 4.0;
    // Ratio 1, scale 2 (32×32) at cell (ix 4, iy 2), centre (71.5, 39.5): kept.
    objectness[(2 * w + 4) * a + 5] = 3.0;
    // A fourth anchor passes pre-NMS top-4; a fifth does not (pre_nms_top_n = 4).
    objectness[(3 * w + 5) * a + 5] = 2.0;
    objectness[5] = 1.0;
    let maps = RpnMaps {
        h,
        w,
        objectness,
        deltas,
    };
    let p = head.proposals(&maps);
    let (iw, ih) = (96.0, 64.0);
    let expected = [
        BoxXyxy::new(-24.5, -40.5, 103.5, 87.5).clip(iw, ih),
        BoxXyxy::new(55.5, 23.5, 87.5, 55.5),
        BoxXyxy::new(71.5, 39.5, 103.5, 71.5).clip(iw, ih),
    ];
    assert_eq!(p.boxes, expected);
    let sig = |l: f32| 1.0 / (1.0 + (-l).exp());
    assert_eq!(p.scores, vec![sig(5.0), sig(3.0), sig(2.0)]);

    let mut cfg2 = cfg.clone();
    cfg2.rpn.post_nms_top_n = 1;
    let head2 = GraspHead::random(&cfg2, 3).unwrap();
    assert_eq!(head2.proposals(&maps).boxes, expected[..1].to_vec());
}

#[test]
fn every_stage_has_the_right_shape_at_640x480_and_1280x720() {
    let cfg = ModelConfig::paper();
    let net = Network::random(&cfg, 5).unwrap();
    let sketch = sketchgrasp_sketch::Sketch::new(vec![
        sketchgrasp_sketch::Stroke::new(vec![[0.0, 0.0], [100.0, 30.0], [200.0, 0.0]]),
        sketchgrasp_sketch::Stroke::new(vec![[50.0, 50.0], [60.0, 90.0]]),
    ]);
    let fs = net.encode_sketch(&sketch).unwrap();
    assert_eq!(fs.len(), 1024);
    let q = net.fold_query(&fs).unwrap();
    let (a, k, p, r) = (15, 19, 7, 256);
    for (width, height) in [(640usize, 480usize), (1280, 720)] {
        let rgb: Vec<u8> = (0..width * height * 3)
            .map(|i| (i * 7 % 251) as u8)
            .collect();
        let fc = net.encode_image(&rgb, width, height).unwrap();
        let (fh, fw) = (height / 16, width / 16);
        assert_eq!(fc.shape(), Nhwc::new(1, fh, fw, 1024));
        let head = net.head();
        let rpn = head.rpn_forward(fc.view(), &q).unwrap();
        assert_eq!((rpn.h, rpn.w), (fh, fw));
        assert_eq!(rpn.objectness.len(), fh * fw * a);
        assert_eq!(rpn.deltas.len(), fh * fw * 4 * a);
        let props = head.proposals(&rpn);
        let n = props.boxes.len();
        assert!(n > 0 && n <= 300, "{n} proposals");
        assert!(props
            .boxes
            .iter()
            .all(|b| b.x1 >= 0.0 && b.y1 >= 0.0 && b.x2 <= width as f32 && b.y2 <= height as f32));
        let reduced = head.roi_reduce(fc.view(), &q).unwrap();
        assert_eq!(reduced.len(), fh * fw * r);
        let feats = head.roi_align(&reduced, fh, fw, &props.boxes).unwrap();
        assert_eq!(feats.len(), n * p * p * r);
        let roi = head.roi_predict(&feats, n);
        assert_eq!(
            (roi.class_logits.len(), roi.box_deltas.len()),
            (n * k, n * 4 * k)
        );
        let grasps = head.decode(&props, &roi, fh, fw, 10);
        assert!(grasps.len() <= 10);
        assert!(grasps.windows(2).all(|g| g[0].score >= g[1].score));
        assert!(grasps
            .iter()
            .all(|g| g.theta_deg >= 0.0 && g.theta_deg < 180.0 && g.score.is_finite()));
        assert_eq!(net.detect(fc.view(), &q, 10).unwrap(), grasps);
    }
}

#[test]
fn folded_layer4_head_equals_the_literal_computation() {
    use sketchgrasp_model::config::{BlockKind, RoiHeadKind};
    let mut basic = small_config();
    basic.roi_head.kind = RoiHeadKind::Layer4;
    let mut bottleneck = basic.clone();
    bottleneck.trunk = TrunkConfig {
        block: BlockKind::Bottleneck,
        layers: [1, 1, 1],
        base_width: 2,
        output_stride: 16,
        batch_norm: Default::default(),
    };
    for cfg in [basic, bottleneck] {
        let mut tensors = random_head_tensors(&cfg, 21).unwrap();
        for t in tensors.iter_mut() {
            if t.name.contains("cls_score") || t.name.contains("bbox_pred.weight") {
                t.data.iter_mut().for_each(|v| *v *= 30.0);
            }
        }
        let (h, w) = (4, 6);
        let Staged {
            head,
            fc,
            fs,
            fc_t,
            q,
            det,
        } = staged(&cfg, &tensors, 22, h, w);
        assert!(!det.proposals.boxes.is_empty());
        assert!(
            head.roi_reduce(fc_t.view(), &q).is_err(),
            "the light-only stage refuses layer4"
        );
        let f = reference::fused_map(&tensors, &fc, &fs);
        let roi_ref = reference::roi_head_layer4(&cfg, &tensors, &f, h, w, &det.proposals.boxes);
        assert_close(
            &det.roi.class_logits,
            &roi_ref.class_logits,
            1e-4,
            "layer4 class logits",
        );
        assert_close(
            &det.roi.box_deltas,
            &roi_ref.box_deltas,
            1e-4,
            "layer4 deltas",
        );
        let spread = roi_ref
            .class_logits
            .iter()
            .fold(0.0f32, |m, v| m.max(v.abs()));
        assert!(spread > 1e-3, "{spread}");
    }
}
