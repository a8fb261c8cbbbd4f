//! The sketch source process: publishes `sketch/query`, the sketch the robot should grasp.
//!
//! Sketches come from files (QuickDraw ndjson / `.bin`, stroke JSON: `PATH` or `PATH#INDEX`) or
//! from the built-in procedural sketches (`builtin:CATEGORY[:SPLIT[:INDEX]]`, e.g.
//! `builtin:banana:testA:3`), or from the shipped human Quick, Draw! sketches
//! (`human:CATEGORY[:SPLIT[:INDEX]]`, split train / validation / testA / testB). With several `--sketch` and `--every N`, the target switches to the
//! next sketch after every N frames: a new query id, which the encoder and detector pick up
//! while the pipeline runs.
//!
//! `--watch FILE[#INDEX]`: a live query instead of a schedule. The file (QuickDraw ndjson or
//! stroke JSON) is loaded at start; while running, its size, mtime and inode are checked every
//! `--watch-interval-ms` on the WaitSet loop's interval tick (no busy polling, no inotify). When
//! they change, the new sketch becomes the next query (a new query id) and the switch is
//! logged; a file that does not load is logged and the previous query stays. With
//! `--lockstep` the new query rides on the next triggered frame; otherwise it is published at
//! once.
//!
//! `--lockstep`: the source paces the closed loop. It sends the query for frame 0, and after the
//! outcome of frame `s` arrives (or `--frame-timeout-ms` passes without one, e.g. while a
//! crashed stage restarts) the query for frame `s + 1`; the camera captures one frame per query
//! message. After `--frames` frames it stops triggering and idles until SIGINT/SIGTERM.

use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime};

use anyhow::{bail, Context};
use sketchgrasp_ipc_types::{names, Category, GraspOutcome, Header, SketchQuery, Stage};
use sketchgrasp_service_runtime::{log, now_ns, CommonArgs, Flow, Runtime, StampExt, Wake};

const NAME: &str = "sketch-source";

#[derive(clap::Parser, Clone, Debug)]
#[command(name = "sketchgrasp-sketch-source", about = "Publishes sketch/query")]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// A sketch: `PATH[#INDEX]`, `human:CATEGORY[:SPLIT[:INDEX]]` (a real person's drawing) or
    /// `builtin:CATEGORY[:SPLIT[:INDEX]]` (generated); repeat for a schedule.
    #[arg(long = "sketch", required_unless_present = "watch")]
    pub sketches: Vec<String>,
    /// Live query: a sketch file (`PATH[#INDEX]`, QuickDraw ndjson or stroke JSON). When it
    /// changes (size, mtime, inode), it is published as a new query; a bad file is logged and
    /// the previous query stays.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["sketches", "every"])]
    pub watch: Option<String>,
    /// How often --watch checks the file.
    #[arg(long, default_value_t = 250, value_name = "MS")]
    pub watch_interval_ms: u64,
    /// Switch to the next sketch after this many frames (0: keep the first).
    #[arg(long, default_value_t = 0)]
    pub every: u64,
    /// Pace the loop: one query message per frame, sent when the previous frame's outcome came.
    #[arg(long)]
    pub lockstep: bool,
    /// Frames to trigger in lock-step mode (0: unlimited).
    #[arg(long, default_value_t = 0)]
    pub frames: u64,
    /// Lock-step: trigger the next frame when the outcome of the last one has not come this
    /// long after its trigger.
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
    if let Some(rest) = spec.strip_prefix("human:") {
        let mut parts = rest.split(':');
        let name = parts.next().unwrap_or_default();
        let category = sketchgrasp_world::Category::from_name(name)
            .map_err(|e| anyhow::anyhow!("sketch {spec:?}: {e}"))?;
        let split = match parts.next() {
            Some(s) => sketchgrasp_world::HumanSplit::from_name(s).with_context(|| {
                format!("sketch {spec:?}: unknown split {s:?} (train, validation, testA, testB)")
            })?,
            None => sketchgrasp_world::HumanSplit::TestA,
        };
        let list = sketchgrasp_world::human_sketches(category, split);
        let index = match parts.next() {
            Some(i) => i
                .parse::<usize>()
                .with_context(|| format!("sketch {spec:?}: index {i:?} is not a number"))?,
            None => 0,
        };
        let Some(sketch) = list.get(index) else {
            bail!(
                "sketch {spec:?}: {} {} has {} human sketches (index 0..{})",
                category.name(),
                split.name(),
                list.len(),
                list.len()
            );
        };
        return Ok(LoadedSketch {
            spec: spec.to_string(),
            category: category.name().to_string(),
            strokes: sketch.strokes.clone(),
        });
    }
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
    let (path, index) = file_spec(spec)?;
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

