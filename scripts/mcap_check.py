#!/usr/bin/env python3
"""Independent check of a sketchgrasp recording with the official Python `mcap` reader.

Usage: mcap_check.py FILE.mcap [--expect TOPIC=COUNT ...] [--allow-no-summary]

Checks, without any of the project's Rust code: the profile; every known topic's schema name,
schema encoding and message encoding; message counts (counted by reading every message, and
compared with the summary statistics); log times never going backwards; every JSON message
parsing; every protobuf message decoding with the descriptor set stored in the file (images sized
as they claim, annotations LINE_LOOP rectangles stamped exactly like an image of the recording).
Prints one JSON line with the counts; exits 1 with the reasons on any failure.
"""

import argparse
import json
import sys
from collections import Counter

from mcap.reader import NonSeekingReader, make_reader

PROFILE = "sketchgrasp"

# topic -> (schema name, schema encoding, message encoding)
KNOWN = {
    "/camera/frame/color": ("foxglove.RawImage", "protobuf", "protobuf"),
    "/camera/frame/depth": ("foxglove.RawImage", "protobuf", "protobuf"),
    "/camera/frame/calibration": ("foxglove.CameraCalibration", "protobuf", "protobuf"),
    "/camera/frame/header": ("sketchgrasp.Header", "jsonschema", "json"),
    "/sketch/query": ("sketchgrasp.SketchQuery", "jsonschema", "json"),
    "/sketch/features": ("sketchgrasp.Tensor", "jsonschema", "json"),
    "/image/features": ("sketchgrasp.Tensor", "jsonschema", "json"),
    "/grasp/detections": ("foxglove.ImageAnnotations", "protobuf", "protobuf"),
    "/grasp/detections/grasps": ("sketchgrasp.Detections", "jsonschema", "json"),
    "/grasp/command": ("sketchgrasp.GraspCommand", "jsonschema", "json"),
    "/grasp/outcome": ("sketchgrasp.GraspOutcome", "jsonschema", "json"),
    "/log": ("foxglove.Log", "protobuf", "protobuf"),
    # Derived by the recorder (recording/src/stats.rs): no message header of their own.
    "/sketchgrasp/latency": ("sketchgrasp.FrameLatency", "jsonschema", "json"),
    "/sketchgrasp/processes": ("sketchgrasp.Processes", "jsonschema", "json"),
}
HEADERLESS = {"/camera/frame/header", "/sketchgrasp/latency", "/sketchgrasp/processes"}

LINE_LOOP = 2  # foxglove.PointsAnnotation.Type.LINE_LOOP


