#!/usr/bin/env python3
"""Smoke test of sorlbridge with a throw-away stdlib client (no sorl imports).

Launches torcs-bin on road/g-track-1 with the overlay that scripts/install-torcs.sh built, does
the SCR handshake, drives with a proportional controller, and reports steps/s. Subcommands:

  drive     [--steps N]        drive N steps (default 3000), check the car stays on the track,
                               then meta 1 and time the process exit
  speed     [--steps N]        request/reply throughput only
  twin                         two instances side by side on different ports
  busy                         a second instance on a port in use must fail clearly
  fuzz      [--packets N]      random datagrams while driving: the robot must survive
  vanish                       the client stops answering: the process must exit on its own
  nohandshake                  no client at all: the process must exit on its own
  plain                        a plain SCR client (no step, no autogear) drives
  all                          everything above

Exit status 0 when every check passed.
"""

from __future__ import annotations

import argparse
import math
import os
import random
import socket
import subprocess
import sys
import time

TORCS_BIN = "/usr/lib/x86_64-linux-gnu/torcs/torcs-bin"
TORCS_LIB = "/usr/lib/x86_64-linux-gnu/torcs/lib"
DATA = "/usr/share/games/torcs"
HOME = os.environ.get("SORL_TORCS_HOME") or os.path.join(
    os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "sorl", "torcs"
)
RACE = os.path.join(HOME, "races", "g-track-1.xml")
INIT = b"SCR(init -90 -75 -60 -45 -30 -20 -15 -10 -5 0 5 10 15 20 30 45 60 75 90)"


def launch(port: int, timeout_ms: int = 10000, max_timeouts: int | None = None,
           stderr=subprocess.PIPE) -> subprocess.Popen:
    env = dict(os.environ, SORL_BRIDGE_PORT=str(port), SORL_BRIDGE_TIMEOUT_MS=str(timeout_ms),
               LD_LIBRARY_PATH=TORCS_LIB)
    if max_timeouts is not None:
        env["SORL_BRIDGE_MAX_TIMEOUTS"] = str(max_timeouts)
    cmd = [TORCS_BIN, "-l", f"{HOME}/local", "-L", f"{HOME}/libs", "-D", f"{HOME}/data",
           "-r", os.path.abspath(RACE)]
    return subprocess.Popen(cmd, cwd=DATA, env=env, stdout=subprocess.DEVNULL, stderr=stderr,
                            text=True)


def parse(data: bytes) -> dict[str, list[float]]:
    text = data.decode("ascii").strip("\x00 \n")
    out = {}
    for piece in text[1:-1].split(")("):
        name, *vals = piece.split()
        out[name] = [float(v) for v in vals]
    return out


