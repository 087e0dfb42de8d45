"""``posegrasp bench sim``: depth frames/s per camera and the real-time factor achieved.

Runs the real ``posegrasp sim`` process for each case (resolution x camera set),
counts the depth frames it publishes through a Zenoh subscriber, and reads the
sim clock to get the real-time factor it sustained. Prints a table and writes JSON.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from messages import keys
from messages.types import Clock, DepthImage
from runtime.config import dumps_toml
from runtime.node import Node
from runtime.ports import free_port
from runtime.zenoh_io import ZenohSettings
from tools.bench.machine import machine_info

__all__ = ["run_bench_sim", "CASES"]

ROOT = Path(__file__).resolve().parents[2]

FIXED = {"camera_id": "fixed"}
WRIST = {"camera_id": "wrist", "mount": "panda_hand"}
#: (label, width, height, camera set)
CASES = [
    ("640x480 fixed", 640, 480, (FIXED,)),
    ("320x240 fixed", 320, 240, (FIXED,)),
    ("640x480 fixed+wrist", 640, 480, (FIXED, WRIST)),
    ("320x240 fixed+wrist", 320, 240, (FIXED, WRIST)),
]


@dataclass
class _Count:
    frames: dict = field(default_factory=dict)
    clock: list = field(default_factory=list)  # (wall s, sim s)
    lock: threading.Lock = field(default_factory=threading.Lock)


def _run_case(
    width: int,
    height: int,
    cams: tuple[dict, ...],
    rate_hz: float,
    seconds: float,
    rtf: float,
    warmup_s: float,
) -> dict:
    port = free_port()
    cameras = [dict(c, width_px=width, height_px=height, rate_hz=rate_hz) for c in cams]
    cfg = {"scenario": {"cameras": cameras}, "sim": {"real_time_factor": rtf}}
    with tempfile.TemporaryDirectory(prefix="posegrasp-bench-") as tmp:
        path = Path(tmp) / "bench.toml"
        path.write_text(dumps_toml(cfg))
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "tools.cli",
                "sim",
                "--config",
                str(path),
                "--listen",
                f"tcp/127.0.0.1:{port}",
                "--log-level",
                "WARNING",
            ],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        node = Node("bench", ZenohSettings.loopback_peer(port))
        c = _Count()
        measuring = threading.Event()
        try:
            for cam in cameras:
                cid = cam["camera_id"]
                c.frames[cid] = 0

                def on_depth(d: DepthImage, cid=cid) -> None:
                    if measuring.is_set():
                        with c.lock:
                            c.frames[cid] += 1

                node.subscribe(keys.camera_topic("depth", cid)[0], DepthImage, on_depth)

            def on_clock(k: Clock) -> None:
                if measuring.is_set():
                    with c.lock:
                        c.clock.append((time.monotonic(), k.stamp_s))

            node.subscribe("clock", Clock, on_clock)
            t_end = time.monotonic() + 120.0
            while node.counters.get("received/clock", 0) == 0:  # sim up and publishing
                if proc.poll() is not None or time.monotonic() > t_end:
                    out = proc.stdout.read() if proc.stdout else ""
                    raise RuntimeError(f"sim did not start (exit {proc.poll()}):\n{out[-3000:]}")
                time.sleep(0.1)
            time.sleep(warmup_s)
            measuring.set()
            t0 = time.monotonic()
            time.sleep(seconds)
            measuring.clear()
            wall = time.monotonic() - t0
        finally:
            node.close()
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
                try:
                    proc.wait(15)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait(5)
    clk = c.clock
    achieved = (clk[-1][1] - clk[0][1]) / (clk[-1][0] - clk[0][0]) if len(clk) > 1 else 0.0
    sim_s = clk[-1][1] - clk[0][1] if len(clk) > 1 else 0.0
    return {
        "width_px": width,
        "height_px": height,
        "cameras": [x["camera_id"] for x in cameras],
        "requested_rate_hz": rate_hz,
        "requested_rtf": rtf,
        "wall_s": round(wall, 2),
        "fps_wall": {k: round(v / wall, 2) for k, v in c.frames.items()},
        "fps_sim": {k: round(v / sim_s, 2) if sim_s else 0.0 for k, v in c.frames.items()},
        "rtf_achieved": round(achieved, 3),
    }


def run_bench_sim(args) -> int:
    results = []
    machine = machine_info()
    print(f"posegrasp bench sim — {machine['cpus']} cpus, {machine['cpu']}")
    print(
        f"each case: {args.seconds:.0f} s after {args.warmup:.0f} s warm-up, cameras requested at "
        f"{args.rate_hz:.0f} Hz (sim time), real-time factor {args.rtf}"
    )
    hdr = f"{'case':24s} {'camera':8s} {'fps (wall)':>10s} {'fps (sim)':>10s} {'RTF':>6s}"
    print(hdr)
    print("-" * len(hdr))
    for label, w, h, cams in CASES:
        if args.cases and label not in args.cases:
            continue
        r = _run_case(w, h, cams, args.rate_hz, args.seconds, args.rtf, args.warmup)
        r["case"] = label
        results.append(r)
        for i, cid in enumerate(r["cameras"]):
            print(
                f"{label if i == 0 else '':24s} {cid:8s} {r['fps_wall'][cid]:10.2f} "
                f"{r['fps_sim'][cid]:10.2f} {r['rtf_achieved'] if i == 0 else '':>6}"
            )
        sys.stdout.flush()
    out = {"bench": "sim", "machine": machine, "seconds": args.seconds, "results": results}
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0