def protobuf_class(schema):
    """The message class for a protobuf schema, built from the FileDescriptorSet in the file."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    added = set()
    while pending:
        ready = [f for f in pending if all(d in added for d in f.dependency)]
        if not ready:
            raise ValueError(f"schema {schema.name}: unresolvable imports in its descriptor set")
        for f in ready:
            pool.Add(f)
            added.add(f.name)
            pending.remove(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def stamp_ns(ts):
    return ts.seconds * 1_000_000_000 + ts.nanos


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file")
    ap.add_argument("--expect", action="append", default=[], metavar="TOPIC=COUNT")
    ap.add_argument("--allow-no-summary", action="store_true",
                    help="accept a file without summary (a killed recorder's)")
    args = ap.parse_args()

    errors = []
    expect = {}
    for e in args.expect:
        topic, _, n = e.rpartition("=")
        if not topic or not n.isdigit():
            ap.error(f"--expect wants TOPIC=COUNT, got {e!r}")
        expect[topic] = int(n)

    counts = Counter()
    classes = {}
    image_stamps = set()
    annotation_stamps = []
    with open(args.file, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        if header.profile != PROFILE:
            errors.append(f"profile is {header.profile!r}, expected {PROFILE!r}")
        try:
            summary = reader.get_summary()
        except Exception:  # noqa: BLE001 - a killed writer leaves garbage where the footer goes
            summary = None
        if summary is None:
            if not args.allow_no_summary:
                errors.append("the file has no summary section")
            f.seek(0)
            reader = NonSeekingReader(f)
        ended_early = None
        last_time = None
        messages = reader.iter_messages(log_time_order=False)
        while True:
            try:
                schema, channel, message = next(messages)
            except StopIteration:
                break
            except Exception as err:  # noqa: BLE001 - the end of a file without footer
                ended_early = f"{type(err).__name__}: {err}"
                if not args.allow_no_summary:
                    errors.append(f"reading stopped early: {ended_early}")
                break
            topic = channel.topic
            counts[topic] += 1
            if last_time is not None and message.log_time < last_time:
                errors.append(f"{topic}: log time {message.log_time} before {last_time}")
            last_time = message.log_time
            want = KNOWN.get(topic)
            got = (schema.name if schema else "", schema.encoding if schema else "",
                   channel.message_encoding)
            if want is None:
                errors.append(f"unexpected topic {topic} ({got})")
                continue
            if got != want:
                if counts[topic] == 1:
                    errors.append(f"{topic}: schema/encodings {got}, expected {want}")
                continue
            if channel.message_encoding == "json":
                try:
                    doc = json.loads(message.data)
                except ValueError as err:
                    errors.append(f"{topic}: message {counts[topic]} is not JSON: {err}")
                    continue
                if "header" not in doc and topic not in HEADERLESS:
                    errors.append(f"{topic}: message without a header")
                continue
            if schema.id not in classes:
                try:
                    classes[schema.id] = protobuf_class(schema)
                except Exception as err:  # noqa: BLE001 - report any descriptor problem
                    errors.append(f"{topic}: cannot build {schema.name} from its schema: {err}")
                    classes[schema.id] = None
            cls = classes[schema.id]
            if cls is None:
                continue
            try:
                msg = cls.FromString(message.data)
            except Exception as err:  # noqa: BLE001
                errors.append(f"{topic}: message {counts[topic]} does not decode: {err}")
                continue
            if schema.name == "foxglove.RawImage":
                want_enc = "rgb8" if topic.endswith("color") else "16UC1"
                if msg.encoding != want_enc or len(msg.data) != msg.step * msg.height:
                    errors.append(f"{topic}: {msg.encoding} image of {len(msg.data)} bytes, "
                                  f"step {msg.step}, height {msg.height}")
                if topic.endswith("color"):
                    image_stamps.add(stamp_ns(msg.timestamp))
            elif schema.name == "foxglove.ImageAnnotations":
                annotation_stamps.append(stamp_ns(msg.timestamp))
                for p in msg.points:
                    if p.type != LINE_LOOP or len(p.points) != 4:
                        errors.append(f"{topic}: a points annotation is not a 4-point LINE_LOOP")
                    if stamp_ns(p.timestamp) != stamp_ns(msg.timestamp):
                        errors.append(f"{topic}: a rectangle is stamped unlike its message")
                if len(msg.texts) != len(msg.points):
                    errors.append(f"{topic}: {len(msg.points)} rectangles, {len(msg.texts)} labels")

        if summary is not None and summary.statistics is not None:
            by_id = summary.statistics.channel_message_counts
            for cid, ch in summary.channels.items():
                if by_id.get(cid, 0) != counts[ch.topic]:
                    errors.append(f"{ch.topic}: summary says {by_id.get(cid, 0)} messages, "
                                  f"read {counts[ch.topic]}")

    if image_stamps:
        unmatched = [t for t in annotation_stamps if t not in image_stamps]
        if unmatched:
            errors.append(f"{len(unmatched)} annotation message(s) stamped unlike any image")
    for topic, n in expect.items():
        if counts[topic] != n:
            errors.append(f"{topic}: {counts[topic]} messages, expected {n}")

    print(json.dumps({"file": args.file, "profile": header.profile, "counts": dict(counts),
                      "summary": summary is not None, "ended_early": ended_early,
                      "ok": not errors}))
    for e in errors:
        print(f"mcap_check: {e}", file=sys.stderr)
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
