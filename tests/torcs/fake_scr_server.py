"""A scripted SCR server on a loopback UDP port, for testing the client and env without TORCS."""

from __future__ import annotations

import socket
import threading
from collections.abc import Callable
from typing import Any

from sorl.envs.torcs.scr import format_sensors, parse_action

Script = Callable[[int, dict[str, float] | None], dict[str, Any] | bytes | None]


def sensors(**over: Any) -> dict[str, Any]:
    """A plausible sorlbridge observation (car at rest on the centre line)."""
    s: dict[str, Any] = {
        "angle": 0.0, "curLapTime": 0.0, "damage": 0.0, "distFromStart": 2040.0,
        "distRaced": 0.0, "fuel": 94.0, "gear": 0.0, "lastLapTime": 0.0,
        "opponents": [200.0] * 36, "racePos": 1.0, "rpm": 942.0, "speedX": 0.0,
        "speedY": 0.0, "speedZ": 0.0, "track": [7.5] + [20.0] * 17 + [7.5],
        "trackPos": 0.0, "wheelSpinVel": [0.0] * 4, "z": 0.34, "focus": [-1.0] * 5,
        "step": 0.0, "time": 0.0, "collision": 0.0, "state": 0.0, "x": 0.0, "y": 0.0,
        "yaw": 0.0,
    }  # fmt: skip
    s.update(over)
    return s


class FakeScrServer:
    """Answers ``init`` with ``***identified***``, then sends ``script(step, last_action)`` and
    waits for an action, step after step. ``script`` returns a sensors dict (``step`` is filled
    in unless ``send_step`` is False), raw bytes (sent as is, no wait), or None (end: send
    ``***shutdown***``). ``meta 1`` is answered with ``***restart***`` and a new handshake."""

    def __init__(self, script: Script, *, send_step: bool = True, port: int = 0,
                 delay_bind: float = 0.0, reply_timeout: float = 2.0) -> None:
        self.script = script
        self.send_step = send_step
        self.reply_timeout = reply_timeout
        self.actions: list[dict[str, float]] = []
        self.inits = 0
        self.restarts = 0
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._delay = delay_bind
        self.port = port or _free()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        if self._delay:
            self._stop.wait(self._delay)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", self.port))
        sock.settimeout(0.05)
        self._ready.set()
        client = None
        step = 0
        last: dict[str, float] | None = None
        identified = False
        while not self._stop.is_set():
            if identified:
                out = self.script(step, last)
                if out is None:
                    sock.sendto(b"***shutdown***", client)
                    identified = False
                    continue
                if isinstance(out, bytes):
                    sock.sendto(out, client)
                    step += 1
                    continue
                if self.send_step:
                    out = {**out, "step": float(step)}
                else:
                    out = {k: v for k, v in out.items() if k != "step"}
                sock.sendto(format_sensors(out), client)
            try:
                data, addr = self._recv_until(sock, self.reply_timeout if identified else 0.05)
            except TimeoutError:
                if identified:
                    step += 1  # the robot steps on with the last action
                continue
            if b"(init" in data:
                self.inits += 1
                client = addr
                sock.sendto(b"***identified***", addr)
                if not identified:
                    identified, step, last = True, 0, None
                continue
            if not identified:
                continue
            act = parse_action(data)
            if act.get("meta", 0) == 1:
                self.restarts += 1
                sock.sendto(b"***restart***", addr)
                identified = False
                continue
            self.actions.append(act)
            last = act
            step += 1
        sock.close()

    def _recv_until(self, sock: socket.socket, timeout: float) -> tuple[bytes, Any]:
        import time

        deadline = time.monotonic() + timeout
        while not self._stop.is_set():
            try:
                return sock.recvfrom(8192)
            except TimeoutError:
                if time.monotonic() >= deadline:
                    raise
        raise TimeoutError

    def wait_ready(self, timeout: float = 2.0) -> bool:
        return self._ready.wait(timeout)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)

    def __enter__(self) -> FakeScrServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _free() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port
