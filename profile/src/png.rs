//! A window of a [`Timeline`] drawn as a PNG without any viewer: a row per process with its
//! stage slices, its input waits (publish → receive) below them and its CPU% as a line, the
//! flows of each frame as lines from one slice to the next, and a millisecond axis.

use std::path::Path;

use image::{Rgb, RgbImage};

use crate::timeline::{Lane, Timeline};

const WIDTH: u32 = 1600;
const LABEL_W: u32 = 190;
const AXIS_H: u32 = 40;
const ROW_H: u32 = 52;
const FOOT_H: u32 = 56;
const BG: Rgb<u8> = Rgb([255, 255, 255]);
const INK: Rgb<u8> = Rgb([30, 30, 30]);
const GRID: Rgb<u8> = Rgb([225, 225, 225]);
const FLOW: Rgb<u8> = Rgb([90, 90, 90]);
const CPU: Rgb<u8> = Rgb([200, 40, 40]);

fn stage_colour(name: &str) -> Rgb<u8> {
    match name {
        "camera" => Rgb([102, 153, 204]),
        "sketch_source" => Rgb([170, 170, 120]),
        "sketch_encoder" => Rgb([204, 170, 102]),
        "image_encoder" => Rgb([110, 180, 110]),
        "grasp_detector" => Rgb([190, 120, 180]),
        "grasp_executor" => Rgb([230, 140, 80]),
        _ => Rgb([185, 185, 185]), // transport hops
    }
}

/// What to draw: the frames `first..=last` by position in [`Timeline::frames`], one marked.
#[derive(Clone, Copy, Debug)]
pub struct Window {
    pub first: usize,
    pub last: usize,
    pub marked: Option<u64>,
}

impl Window {
    /// `count` frames centred on the frame with seq `seq` (clamped to the run).
    pub fn around(t: &Timeline, seq: u64, count: usize) -> Option<Self> {
        let mut order: Vec<usize> = (0..t.frames.len()).collect();
        order.sort_by_key(|&i| t.frames[i].start_ns);
        let pos = order.iter().position(|&i| t.frames[i].seq == seq)?;
        let count = count.max(1);
        let first = pos.saturating_sub((count - 1) / 2);
        let last = (first + count - 1).min(order.len() - 1);
        Some(Self {
            first: order[first.min(last)],
            last: order[last],
            marked: Some(seq),
        })
    }
}

