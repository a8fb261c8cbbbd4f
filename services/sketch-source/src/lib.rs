//! The sketch source process: publishes `sketch/query`, the sketch the robot should grasp.
//!
//! Sketches come from files (QuickDraw ndjson / `.bin`, stroke JSON: `PATH` or `PATH#INDEX`) or
//! from the built-in procedural sketches (`builtin:CATEGORY[:SPLIT[:INDEX]]`, e.g.
//! `builtin:banana:testA:3`). With several `--sketch` and `--every N`, the target switches to the
//! next sketch after every N frames: a new query id, which the encoder and detector pick up
//! while the pipeline runs.
//!
//! `--lockstep`: the source paces the closed loop. It sends the query for frame 0, and after the
//! outcome of frame `s` arrives (or `--frame-timeout-ms` passes without one, e.g. while a
//! crashed stage restarts) the query for frame `s + 1`; the camera captures one frame per query
//! message. After `--frames` frames it stops triggering and idles until SIGINT/SIGTERM.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context};
use sketchgrasp_ipc_types::{names, Category, GraspOutcome, Header, SketchQuery, Stage};
use sketchgrasp_service_runtime::{log, now_ns, CommonArgs, Flow, Runtime, StampExt, Wake};

const NAME: &str = "sketch-source";

#[derive(clap::Parser, Clone, Debug)]
#[command(name = "sketchgrasp-sketch-source", about = "Publishes sketch/query")]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// A sketch: `PATH[#INDEX]` or `builtin:CATEGORY[:SPLIT[:INDEX]]`; repeat for a schedule.
    #[arg(long = "sketch", required = true)]
    pub sketches: Vec<String>,
    /// Switch to the next sketch after this many frames (0: keep the first).
    #[arg(long, default_value_t = 0)]
    pub every: u64,
    /// Pace the loop: one query message per frame, sent when the previous frame's outcome came.
    #[arg(long)]
    pub lockstep: bool,
    /// Frames to trigger in lock-step mode (0: unlimited).
    #[arg(long, default_value_t = 0)]
    pub frames: u64,
    /// Lock-step: trigger the next frame when no outcome came for this long.
    #[arg(long, default_value_t = 5000)]
    pub frame_timeout_ms: u64,
}

/// A loaded sketch: its category (if the source names one) and strokes.
#[derive(Clone, Debug)]
pub struct LoadedSketch {
    pub spec: String,
    pub category: String,
    pub strokes: Vec<Vec<[f32; 2]>>,
}

/// Loads one `--sketch` spec.
pub fn load_spec(spec: &str) -> anyhow::Result<LoadedSketch> {
    if let Some(rest) = spec.strip_prefix("builtin:") {
        let mut parts = rest.split(':');
        let name = parts.next().unwrap_or_default();
        let category = sketchgrasp_world::Category::from_name(name)
            .map_err(|e| anyhow::anyhow!("sketch {spec:?}: {e}"))?;
        let split = match parts.next() {
            Some(s) => sketchgrasp_world::SketchSplit::from_name(s).with_context(|| {
                format!("sketch {spec:?}: unknown split {s:?} (train, testA, testB)")
            })?,
            None => sketchgrasp_world::SketchSplit::TestA,
        };
        let index = match parts.next() {
            Some(i) => i
                .parse::<u64>()
                .with_context(|| format!("sketch {spec:?}: index {i:?} is not a number"))?,
            None => 0,
        };
        let strokes = sketchgrasp_world::generate_sketch(category, split, index);
        return Ok(LoadedSketch {
            spec: spec.to_string(),
            category: category.name().to_string(),
            strokes,
        });
    }
    let (path, index) = match spec.rsplit_once('#') {
        Some((p, i)) => (
            p,
            i.parse::<usize>()
                .with_context(|| format!("sketch {spec:?}: index {i:?} is not a number"))?,
        ),
        None => (spec, 0),
    };
    let sketch = sketchgrasp_sketch::load_one(
        &PathBuf::from(path),
        sketchgrasp_sketch::Format::Auto,
        &sketchgrasp_sketch::Selector::Index(index),
    )
    .with_context(|| format!("sketch {spec:?}"))?;
    Ok(LoadedSketch {
        spec: spec.to_string(),
        category: sketch.word.clone().unwrap_or_default(),
        strokes: sketch.strokes.into_iter().map(|s| s.points).collect(),
    })
}