/// `PATH[#INDEX]` split into the path and the index.
fn file_spec(spec: &str) -> anyhow::Result<(&str, usize)> {
    Ok(match spec.rsplit_once('#') {
        Some((p, i)) => (
            p,
            i.parse::<usize>()
                .with_context(|| format!("sketch {spec:?}: index {i:?} is not a number"))?,
        ),
        None => (spec, 0),
    })
}

/// What identifies one version of a file without reading it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct FileStamp {
    len: u64,
    mtime: Option<SystemTime>,
    ino: u64,
}

fn stamp(path: &std::path::Path) -> Option<FileStamp> {
    use std::os::unix::fs::MetadataExt;
    let m = std::fs::metadata(path).ok()?;
    Some(FileStamp {
        len: m.len(),
        mtime: m.modified().ok(),
        ino: m.ino(),
    })
}

/// A sketch file watched for changes (`--watch`): [`WatchedSketch::poll`] only stats the file
/// and reads it only when its size, mtime or inode changed.
#[derive(Debug)]
pub struct WatchedSketch {
    spec: String,
    path: PathBuf,
    /// The version last loaded (or last found bad, so that it is reported once).
    seen: Option<FileStamp>,
}

impl WatchedSketch {
    /// Loads `spec` (`PATH[#INDEX]`) now; fails when it does not load.
    pub fn open(spec: &str) -> anyhow::Result<(Self, LoadedSketch)> {
        let (path, _) = file_spec(spec)?;
        let path = PathBuf::from(path);
        let before = stamp(&path);
        let sketch = load_spec(spec)?;
        let mut w = WatchedSketch {
            spec: spec.to_string(),
            path,
            seen: None,
        };
        // A write racing the first read shows up as a change at the first poll.
        if stamp(&w.path) == before {
            w.seen = before;
        }
        Ok((w, sketch))
    }

    pub fn path(&self) -> &std::path::Path {
        &self.path
    }

    /// `None` while the file is unchanged (or mid-write); once per new version, the sketch it
    /// holds or why it does not load.
    pub fn poll(&mut self) -> Option<anyhow::Result<LoadedSketch>> {
        let before = stamp(&self.path);
        if before == self.seen {
            return None;
        }
        let Some(before_stamp) = before else {
            self.seen = None;
            return Some(Err(anyhow::anyhow!(
                "sketch {:?}: the file is gone",
                self.spec
            )));
        };
        let loaded = load_spec(&self.spec);
        // Changed while being read: a writer is still at it; look again at the next poll.
        if stamp(&self.path) != Some(before_stamp) {
            return None;
        }
        self.seen = Some(before_stamp);
        Some(loaded)
    }
}