class Client:
    def __init__(self, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect(("127.0.0.1", port))

    def handshake(self, timeout: float = 10.0) -> float:
        t0 = time.monotonic()
        self.sock.settimeout(0.05)
        while time.monotonic() - t0 < timeout:
            try:
                self.sock.send(INIT)
                data = self.sock.recv(8192)
            except (ConnectionRefusedError, TimeoutError):
                continue
            if data.strip(b"\x00") == b"***identified***":
                return time.monotonic() - t0
        raise RuntimeError("no handshake")

    def recv(self, timeout: float = 5.0) -> bytes:
        self.sock.settimeout(timeout)
        while True:
            data = self.sock.recv(8192)
            if data.strip(b"\x00") != b"***identified***":
                return data

    def act(self, steer, accel, brake, step, gear=0, meta=0, autogear=1):
        msg = (f"(accel {accel:.4f})(brake {brake:.4f})(gear {gear})(steer {steer:.4f})"
               f"(clutch 0)(focus 0)(meta {meta})(autogear {autogear})(step {step})")
        self.sock.send(msg.encode())


def controller(o: dict[str, list[float]], target_kmh: float = 70.0):
    steer = o["angle"][0] * 10 / math.pi - 0.10 * o["trackPos"][0]
    v = o["speedX"][0]
    accel = max(0.0, min(1.0, 0.1 * (target_kmh - v)))
    brake = max(0.0, min(1.0, 0.05 * (v - target_kmh - 5)))
    return max(-1.0, min(1.0, steer)), accel, brake


def drive(client: Client, steps: int, check: bool = True, fuzz_port: int | None = None,
          fuzz_every: int = 0) -> dict:
    worst = 0.0
    stats = {"min_track": 1e9, "max_speed": 0.0, "collisions": 0}
    fz = socket.socket(socket.AF_INET, socket.SOCK_DGRAM) if fuzz_port else None
    rng = random.Random(1)
    t0 = time.perf_counter()
    o = None
    for i in range(steps):
        data = client.recv()
        if data.startswith(b"***"):
            raise RuntimeError(f"server ended at step {i}: {data!r}")
        o = parse(data)
        assert int(o["step"][0]) == i, (o["step"], i)
        assert len(o["track"]) == 19 and len(o["opponents"]) == 36
        worst = max(worst, abs(o["trackPos"][0]))
        stats["min_track"] = min(stats["min_track"], min(o["track"]))
        stats["max_speed"] = max(stats["max_speed"], o["speedX"][0])
        stats["collisions"] += int(o["collision"][0] != 0)
        s, a, b = controller(o)
        client.act(s, a, b, i)
        if fz and fuzz_every and i % fuzz_every == 0:
            kind = rng.randrange(4)
            if kind == 0:
                pkt = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
            elif kind == 1:
                pkt = b"(" * rng.randrange(1, 5000)
            elif kind == 2:
                pkt = b"(accel 1)(steer " + str(rng.random()).encode() + b"(meta 1"
            else:
                pkt = bytes(rng.randrange(256) for _ in range(5000))
            fz.sendto(pkt, ("127.0.0.1", fuzz_port))
            # also garbage from the identified client's own socket (parsed, must be ignored)
            if kind == 0:
                client.sock.send(pkt)
    dt = time.perf_counter() - t0
    stats.update(steps=steps, seconds=dt, steps_per_s=steps / dt, worst_trackpos=worst,
                 dist=o["distRaced"][0] if o else 0.0, last=o)
    if check and worst > 1.0:
        raise RuntimeError(f"left the track: |trackPos| reached {worst:.2f}")
    return stats


def finish(client: Client, proc: subprocess.Popen, step: int) -> tuple[str, float]:
    client.act(0, 0, 1, step, meta=1)
    t0 = time.perf_counter()
    while True:  # the observation of `step` may already be queued: skip it
        reply = client.recv(5.0).strip(b"\x00").decode()
        if reply.startswith("***"):
            break
    proc.wait(10)
    return reply, time.perf_counter() - t0


def cmd_drive(args) -> None:
    p = launch(args.port)
    c = Client(args.port)
    hs = c.handshake()
    st = drive(c, args.steps)
    reply, dt = finish(c, p, args.steps)
    err = p.stderr.read()
    print(f"drive: handshake {hs*1000:.0f} ms; {st['steps']} steps, {st['steps_per_s']:.0f} "
          f"steps/s, {st['dist']:.0f} m, max |trackPos| {st['worst_trackpos']:.2f}, max speed "
          f"{st['max_speed']:.1f} km/h, min range {st['min_track']:.2f} m, steps with collision "
          f"{st['collisions']}; meta 1 -> {reply!r}, exit {p.returncode} after {dt*1000:.0f} ms")
    print("  robot: " + err.strip().replace("\n", "\n  robot: "))
    assert reply == "***restart***" and p.returncode == 0


def cmd_speed(args) -> None:
    p = launch(args.port)
    c = Client(args.port)
    c.handshake()
    st = drive(c, args.steps, check=False)
    finish(c, p, args.steps)
    print(f"speed: {st['steps']} steps in {st['seconds']:.2f} s = {st['steps_per_s']:.0f} steps/s")


def cmd_twin(args) -> None:
    pa, pb = launch(args.port), launch(args.port + 1)
    ca, cb = Client(args.port), Client(args.port + 1)
    ca.handshake()
    cb.handshake()
    for i in range(500):
        for c in (ca, cb):
            o = parse(c.recv())
            assert int(o["step"][0]) == i
            c.act(*controller(o), i)
    ra, _ = finish(ca, pa, 500)
    rb, _ = finish(cb, pb, 500)
    print(f"twin: ports {args.port},{args.port+1}: 500 steps each, {ra} / {rb}, exits "
          f"{pa.returncode}/{pb.returncode}")
    assert pa.returncode == 0 and pb.returncode == 0


def cmd_busy(args) -> None:
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind(("127.0.0.1", args.port))
    t0 = time.perf_counter()
    p = launch(args.port)
    p.wait(20)
    dt = time.perf_counter() - t0
    err = p.stderr.read()
    blocker.close()
    print(f"busy: exit {p.returncode} after {dt*1000:.0f} ms, stderr: "
          f"{[ln for ln in err.splitlines() if 'sorlbridge' in ln]}")
    assert p.returncode != 0 and f"sorlbridge: port {args.port} in use" in err


def cmd_fuzz(args) -> None:
    # 1) before the handshake, 2) while driving from a foreign socket and from the client's own.
    p = launch(args.port)
    fz = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = random.Random(7)
    t_end = time.monotonic() + 0.3
    n = 0
    while time.monotonic() < t_end:
        try:
            fz.sendto(bytes(rng.randrange(256) for _ in range(rng.randrange(0, 600))),
                      ("127.0.0.1", args.port))
            n += 1
        except ConnectionRefusedError:
            pass
        time.sleep(0.001)
    c = Client(args.port)
    c.handshake()
    st = drive(c, 2000, fuzz_port=args.port, fuzz_every=2)
    reply, _dt = finish(c, p, 2000)
    err = p.stderr.read()
    print(f"fuzz: {n} random datagrams before the handshake, ~2000 during 2000 steps; drove "
          f"{st['steps']} steps, {reply}, exit {p.returncode}")
    print("  robot: " + err.strip().replace("\n", "\n  robot: "))
    assert p.returncode == 0


def cmd_vanish(args) -> None:
    p = launch(args.port, timeout_ms=args.timeout_ms)
    c = Client(args.port)
    c.handshake()
    drive(c, 200, check=False)
    c.sock.close()  # the client is gone
    t0 = time.perf_counter()
    p.wait(60)
    dt = time.perf_counter() - t0
    err = p.stderr.read()
    print(f"vanish: timeout {args.timeout_ms} ms: process exited {p.returncode} "
          f"{dt:.2f} s after the client went away")
    print("  robot: " + err.strip().replace("\n", "\n  robot: "))
    assert p.returncode == 0


def cmd_nohandshake(args) -> None:
    t0 = time.perf_counter()
    p = launch(args.port, timeout_ms=args.timeout_ms)
    p.wait(60)
    dt = time.perf_counter() - t0
    err = p.stderr.read()
    print(f"nohandshake: timeout {args.timeout_ms} ms: exit {p.returncode} after {dt:.2f} s: "
          f"{[ln for ln in err.splitlines() if 'sorlbridge' in ln]}")
    assert p.returncode == 0 and "no client identified" in err


def cmd_plain(args) -> None:
    # A plain SCR client: no (step), no (autogear), explicit gears, trailing NUL.
    p = launch(args.port)
    c = Client(args.port)
    c.handshake()
    for _i in range(300):
        o = parse(c.recv())
        s, a, b = controller(o, 40.0)
        c.sock.send(f"(accel {a})(brake {b})(gear 1)(steer {s})(clutch 0)(focus 0)(meta 0)\0"
                    .encode())
    gear, v = int(o["gear"][0]), o["speedX"][0]
    c.sock.send(b"(meta 1)")
    while not c.recv(5.0).startswith(b"***"):
        pass
    p.wait(10)
    print(f"plain: 300 steps without step/autogear: gear {gear}, {v:.1f} km/h, exit {p.returncode}")
    assert p.returncode == 0 and gear == 1 and v > 20


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("what", choices=["drive", "speed", "twin", "busy", "fuzz", "vanish",
                                     "nohandshake", "plain", "all"])
    ap.add_argument("--port", type=int, default=3917)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--timeout-ms", type=int, default=500)
    ap.add_argument("--race", default=RACE, help="race XML (default: %(default)s)")
    args = ap.parse_args()
    globals()["RACE"] = args.race
    every = ["drive", "speed", "twin", "busy", "fuzz", "vanish", "nohandshake", "plain"]
    todo = every if args.what == "all" else [args.what]
    for name in todo:
        globals()[f"cmd_{name}"](args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