fn to_query(query_id: u64, s: &LoadedSketch) -> anyhow::Result<SketchQuery> {
    let category = Category::new(&s.category)
        .with_context(|| format!("sketch {:?}: category name too long", s.spec))?;
    SketchQuery::from_strokes(query_id, category, s.strokes.iter().map(|v| v.as_slice()))
        .with_context(|| format!("sketch {:?}", s.spec))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let sketches = args
        .sketches
        .iter()
        .map(|s| load_spec(s))
        .collect::<anyhow::Result<Vec<_>>>()?;
    if sketches.is_empty() {
        bail!("no sketch given");
    }
    // Checked before any port exists: a sketch that does not fit fails the start, by name.
    let queries = sketches
        .iter()
        .enumerate()
        .map(|(i, s)| to_query(i as u64 + 1, s))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let rt = Runtime::new(&args.common.prefix, args.common.node_name(NAME))?;
    let out = rt.output::<SketchQuery>(names::SKETCH_QUERY)?;
    let outcomes = rt.input::<GraspOutcome>(names::GRASP_OUTCOME)?;

    // Which sketch frame `seq` uses; query ids grow with every switch (1, 2, ...).
    let schedule = |seq: u64| -> (u64, usize) {
        let round = seq.checked_div(args.every).unwrap_or(0);
        (round + 1, (round % queries.len() as u64) as usize)
    };
    let send = |seq: u64| -> anyhow::Result<()> {
        let (query_id, i) = schedule(seq);
        let mut q = queries[i];
        q.query_id = query_id;
        let mut sample = out.publisher.loan_uninit()?;
        let h: &mut Header = sample.user_header_mut();
        *h = Header {
            seq,
            query_id,
            category: q.category,
            ..Header::default()
        };
        h.mark_received(Stage::SketchSource, now_ns());
        h.mark_computed(Stage::SketchSource);
        h.mark_published(Stage::SketchSource);
        let sample = sample.write_payload(q);
        sample.send()?;
        out.notify()?;
        Ok(())
    };

    send(0)?;
    log!(
        NAME,
        "sketch-source ready ({} sketch(es), first {:?})",
        sketches.len(),
        sketches[0].category
    );
    // Lock-step: the last frame triggered; the next trigger waits for its outcome.
    let mut triggered = 0u64;
    let mut seen_frames = 0u64;
    let mut last_query = schedule(0).0;
    let attach = if args.lockstep {
        outcomes.wait_with_deadline(Duration::from_millis(args.frame_timeout_ms.max(1)))
    } else {
        outcomes.wait()
    };
    let more = |next: u64| args.frames == 0 || next < args.frames;
    rt.run(&[attach], None, |wake| {
        let mut trigger = None;
        match wake {
            Wake::Input(_) => loop {
                match outcomes.subscriber.receive() {
                    Ok(Some(s)) => {
                        let seq = s.user_header().seq;
                        if args.lockstep {
                            // Outcomes of earlier frames (a history sample replayed to a
                            // restarted stage) trigger nothing.
                            if seq >= triggered && more(seq + 1) {
                                trigger = Some(seq + 1);
                            }
                        } else {
                            seen_frames += 1;
                            let (id, _) = schedule(seen_frames);
                            if id != last_query {
                                last_query = id;
                                trigger = Some(seen_frames);
                            }
                        }
                    }
                    Ok(None) => break,
                    Err(e) => {
                        log!(NAME, "receiving an outcome failed: {e:?}");
                        break;
                    }
                }
            },
            Wake::Deadline(_) if args.lockstep && more(triggered + 1) => {
                log!(
                    NAME,
                    "no outcome for frame {triggered} in {} ms: triggering the next",
                    args.frame_timeout_ms
                );
                trigger = Some(triggered + 1);
            }
            _ => {}
        }
        if let Some(seq) = trigger {
            if args.lockstep {
                triggered = seq;
            }
            if let Err(e) = send(seq) {
                log!(NAME, "publishing the query for frame {seq} failed: {e:#}");
            }
        }
        Flow::Continue
    })?;
    Ok(())
}
