#!/usr/bin/env python3
"""Independent reader for actorcast logs: decodes EVERY message of an MCAP log with the PyPI `mcap`
and `mcap-protobuf-support` packages (schemas come only from the descriptors embedded in the file)
and checks expectations given on the command line.

Usage: check_log.py LOG [EXPECT ...]
  count:/topic=N            number of messages on /topic
  scene_id=ID               /scene_info scene_id
  objects=N                 total objects over all /tracks frames
  object:STEP:ID:x=V        x (or y, heading, length, width) of object ID in the /tracks frame of STEP (|diff| < 1e-9)
  schema:/topic=NAME        schema name of /topic
  predictions=N             total trajectories over all /predictions messages
  point:STEP:ACTOR:H:x=V    x (or y, sigma) of point H of ACTOR's trajectory in the /predictions message of STEP (|diff| < 1e-9)
Exit status 0 when every expectation holds; prints one line per failure otherwise.
"""
import sys
from collections import Counter

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def main(argv):
    if len(argv) < 2:
        print(__doc__)
        return 2
    path, expects = argv[1], argv[2:]
    counts = Counter()
    schemas = {}
    scene_id = None
    objects = 0
    predictions = 0
    frames = {}
    trajectories = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None, "no summary section"
        assert summary.chunk_indexes, "no chunk indexes"
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] += 1
            schemas[channel.topic] = schema.name
            if channel.topic == "/scene_info":
                scene_id = decoded.scene_id
            elif channel.topic == "/tracks":
                objects += len(decoded.objects)
                assert message.log_time == round(decoded.t * 1e9), (message.log_time, decoded.t)
                frames[decoded.step] = {o.id: o for o in decoded.objects}
            elif channel.topic == "/predictions":
                predictions += len(decoded.trajectories)
                for t in decoded.trajectories:
                    assert not t.has_sigma or len(t.sigma) == len(t.points)
                    trajectories[(decoded.step, t.actor)] = t
            elif schema.name == "foxglove.SceneUpdate":
                assert len(decoded.entities) >= 1
        stats = summary.statistics
        assert stats.message_count == sum(counts.values()), (stats.message_count, counts)
    failures = []
    for e in expects:
        key, _, want = e.partition("=")
        if key.startswith("count:"):
            got = counts[key[len("count:"):]]
            ok = got == int(want)
        elif key.startswith("schema:"):
            got = schemas.get(key[len("schema:"):])
            ok = got == want
        elif key == "scene_id":
            got = scene_id
            ok = got == want
        elif key == "objects":
            got = objects
            ok = got == int(want)
        elif key == "predictions":
            got = predictions
            ok = got == int(want)
        elif key.startswith("object:"):
            _, step, oid, field = key.split(":")
            o = frames.get(int(step), {}).get(int(oid))
            if o is None:
                got, ok = None, False
            else:
                got = {"x": o.position.x, "y": o.position.y}.get(field, None)
                if got is None:
                    got = getattr(o, field)
                ok = abs(got - float(want)) < 1e-9
        elif key.startswith("point:"):
            _, step, actor, h, field = key.split(":")
            t = trajectories.get((int(step), int(actor)))
            if t is None or int(h) >= len(t.points):
                got, ok = None, False
            else:
                got = t.sigma[int(h)] if field == "sigma" else getattr(t.points[int(h)], field)
                ok = abs(got - float(want)) < 1e-9
        else:
            got, ok = "unknown expectation", False
        if not ok:
            failures.append(f"{e}: got {got}")
    print(f"{path}: {sum(counts.values())} messages decoded on {len(counts)} topics: {dict(sorted(counts.items()))}")
    for f in failures:
        print("FAIL", f)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
