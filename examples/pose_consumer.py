#!/usr/bin/env python3
"""A consumer of minenav's pose over iceoryx2 (docs/formats.md).

Waits on the pose event, reads every pose published since, prints one JSON object per pose
(t_ns, seq, position_m in G, quaternion_xyzw, status, ...) and exits after --count N.

    python3 examples/pose_consumer.py [--config C.toml] [--prefix minenav] [--count 10]

--config reads the service prefix from the config's [daemon] section.
"""

import argparse
import ctypes
import json
import sys
import time

import iceoryx2 as iox2

PAYLOAD_VERSION = 3


class PoseV3(ctypes.Structure):
    """minenav::PoseV3, byte for byte (docs/formats.md): 448 bytes, no padding."""

    _fields_ = [
        ("version", ctypes.c_uint32),
        ("status", ctypes.c_uint32),
        ("seq", ctypes.c_uint64),
        ("t_ns", ctypes.c_int64),
        ("position_m", ctypes.c_double * 3),
        ("geodetic", ctypes.c_double * 3),
        ("quaternion_xyzw", ctypes.c_double * 4),
        ("velocity_mps", ctypes.c_double * 3),
        ("angular_rate_rad_s", ctypes.c_double * 3),
        ("covariance", ctypes.c_double * 36),
        ("instance_id", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        """The name the Rust side declares (`#[type_name("minenav::PoseV3")]`)."""
        return "minenav::PoseV3"


assert ctypes.sizeof(PoseV3) == 448


def prefix_from_config(path: str) -> str:
    try:
        import tomllib
    except ModuleNotFoundError:  # Python < 3.11
        import tomli as tomllib
    with open(path, "rb") as f:
        cfg = tomllib.load(f)
    return cfg.get("daemon", {}).get("service_prefix", "minenav")


def version_verifier():
    return iox2.AttributeVerifier.new().require(
        iox2.AttributeKey.new("version"), iox2.AttributeValue.new(str(PAYLOAD_VERSION))
    )


def open_services(node, prefix: str, deadline: float):
    name = iox2.ServiceName.new(prefix + "/pose")
    while True:
        try:
            pose = (
                node.service_builder(name)
                .publish_subscribe(PoseV3)
                .open_with_attributes(version_verifier())
            )
            event = node.service_builder(name).event().open_with_attributes(version_verifier())
            return pose.subscriber_builder().create(), event.listener_builder().create()
        except (iox2.PublishSubscribeOpenError, iox2.EventOpenError):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)  # the daemon is not up yet


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", help="minenav config (reads [daemon] service_prefix)")
    ap.add_argument("--prefix", help="iceoryx2 service prefix (default minenav)")
    ap.add_argument("--count", type=int, help="exit after this many poses")
    ap.add_argument("--timeout-s", type=float, default=60.0)
    args = ap.parse_args()
    prefix = args.prefix or (prefix_from_config(args.config) if args.config else "minenav")
    deadline = time.monotonic() + args.timeout_s
    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    subscriber, listener = open_services(node, prefix, deadline)
    printed = 0
    while time.monotonic() < deadline:
        listener.timed_wait(iox2.Duration.from_millis(100))
        while True:
            sample = subscriber.receive()
            if sample is None:
                break
            p = sample.payload().contents
            print(
                json.dumps(
                    {
                        "t_ns": p.t_ns,
                        "seq": p.seq,
                        "instance_id": p.instance_id,
                        "position_m": list(p.position_m),
                        "quaternion_xyzw": list(p.quaternion_xyzw),
                        "velocity_mps": list(p.velocity_mps),
                        "geodetic": list(p.geodetic),
                        "status": p.status,
                        "version": p.version,
                    }
                ),
                flush=True,
            )
            printed += 1
            if args.count is not None and printed >= args.count:
                return 0
    print(f"timed out after {printed} poses", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
