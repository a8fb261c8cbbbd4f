//! Probe: R@1 by the top grasp's angle from the image's x axis, and the top-1 misses that still
//! overlap a grasp of the asked object; with OUT_DIR, the first 40 of those as 8× crops (the
//! asked object's grasps green, the top grasp red).
//!
//! `cargo run --release -p sketchgrasp --example angle_probe -- MODEL DATA IMAGE_SET SPLIT [OUT_DIR]`
use sketchgrasp_detector::Network;
use sketchgrasp_model::grasp::Grasp;
use sketchgrasp_sketch::{Sketch, Stroke};
use sketchgrasp_world::eval::{EvalSet, Query};
use sketchgrasp_world::metrics::{grasp_matches, jaccard};
use sketchgrasp_world::SketchSplit;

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
    let images: std::collections::HashMap<_, _> =
        set.images.iter().map(|i| (i.id.clone(), i)).collect();
    let mut buckets = [[0usize; 3]; 3]; // [bucket][hits, on-target misses, queries]
    let mut saved = 0;
    let mut cached: Option<Encoded> = None;
    set.evaluate(|q: &Query| -> anyhow::Result<Vec<Grasp>> {
        if cached.as_ref().is_none_or(|c| c.0 != q.image_id) {
            let img = image::open(&q.image_path)?.to_rgb8();
            let (w, h) = (img.width() as usize, img.height() as usize);
            let (fc, seen) = net.encode_frame(img.as_raw(), w, h)?;
            cached = Some((q.image_id.to_string(), fc, seen, (w, h)));
        }
        let (_, fc, seen, frame) = cached.as_ref().unwrap();
        let sk = Sketch::new(q.sketch.iter().map(|s| Stroke::new(s.clone())).collect());
        let fq = net.fold_query(&net.encode_sketch(&sk)?)?;
        let g: Vec<Grasp> = net
            .detect(fc.view(), &fq, 10)?
            .iter()
            .map(|g| sketchgrasp_detector::resize::to_frame(g, *seen, *frame))
            .collect();
        if let Some(top) = g.first() {
            let t = top.theta_deg.rem_euclid(180.0);
            let from_x = t.min(180.0 - t);
            let b = ((from_x / 30.0) as usize).min(2);
            let gts = &images[q.image_id].by_category[&q.category];
            let hit = gts.iter().any(|gt| grasp_matches(top, gt));
            let near = gts.iter().map(|gt| jaccard(top, gt)).fold(0.0f32, f32::max);
            buckets[b][2] += 1;
            if hit {
                buckets[b][0] += 1;
            } else if near > 0.0 {
                buckets[b][1] += 1;
                if let Some(dir) = a.get(5) {
                    if saved < 40 {
                        saved += 1;
                        let mut img = image::open(&q.image_path)?.to_rgb8();
                        for gt in gts {
                            draw(&mut img, gt, [0, 255, 0]);
                        }
                        draw(&mut img, top, [255, 0, 0]);
                        let (x0, y0) = (
                            gts.iter().map(|g| g.x).fold(f32::MAX, f32::min),
                            gts.iter().map(|g| g.y).fold(f32::MAX, f32::min),
                        );
                        let (x1, y1) = (
                            gts.iter().map(|g| g.x).fold(0.0, f32::max),
                            gts.iter().map(|g| g.y).fold(0.0, f32::max),
                        );
                        let cx =
                            ((x0 + x1) / 2.0 - 30.0).clamp(0.0, img.width() as f32 - 60.0) as u32;
                        let cy =
                            ((y0 + y1) / 2.0 - 30.0).clamp(0.0, img.height() as f32 - 60.0) as u32;
                        let crop = image::imageops::crop_imm(&img, cx, cy, 60, 60).to_image();
                        let big = image::imageops::resize(
                            &crop,
                            480,
                            480,
                            image::imageops::FilterType::Nearest,
                        );
                        big.save(format!(
                            "{dir}/{saved:02}-{}-{}.png",
                            q.image_id,
                            q.category.name()
                        ))?;
                    }
                }
            }
        }
        Ok(g)
    })?;
    for (b, [hit, off, n]) in buckets.iter().enumerate() {
        println!(
            "top grasp {}-{} deg from x: {n} queries, R@1 {:.1} %, missed but overlapping a target grasp {:.1} %",
            b * 30,
            b * 30 + 30,
            100.0 * *hit as f64 / (*n).max(1) as f64,
            100.0 * *off as f64 / (*n).max(1) as f64
        );
    }
    Ok(())
}

fn draw(img: &mut image::RgbImage, g: &Grasp, c: [u8; 3]) {
    let (s, co) = g.theta_deg.to_radians().sin_cos();
    let corner = |u: f32, v: f32| [g.x + u * co - v * s, g.y + u * s + v * co];
    let (hw, hh) = (g.w / 2.0, g.h / 2.0);
    let p = [
        corner(-hw, -hh),
        corner(hw, -hh),
        corner(hw, hh),
        corner(-hw, hh),
    ];
    for i in 0..4 {
        let (a, b) = (p[i], p[(i + 1) % 4]);
        for t in 0..=60 {
            let f = t as f32 / 60.0;
            let (x, y) = (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]));
            if x >= 0.0 && y >= 0.0 && (x as u32) < img.width() && (y as u32) < img.height() {
                img.put_pixel(x as u32, y as u32, image::Rgb(c));
            }
        }
    }
}
