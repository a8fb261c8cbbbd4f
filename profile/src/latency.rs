//! Stage durations from the stamps a message header carries, and the p50/p90/p99/max table the
//! demo, `bench pipeline`, `top` and `info` print (HDR histograms).

use std::collections::BTreeMap;

use sketchgrasp_ipc_types::{Header, Stage};

/// Name of the end-to-end row: the camera's published frame to the executor's published outcome.
pub const END_TO_END: &str = "end_to_end";

/// The stage durations (ns) a header carries: each stage's received → published, and end to
/// end from the camera's published frame to the executor's published outcome.
pub fn latencies(h: &Header) -> Vec<(&'static str, u64)> {
    let mut v = Vec::new();
    for stage in Stage::ALL {
        let s = h.stamp(stage);
        if s.received_ns > 0 && s.published_ns >= s.received_ns {
            v.push((stage.name(), s.published_ns - s.received_ns));
        }
    }
    if let Some(ns) = end_to_end_ns(h) {
        v.push((END_TO_END, ns));
    }
    v
}

/// Camera published → executor published, when both stamps are there and in order.
pub fn end_to_end_ns(h: &Header) -> Option<u64> {
    let (a, b) = (
        h.stamp(Stage::Camera).published_ns,
        h.stamp(Stage::GraspExecutor).published_ns,
    );
    (a > 0 && b >= a).then(|| b - a)
}

/// The transport hops of one frame: (service, from stage, to stage).
pub const HOPS: [(&str, Stage, Stage); 4] = [
    ("sketch/query", Stage::SketchSource, Stage::SketchEncoder),
    ("camera/frame", Stage::Camera, Stage::ImageEncoder),
    ("image/features", Stage::ImageEncoder, Stage::GraspDetector),
    (
        "grasp/detections",
        Stage::GraspDetector,
        Stage::GraspExecutor,
    ),
];

/// Each hop's publish → receive gap (ns) that a header shows.
pub fn hop_gaps(h: &Header) -> Vec<(&'static str, u64)> {
    HOPS.iter()
        .filter_map(|&(name, from, to)| {
            let (p, r) = (h.stamp(from).published_ns, h.stamp(to).received_ns);
            (p > 0 && r >= p).then(|| (name, r - p))
        })
        .collect()
}

/// One row of the table: name and p50, p90, p99, max in milliseconds.
pub type Row = (String, [f64; 4]);

fn histogram() -> hdrhistogram::Histogram<u64> {
    // 1 ns to 1 h at 3 significant digits.
    hdrhistogram::Histogram::new_with_bounds(1, 3_600_000_000_000, 3).expect("valid bounds")
}

/// p50/p90/p99/max in milliseconds per stage, in stage order, then end to end.
pub fn latency_table<'a>(headers: impl IntoIterator<Item = &'a Header>) -> Vec<Row> {
    table_of(headers, latencies, &stage_order())
}

/// The same for the transport hops (`camera/frame`, ...).
pub fn hop_table<'a>(headers: impl IntoIterator<Item = &'a Header>) -> Vec<Row> {
    let order: Vec<&str> = HOPS.iter().map(|h| h.0).collect();
    table_of(headers, hop_gaps, &order)
}

fn stage_order() -> Vec<&'static str> {
    Stage::ALL
        .iter()
        .map(|s| s.name())
        .chain([END_TO_END])
        .collect()
}

fn table_of<'a>(
    headers: impl IntoIterator<Item = &'a Header>,
    values: fn(&Header) -> Vec<(&'static str, u64)>,
    order: &[&str],
) -> Vec<Row> {
    let mut values_of: BTreeMap<&'static str, Vec<u64>> = BTreeMap::new();
    for h in headers {
        for (name, ns) in values(h) {
            values_of.entry(name).or_default().push(ns);
        }
    }
    order
        .iter()
        .filter_map(|name| {
            values_of
                .get(name)
                .map(|v| (name.to_string(), quantiles_ms(v)))
        })
        .collect()
}

/// p50, p90, p99 and max of durations in ns, in milliseconds (HDR histogram, 3 digits).
pub fn quantiles_ms(values_ns: &[u64]) -> [f64; 4] {
    let mut h = histogram();
    for &ns in values_ns {
        h.saturating_record(ns.max(1));
    }
    let ms = |v: u64| v as f64 / 1e6;
    [
        ms(h.value_at_quantile(0.5)),
        ms(h.value_at_quantile(0.9)),
        ms(h.value_at_quantile(0.99)),
        ms(h.max()),
    ]
}

/// Each stage's passages in `headers` once each, as (received ns, received → published ns): the
/// sketch stages run once per query but ride on every frame's header.
pub fn stage_passages<'a>(
    headers: impl IntoIterator<Item = &'a Header>,
) -> BTreeMap<&'static str, Vec<(u64, u64)>> {
    let mut out: BTreeMap<&'static str, Vec<(u64, u64)>> = BTreeMap::new();
    for h in headers {
        for stage in Stage::ALL {
            let s = h.stamp(stage);
            if s.received_ns > 0 && s.published_ns >= s.received_ns {
                out.entry(stage.name())
                    .or_default()
                    .push((s.received_ns, s.published_ns - s.received_ns));
            }
        }
    }
    for v in out.values_mut() {
        v.sort_unstable();
        v.dedup();
    }
    out
}

/// The table as JSON: `{"<stage>": {"p50", "p90", "p99", "max"}, ...}`.
pub fn latency_json(table: &[Row]) -> serde_json::Map<String, serde_json::Value> {
    table
        .iter()
        .map(|(n, v)| {
            (
                n.clone(),
                serde_json::json!({"p50": v[0], "p90": v[1], "p99": v[2], "max": v[3]}),
            )
        })
        .collect()
}

/// The table as text, with a header line naming the first column.
pub fn format_table(first: &str, table: &[Row]) -> String {
    let mut out = format!(
        "{first:<16} {:>9} {:>9} {:>9} {:>9}\n",
        "p50", "p90", "p99", "max"
    );
    for (name, v) in table {
        out += &format!(
            "{name:<16} {:>9.2} {:>9.2} {:>9.2} {:>9.2}\n",
            v[0], v[1], v[2], v[3]
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use sketchgrasp_ipc_types::StageStamp;

    #[test]
    fn latencies_and_hops_come_from_the_stamps() {
        let mut h = Header::default();
        h.stamp_mut(Stage::Camera).published_ns = 100;
        *h.stamp_mut(Stage::ImageEncoder) = StageStamp {
            received_ns: 110,
            computed_ns: 150,
            published_ns: 160,
        };
        h.stamp_mut(Stage::GraspExecutor).received_ns = 200;
        h.stamp_mut(Stage::GraspExecutor).published_ns = 250;
        assert_eq!(
            latencies(&h),
            vec![
                ("image_encoder", 50),
                ("grasp_executor", 50),
                ("end_to_end", 150)
            ]
        );
        assert_eq!(hop_gaps(&h), vec![("camera/frame", 10)]);
        let t = latency_table([&h, &h]);
        assert_eq!(t[0].0, "image_encoder");
        assert!((t[0].1[0] - 50e-6).abs() < 1e-9, "{t:?}");
        assert_eq!(t.last().unwrap().0, END_TO_END);
    }
}