fn to_query(query_id: u64, s: &LoadedSketch) -> anyhow::Result<SketchQuery> {
    let category = Category::new(&s.category)
        .with_context(|| format!("sketch {:?}: category name too long", s.spec))?;
    // What the encoder would refuse is refused here, so that a bad file keeps the old query.
    let sketch = sketchgrasp_sketch::Sketch::new(
        s.strokes
            .iter()
            .map(|p| sketchgrasp_sketch::Stroke::new(p.clone()))
            .collect(),
    );
    sketch
        .validate(sketchgrasp_sketch::CoordRange::Real)
        .with_context(|| format!("sketch {:?}", s.spec))?;
    if let Some((lo, hi)) = sketch.bounds() {
        if (hi[0] - lo[0]).max(hi[1] - lo[1]) <= 0.0 {
            bail!(
                "sketch {:?}: every point is at the same place (nothing to encode)",
                s.spec
            );
        }
    }
    SketchQuery::from_strokes(query_id, category, s.strokes.iter().map(|v| v.as_slice()))
        .with_context(|| format!("sketch {:?}", s.spec))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let mut watched = None;
    let sketches = match &args.watch {
        Some(spec) => {
            let (w, sketch) = WatchedSketch::open(spec)?;
            watched = Some(w);
            vec![sketch]
        }
        None => args
            .sketches
            .iter()
            .map(|s| load_spec(s))
            .collect::<anyhow::Result<Vec<_>>>()?,
    };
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
    // --watch: the live query replaces the schedule; its id grows with every file change.
    let mut live: Option<SketchQuery> = watched.as_ref().map(|_| queries[0]);
    let send = |seq: u64, live: Option<&SketchQuery>| -> anyhow::Result<()> {
        let q = match live {
            Some(q) => *q,
            None => {
                let (query_id, i) = schedule(seq);
                let mut q = queries[i];
                q.query_id = query_id;
                q
            }
        };
        let query_id = q.query_id;
        let mut sample = out.publisher.loan_uninit()?;
        let h: &mut Header = sample.user_header_mut();
        *h = Header {
            seq,
            query_id,
            category: q.category,
            ..Header::default()
        };
        h.mark_stage(Stage::SketchSource, now_ns());
        let sample = sample.write_payload(q);
        sample.send()?;
        out.notify()?;
        Ok(())
    };

    send(0, live.as_ref())?;
    match &watched {
        Some(w) => log!(
            NAME,
            "sketch-source ready (watching {}, query 1 {:?})",
            w.path().display(),
            sketches[0].category
        ),
        None => log!(
            NAME,
            "sketch-source ready ({} sketch(es), first {:?})",
            sketches.len(),
            sketches[0].category
        ),
    }
    // Lock-step: the last frame triggered, and when; the next trigger waits for its outcome.
    let mut triggered = 0u64;
    let mut triggered_at = Instant::now();
    let mut seen_frames = 0u64;
    let mut last_query = schedule(0).0;
    let more = |next: u64| args.frames == 0 || next < args.frames;
    let frame_timeout = Duration::from_millis(args.frame_timeout_ms.max(1));
    let watch_interval = Duration::from_millis(args.watch_interval_ms.max(1));
    let mut polled_at = Instant::now();
    // The frame timeout is timed from the trigger on the interval tick, not by a WaitSet
    // deadline on the outcome input: that deadline restarts at every wake of the input, also
    // one that brings only an older frame's outcome, so it timed the wrong thing.
    let tick = [
        watched.as_ref().map(|_| watch_interval),
        args.lockstep
            .then(|| (frame_timeout / 10).max(Duration::from_millis(1))),
    ]
    .into_iter()
    .flatten()
    .min();
    // Peers re-deliver their history to this (re)started stage; see Runtime::announce_ready.
    rt.announce_ready();
    rt.run(&[outcomes.wait()], tick, |wake| {
        let mut trigger = None;
        match wake {
            Wake::Tick => {
                if args.lockstep && more(triggered + 1) && triggered_at.elapsed() >= frame_timeout
                {
                    log!(
                        NAME,
                        "no outcome for frame {triggered} in {} ms: triggering the next",
                        args.frame_timeout_ms
                    );
                    trigger = Some(triggered + 1);
                }
                if let (Some(w), Some(current)) = (watched.as_mut(), live.as_mut()) {
                    if polled_at.elapsed() >= watch_interval {
                        polled_at = Instant::now();
                        let next_id = current.query_id + 1;
                        match w
                            .poll()
                            .map(|r| r.and_then(|s| Ok((to_query(next_id, &s)?, s))))
                        {
                            None => {}
                            Some(Ok((q, s))) => {
                                log!(
                                    NAME,
                                    "query {next_id}: {:?} from {} (the file changed; was query {} {:?})",
                                    s.category,
                                    w.path().display(),
                                    current.query_id,
                                    current.category.as_str()
                                );
                                *current = q;
                                // Lock-step: the next triggered frame carries it; free-running: now.
                                if !args.lockstep {
                                    trigger = Some(seen_frames);
                                }
                            }
                            Some(Err(e)) => log!(
                                NAME,
                                "{e:#}; keeping query {} {:?}",
                                current.query_id,
                                current.category.as_str()
                            ),
                        }
                    }
                }
            }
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
            // A stage (re)started: the frame in flight may have died with its predecessor, and
            // nothing else would move the loop on before the frame timeout. An outcome for it
            // that still comes triggers nothing (it is older than the new frame).
            Wake::PeerReady if args.lockstep && more(triggered + 1) => {
                log!(
                    NAME,
                    "a stage announced itself ready: triggering frame {} now",
                    triggered + 1
                );
                trigger = Some(triggered + 1);
            }
            _ => {}
        }
        if let Some(seq) = trigger {
            if args.lockstep {
                triggered = seq;
                triggered_at = Instant::now();
            }
            if let Err(e) = send(seq, live.as_ref()) {
                log!(NAME, "publishing the query for frame {seq} failed: {e:#}");
            }
        }
        Flow::Continue
    })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    /// A scratch directory unique to this test process and test.
    fn scratch(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("sg-sketch-source-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn stroke_json(word: &str, points: usize) -> String {
        let pts: Vec<String> = (0..points).map(|i| format!("[{i}, {}]", i * 2)).collect();
        format!(
            "{{\"word\": \"{word}\", \"strokes\": [[{}]]}}\n",
            pts.join(", ")
        )
    }

    #[test]
    fn a_watched_file_reloads_on_change_and_reports_a_bad_version_once() {
        let dir = scratch("reload");
        let file = dir.join("target.json");
        std::fs::write(&file, stroke_json("banana", 5)).unwrap();
        let spec = file.display().to_string();
        let (mut w, first) = WatchedSketch::open(&spec).unwrap();
        assert_eq!(first.category, "banana");
        assert!(w.poll().is_none(), "unchanged");

        std::fs::write(&file, stroke_json("cup", 9)).unwrap();
        let s = w.poll().expect("a change").unwrap();
        assert_eq!((s.category.as_str(), s.strokes[0].len()), ("cup", 9));
        assert!(w.poll().is_none(), "reported once");

        std::fs::write(&file, "{ not a sketch").unwrap();
        assert!(w.poll().expect("a change").is_err());
        assert!(w.poll().is_none(), "a bad version is reported once");

        // Replaced by rename (what editors do): a new inode, whatever the size.
        let tmp = dir.join("next.json");
        std::fs::write(&tmp, stroke_json("knife", 4)).unwrap();
        std::fs::rename(&tmp, &file).unwrap();
        assert_eq!(w.poll().expect("a change").unwrap().category, "knife");

        std::fs::remove_file(&file).unwrap();
        assert!(w.poll().expect("gone").is_err());
        assert!(w.poll().is_none());
        std::fs::write(&file, stroke_json("apple", 6)).unwrap();
        assert_eq!(w.poll().expect("back").unwrap().category, "apple");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_sketch_the_encoder_would_refuse_is_not_a_query() {
        let sketch = |strokes: Vec<Vec<[f32; 2]>>| LoadedSketch {
            spec: "t.json".into(),
            category: "cup".into(),
            strokes,
        };
        assert!(to_query(1, &sketch(vec![vec![[0.0, 0.0], [3.0, 4.0]]])).is_ok());
        let err = to_query(2, &sketch(vec![vec![[5.0, 5.0], [5.0, 5.0]]])).unwrap_err();
        assert!(format!("{err:#}").contains("same place"), "{err:#}");
        assert!(
            to_query(2, &sketch(vec![vec![]])).is_err(),
            "an empty stroke"
        );
        assert!(to_query(2, &sketch(vec![vec![[f32::NAN, 0.0]]])).is_err());
    }

    #[test]
    fn a_watched_file_must_load_at_start() {
        let dir = scratch("start");
        let file = dir.join("bad.json");
        std::fs::write(&file, "nothing").unwrap();
        assert!(WatchedSketch::open(&file.display().to_string()).is_err());
        assert!(WatchedSketch::open(&dir.join("missing.json").display().to_string()).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn watch_replaces_the_schedule() {
        let base = ["sketchgrasp-sketch-source", "--prefix", "p_"];
        let parse = |extra: &[&str]| Args::try_parse_from(base.iter().chain(extra));
        assert!(parse(&["--watch", "a.json"]).is_ok());
        assert!(parse(&["--sketch", "builtin:cup"]).is_ok());
        assert!(parse(&["--sketch", "human:cup:testB:2"]).is_ok());
        assert!(parse(&[]).is_err(), "a sketch or --watch is required");
        assert!(parse(&["--watch", "a.json", "--sketch", "builtin:cup"]).is_err());
        assert!(parse(&["--watch", "a.json", "--every", "3"]).is_err());
    }

    #[test]
    fn human_specs_load_the_shipped_split_and_name_what_is_wrong() {
        let s = load_spec("human:banana:testA:1").unwrap();
        assert_eq!(s.category, "banana");
        let want = &sketchgrasp_world::human_sketches(
            sketchgrasp_world::Category::Banana,
            sketchgrasp_world::HumanSplit::TestA,
        )[1];
        assert_eq!(s.strokes, want.strokes);
        assert_eq!(load_spec("human:cup").unwrap().category, "cup");
        let e = load_spec("human:banana:testA:999").unwrap_err().to_string();
        assert!(e.contains("has 6 human sketches"), "{e}");
        let e = load_spec("human:banana:testC").unwrap_err().to_string();
        assert!(e.contains("unknown split"), "{e}");
        assert!(load_spec("human:spoon").is_err());
    }
}
