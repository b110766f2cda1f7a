"""A picture of what the live view shows, drawn by a client that is not Foxglove: the newest
message of each channel of a `--record-view` MCAP (or of a live `ws://` view) decoded against its
schema and drawn top-down, north up: the local map (grey), the current sweep (green), the
trajectory (red), keyframes (blue), surveyed targets (orange, with their ids), the vehicle (black
arrow), and the health bits as text.

    python3 examples/view_snapshot.py view.mcap -o view.png
    python3 examples/view_snapshot.py ws://127.0.0.1:8765 --seconds 5 -o view.png

Needs Pillow, mcap, protobuf, jsonschema, websockets (tests/python/requirements.txt)."""

import argparse
import math
import struct
import sys
import time
from pathlib import Path

from PIL import Image, ImageDraw

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "python"))
from foxglove_ws import Client, Decoder  # noqa: E402

TOPICS = {"/minenav/pose", "/tf", "/minenav/sweep", "/minenav/local_map", "/minenav/targets",
          "/minenav/trajectory", "/minenav/health", "/minenav/degeneracy", "/minenav/gnss"}


def latest_from_mcap(path):
    from mcap.reader import make_reader

    latest, decoders = {}, {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.id not in decoders:
                decoders[channel.id] = Decoder(channel.topic, channel.message_encoding, schema.name, schema.encoding, schema.data)
            latest[channel.topic] = decoders[channel.id].decode(message.data)
    return latest


def latest_from_ws(url, seconds):
    c = Client(url)
    c.read_advertisements(TOPICS)
    c.subscribe_all()
    latest, end = {}, time.monotonic() + seconds
    for topic, _, m in c.messages(timeout=seconds):
        latest[topic] = m
        if time.monotonic() > end:
            break
    c.close()
    return latest


def cloud_xy(msg):
    out = []
    for k in range(len(msg.data) // msg.point_stride):
        x, y, _ = struct.unpack_from("<fff", msg.data, k * msg.point_stride)
        out.append((x, y))
    return out


def draw(latest, out, size=1200):
    layers = {
        "map": cloud_xy(latest["/minenav/local_map"]) if "/minenav/local_map" in latest else [],
        "sweep": cloud_xy(latest["/minenav/sweep"]) if "/minenav/sweep" in latest else [],
        "trajectory": [(p.position.x, p.position.y) for p in latest["/minenav/trajectory"].poses]
        if "/minenav/trajectory" in latest else [],
    }
    keyframes, targets = [], []
    for e in latest.get("/minenav/targets", type("", (), {"entities": []})()).entities:
        if e.id == "keyframes":
            keyframes = [(s.pose.position.x, s.pose.position.y) for s in e.spheres]
        else:
            for s, t in zip(e.spheres, e.texts):
                targets.append((s.pose.position.x, s.pose.position.y, s.size.x / 2, t.text))
    pts = layers["map"] + layers["sweep"] + layers["trajectory"] + keyframes + [(t[0], t[1]) for t in targets]
    assert pts, "nothing to draw"
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    x0, x1, y0, y1 = min(xs) - 2, max(xs) + 2, min(ys) - 2, max(ys) + 2
    scale = size / max(x1 - x0, y1 - y0)
    w, h = int((x1 - x0) * scale) + 1, int((y1 - y0) * scale) + 60
    img = Image.new("RGB", (w, h), "white")
    d = ImageDraw.Draw(img)

    def px(x, y):
        return ((x - x0) * scale, (y1 - y) * scale)

    for x, y in layers["map"]:
        d.point(px(x, y), fill=(150, 150, 150))
    for x, y in layers["sweep"]:
        u, v = px(x, y)
        d.ellipse((u - 1, v - 1, u + 1, v + 1), fill=(0, 170, 0))
    if len(layers["trajectory"]) > 1:
        d.line([px(x, y) for x, y in layers["trajectory"]], fill=(220, 0, 0), width=3)
    for x, y in keyframes:
        u, v = px(x, y)
        d.ellipse((u - 4, v - 4, u + 4, v + 4), outline=(40, 90, 255), width=2)
    for x, y, r, text in targets:
        u, v = px(x, y)
        rr = max(6, r * scale)
        d.ellipse((u - rr, v - rr, u + rr, v + rr), fill=(255, 140, 0))
        d.text((u + rr + 3, v - 6), text, fill=(0, 0, 0))
    if "/minenav/pose" in latest:
        p = latest["/minenav/pose"].pose
        q = p.orientation
        yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
        u, v = px(p.position.x, p.position.y)
        tip = (u + 25 * math.cos(yaw), v - 25 * math.sin(yaw))
        d.line([(u, v), tip], fill=(0, 0, 0), width=4)
        d.ellipse((u - 6, v - 6, u + 6, v + 6), fill=(0, 0, 0))
    health = latest.get("/minenav/health", {})
    caption = "status: " + " ".join(health.get("status_names", [])) + f"   view: {health.get('view', {})}"
    d.text((8, h - 50), caption[:200], fill=(0, 0, 0))
    d.text((8, h - 30), "grey local map · green current sweep · red trajectory · blue keyframes · orange targets · north up", fill=(0, 0, 0))
    img.save(out)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("source", help="a --record-view MCAP file, or ws://HOST:PORT")
    ap.add_argument("-o", "--output", default="view.png")
    ap.add_argument("--seconds", type=float, default=5.0, help="ws: how long to listen")
    args = ap.parse_args()
    latest = latest_from_ws(args.source, args.seconds) if args.source.startswith("ws://") else latest_from_mcap(args.source)
    draw(latest, args.output)
    print(f"{args.output}: {', '.join(sorted(latest))}")


if __name__ == "__main__":
    main()
