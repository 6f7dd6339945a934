"""Hostile datagrams to the real sorlbridge robot while a client drives (loopback only).

Random bytes, truncated messages, 64 KB datagrams, NaN/inf/1e308 actions, wrong step numbers and
malformed inits, from the client's own socket and from a foreign one, plus valid inits and actions
from the foreign socket (which must not take the race over). The robot must neither crash nor hang,
every observation must be finite, its memory must stay flat, and it must listen on 127.0.0.1 only.
Bounded by count and by time, whichever comes first; not part of the test suite.

    .venv/bin/python benchmarks/fuzz_robot.py [--datagrams 1000000] [--seconds 240] [--out PATH]

Exit status 0 when every check passed.
"""

from __future__ import annotations

import argparse
import math
import random
import socket
import sys
import time
from pathlib import Path

from _common import write_json

from sorl.envs.torcs.controllers import pcontroller
from sorl.envs.torcs.launcher import TorcsLauncher
from sorl.envs.torcs.scr import DEFAULT_ANGLES, ScrClosed, ScrTimeout, format_init


def _init() -> bytes:
    return format_init(DEFAULT_ANGLES, "SCR")


def hostile(rng: random.Random, step: int, init: bytes) -> bytes:
    """One hostile datagram (never a valid action for ``step``)."""
    kind = rng.randrange(9)
    if kind == 0:
        return bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 600)))
    if kind == 1:  # a valid action cut short
        msg = f"(accel 0.5)(brake 0)(gear 0)(steer 0.1)(meta 0)(step {step})".encode()
        return msg[: rng.randrange(len(msg))]
    if kind == 2:
        return bytes([rng.getrandbits(8)]) * 65000  # oversized: above the robot's 4096 bytes
    if kind == 3:
        bad = rng.choice(["nan", "inf", "-inf", "1e308", "-1e308", "1e999", "NaN"])
        return f"(accel {bad})(brake 0)(steer {bad})(step {step})".encode()
    if kind == 4:  # the answer to another step
        other = step + rng.choice([-3, -1, 1, 7, 10**9])
        return f"(accel 1)(brake 0)(steer 1)(step {other})".encode()
    if kind == 5:
        return init[: rng.randrange(len(init))] + b"(init 999 nan"
    if kind == 6:
        return b"(" * rng.randrange(1, 2000)
    if kind == 7:
        # meta stays 0: from the client's own address a non-zero meta is a real restart request
        return f"(gear {rng.choice(['99', '-5', '1.5', 'x'])})(meta 0)(step {step})".encode()
    return b"\x00" * rng.randrange(0, 64)


def rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return -1


def bound_addresses(port: int) -> list[str]:
    """Local addresses of the UDP sockets on ``port`` (from /proc/net/udp{,6})."""
    out = []
    for name in ("udp", "udp6"):
        try:
            rows = Path(f"/proc/net/{name}").read_text().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            local = row.split()[1]
            addr, p = local.rsplit(":", 1)
            if int(p, 16) == port:
                if name == "udp":
                    b = bytes.fromhex(addr)[::-1]
                    out.append(socket.inet_ntoa(b))
                else:
                    out.append(f"[{addr}]")
    return out


def run(datagrams: int, seconds: float, per_step: int, seed: int) -> dict:
    rng = random.Random(seed)
    init = _init()
    launcher = TorcsLauncher("road/g-track-1", reply_timeout_ms=2000, max_timeouts=0)
    foreign = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    res: dict = {"datagrams_target": datagrams, "seconds_limit": seconds, "per_step": per_step}
    try:
        proc, client = launcher.launch()
        port = launcher.port
        res["bound"] = bound_addresses(port)
        addr = ("127.0.0.1", port)
        sent = own = steps = nonfinite = foreign_inits = 0
        rss = [rss_kb(proc.pid)]
        worst_gap = 0.0
        t0 = time.monotonic()
        last = t0
        while sent < datagrams and time.monotonic() - t0 < seconds:
            obs = client.recv_obs(5.0)  # ScrTimeout: the robot hung
            now = time.monotonic()
            worst_gap = max(worst_gap, now - last)
            last = now
            step = int(obs.get("step", steps))
            vals = [v for v in obs.values() if isinstance(v, float)]
            vals += [x for v in obs.values() if isinstance(v, list) for x in v]
            nonfinite += sum(not math.isfinite(x) for x in vals)
            for _ in range(per_step):
                if rng.random() < 0.01:
                    foreign.sendto(init, addr)  # a valid init: must be ignored
                    foreign_inits += 1
                elif rng.random() < 0.05:  # a valid action, or an end of race: ignored too
                    meta = rng.choice([0, 1])
                    msg = f"(accel 0)(brake 1)(steer 1)(meta {meta})(step {step})"
                    foreign.sendto(msg.encode(), addr)
                else:
                    foreign.sendto(hostile(rng, step, init), addr)
                sent += 1
            client.send_raw(hostile(rng, step, init))  # from the client's own address
            own += 1
            sent += 1
            steer, accel, brake = (float(x) for x in pcontroller(obs))
            client.send_action(steer, accel, brake, gear=0, autogear=True)
            steps += 1
            if steps % 5000 == 0:
                rss.append(rss_kb(proc.pid))
        rss.append(rss_kb(proc.pid))
        elapsed = time.monotonic() - t0
        ended = client.request_restart(timeout=5.0)
        deadline = time.monotonic() + 10
        while proc.alive() and time.monotonic() < deadline:
            time.sleep(0.05)
        summary = [ln for ln in proc.output(4000).splitlines() if "foreign" in ln]
        res.update(
            datagrams_sent=sent, from_own_socket=own, foreign_valid_inits=foreign_inits,
            steps=steps, seconds=round(elapsed, 1), datagrams_per_s=round(sent / elapsed),
            worst_gap_s=round(worst_gap, 3), nonfinite_values=nonfinite,
            rss_kb_first=rss[0], rss_kb_last=rss[-1], rss_kb_max=max(rss),
            ended_with=ended, exit_status=proc.proc.returncode,
            robot_summary=summary[-1] if summary else None,
        )  # fmt: skip
        client.close()
    except (ScrTimeout, ScrClosed) as exc:
        res["failure"] = f"the robot stopped answering: {exc!r}"
    finally:
        foreign.close()
        launcher.close()
    res["ok"] = bool(
        "failure" not in res
        and res.get("nonfinite_values") == 0
        and res.get("exit_status") == 0
        and res.get("bound") == ["127.0.0.1"]
        and res.get("rss_kb_last", 1e9) <= 1.2 * res.get("rss_kb_first", 0) + 2048
    )
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--datagrams", type=int, default=1_000_000)
    ap.add_argument("--seconds", type=float, default=240.0)
    ap.add_argument("--per-step", type=int, default=4, help="foreign datagrams per step")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="benchmarks/out/fuzz_robot.json")
    a = ap.parse_args()
    res = run(a.datagrams, a.seconds, a.per_step, a.seed)
    for k, v in res.items():
        print(f"{k}: {v}")
    write_json(a.out, res)
    return 0 if res["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