/// Draws `window` of `t` into a PNG at `path`.
pub fn draw(t: &Timeline, window: Window, title: &str, path: &Path) -> Result<(), String> {
    let (Some(a), Some(b)) = (t.frames.get(window.first), t.frames.get(window.last)) else {
        return Err("the window names frames the trace does not have".into());
    };
    let span = (b.end_ns.max(a.end_ns) - a.start_ns).max(1);
    let t0 = a.start_ns.saturating_sub(span / 50);
    let t1 = b.end_ns.max(a.end_ns) + span / 50;
    let visible = |s: u64, e: u64| e >= t0 && s <= t1;
    // Only the processes with something in the window get a row.
    let rows: Vec<usize> = (0..t.tracks.len())
        .filter(|&k| {
            t.slices
                .iter()
                .any(|s| s.track == k && visible(s.start_ns, s.end_ns))
        })
        .collect();
    let height = AXIS_H + ROW_H * rows.len() as u32 + FOOT_H;
    let mut img = RgbImage::from_pixel(WIDTH, height, BG);
    let plot_w = (WIDTH - LABEL_W - 20) as f64;
    let x_of = |ns: u64| -> i64 {
        LABEL_W as i64 + ((ns as f64 - t0 as f64) / (t1 - t0) as f64 * plot_w).round() as i64
    };
    // Axis: a tick every 1, 2 or 5 × 10^k ms, about ten across.
    let ms = (t1 - t0) as f64 / 1e6;
    let raw = ms / 10.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let mut tick = 0.0;
    while tick <= ms {
        let x = x_of(t0 + (tick * 1e6) as u64);
        vline(
            &mut img,
            x,
            AXIS_H as i64 - 6,
            height as i64 - FOOT_H as i64,
            GRID,
        );
        text(&mut img, x - 8, 14, &format!("{tick:.0}"), INK);
        tick += step;
    }
    text(&mut img, 8, 14, "ms from frame start", INK);
    for (r, &k) in rows.iter().enumerate() {
        let y = (AXIS_H + ROW_H * r as u32) as i64;
        hline(&mut img, 0, WIDTH as i64, y, GRID);
        let tr = &t.tracks[k];
        text(&mut img, 6, y + 8, &tr.name, INK);
        text(&mut img, 6, y + 20, &format!("pid {}", tr.pid), FLOW);
        text(&mut img, 6, y + 34, "cpu % (red)", CPU);
    }
    let row_y = |track: usize| {
        rows.iter()
            .position(|&k| k == track)
            .map(|r| (AXIS_H + ROW_H * r as u32) as i64)
    };
    let band = |lane: Lane| match lane {
        Lane::Stage => (4i64, 22i64),
        Lane::Transport => (28, 10),
    };
    for s in t.slices.iter().filter(|s| visible(s.start_ns, s.end_ns)) {
        let Some(y) = row_y(s.track) else { continue };
        let (dy, h) = band(s.lane);
        let (x0, x1) = (x_of(s.start_ns), x_of(s.end_ns).max(x_of(s.start_ns) + 1));
        let marked = s.frame.is_some() && s.frame == window.marked;
        fill(&mut img, x0, y + dy, x1, y + dy + h, stage_colour(s.name));
        if marked {
            outline(&mut img, x0, y + dy, x1, y + dy + h, INK);
        }
        if s.lane == Lane::Stage {
            let label = format!("{} {:.1}", s.name, (s.end_ns - s.start_ns) as f64 / 1e6);
            if (x1 - x0) as usize > label.len() * 8 + 4 {
                text(&mut img, x0 + 3, y + dy + 7, &label, INK);
            } else if (x1 - x0) > 40 {
                text(
                    &mut img,
                    x0 + 3,
                    y + dy + 7,
                    &format!("{:.1}", (s.end_ns - s.start_ns) as f64 / 1e6),
                    INK,
                );
            }
        }
    }
    // CPU share per process, 0..100 % over the bottom of its row (more than one core clips).
    for c in t.counters.iter().filter(|c| c.name == "cpu %") {
        let Some(y) = row_y(c.track) else { continue };
        if !visible(c.t_ns, c.t_ns) {
            continue;
        }
        let v = (c.value / 100.0).clamp(0.0, 1.0);
        let yy = y + ROW_H as i64 - 2 - (v * 10.0).round() as i64;
        fill(
            &mut img,
            x_of(c.t_ns) - 1,
            yy,
            x_of(c.t_ns) + 2,
            yy + 2,
            CPU,
        );
    }
    for f in &t.flows {
        for pair in f.slices.windows(2) {
            let (p, n) = (&t.slices[pair[0]], &t.slices[pair[1]]);
            if !visible(p.start_ns, n.end_ns) {
                continue;
            }
            let (Some(py), Some(ny)) = (row_y(p.track), row_y(n.track)) else {
                continue;
            };
            let (pd, ph) = band(p.lane);
            let (nd, nh) = band(n.lane);
            // From where the frame leaves one slice to where it enters the next.
            let from_x = x_of(p.end_ns);
            line(
                &mut img,
                from_x,
                py + pd + ph / 2,
                x_of(n.start_ns),
                ny + nd + nh / 2,
                FLOW,
            );
        }
    }
    let foot = (height - FOOT_H) as i64;
    hline(&mut img, 0, WIDTH as i64, foot, GRID);
    text(&mut img, 8, foot + 10, title, INK);
    let mut x = 8;
    for name in [
        "camera",
        "sketch_encoder",
        "image_encoder",
        "grasp_detector",
        "grasp_executor",
        "transport",
    ] {
        fill(
            &mut img,
            x,
            foot + 28,
            x + 14,
            foot + 40,
            stage_colour(name),
        );
        text(&mut img, x + 18, foot + 30, name, INK);
        x += 18 + name.len() as i64 * 8 + 24;
    }
    text(
        &mut img,
        x,
        foot + 30,
        "lines: one frame's flow; outlined: the marked frame",
        INK,
    );
    img.save(path)
        .map_err(|e| format!("cannot write {}: {e}", path.display()))
}

fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

fn fill(img: &mut RgbImage, x0: i64, y0: i64, x1: i64, y1: i64, c: Rgb<u8>) {
    for y in y0..y1 {
        for x in x0..x1 {
            put(img, x, y, c);
        }
    }
}

fn outline(img: &mut RgbImage, x0: i64, y0: i64, x1: i64, y1: i64, c: Rgb<u8>) {
    hline(img, x0, x1, y0, c);
    hline(img, x0, x1, y1 - 1, c);
    vline(img, x0, y0, y1, c);
    vline(img, x1 - 1, y0, y1, c);
}

fn hline(img: &mut RgbImage, x0: i64, x1: i64, y: i64, c: Rgb<u8>) {
    fill(img, x0, y, x1, y + 1, c);
}

fn vline(img: &mut RgbImage, x: i64, y0: i64, y1: i64, c: Rgb<u8>) {
    fill(img, x, y0, x + 1, y1, c);
}

fn line(img: &mut RgbImage, x0: i64, y0: i64, x1: i64, y1: i64, c: Rgb<u8>) {
    let steps = (x1 - x0).abs().max((y1 - y0).abs()).clamp(1, 10_000);
    for s in 0..=steps {
        let x = x0 + (x1 - x0) * s / steps;
        let y = y0 + (y1 - y0) * s / steps;
        put(img, x, y, c);
    }
}

/// 8×8 bitmap text; characters the font lacks are drawn as '?'.
fn text(img: &mut RgbImage, x: i64, y: i64, s: &str, c: Rgb<u8>) {
    for (i, ch) in s.chars().enumerate() {
        let code = if ch.is_ascii() {
            ch as usize
        } else {
            '?' as usize
        };
        let glyph = font8x8::legacy::BASIC_LEGACY[code];
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..8 {
                if bits & (1 << col) != 0 {
                    put(img, x + i as i64 * 8 + col, y + row as i64, c);
                }
            }
        }
    }
}
