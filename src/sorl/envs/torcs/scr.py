"""The SCR (Simulated Car Racing championship) text protocol: parse, format, and a UDP client.

Messages are runs of ``(name v1 v2 ...)`` groups. The parse/format functions are pure; the
:class:`ScrClient` speaks the protocol to ``sorlbridge`` (see ``docs/torcs-protocol.md``) and to
other SCR servers (the SCR-patched TORCS used by gym_torcs), which send no ``step`` field.
"""

from __future__ import annotations

import logging
import math
import select
import socket
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from operator import itemgetter
from typing import Any

__all__ = [
    "ANGLE_SETS",
    "DEFAULT_ANGLES",
    "IDENTIFIED",
    "LINEAGE_ANGLES",
    "RESTART",
    "SHUTDOWN",
    "ScrClient",
    "ScrClosed",
    "ScrParseError",
    "ScrTimeout",
    "SensorParser",
    "format_action",
    "format_init",
    "format_sensors",
    "parse_action",
    "parse_groups",
    "parse_init",
    "parse_sensors",
    "resolve_angles",
]

log = logging.getLogger(__name__)

#: The range-finder angles (degrees) of the SCR championship, also sorlbridge's defaults.
DEFAULT_ANGLES: tuple[float, ...] = (
    -90, -75, -60, -45, -30, -20, -15, -10, -5, 0, 5, 10, 15, 20, 30, 45, 60, 75, 90,
)  # fmt: skip

#: The range-finder angles of the paper's code lineage (``snakeoil3_gym.py`` of gym_torcs and
#: DDPG-Keras-Torcs): dense straight ahead, so that the car sees a corner coming.
LINEAGE_ANGLES: tuple[float, ...] = (
    -45, -19, -12, -7, -4, -2.5, -1.7, -1, -0.5, 0, 0.5, 1, 1.7, 2.5, 4, 7, 12, 19, 45,
)  # fmt: skip

#: Named sets of range-finder angles: ``scr``, the SCR championship's default (sorl's), and
#: ``lineage``.
ANGLE_SETS: dict[str, tuple[float, ...]] = {"scr": DEFAULT_ANGLES, "lineage": LINEAGE_ANGLES}


def resolve_angles(angles: str | Sequence[float]) -> tuple[float, ...]:
    """Range-finder angles from a name of :data:`ANGLE_SETS` or a sequence of degrees."""
    if isinstance(angles, str):
        if angles not in ANGLE_SETS:
            raise ValueError(
                f"angles must be one of {sorted(ANGLE_SETS)} or 19 numbers, not {angles!r}"
            )
        return ANGLE_SETS[angles]
    return tuple(float(a) for a in angles)

IDENTIFIED = "***identified***"
SHUTDOWN = "***shutdown***"
RESTART = "***restart***"

#: The largest datagram either side sends or accepts (the robot ignores anything larger).
MAX_DATAGRAM = 4096

#: Sensor fields that carry one value; every other field is a vector.
SCALAR_FIELDS = frozenset(
    {
        "angle", "curLapTime", "damage", "distFromStart", "distRaced", "fuel", "gear",
        "lastLapTime", "racePos", "rpm", "speedX", "speedY", "speedZ", "trackPos", "z",
        "step", "time", "collision", "state", "x", "y", "yaw",
    }
)  # fmt: skip

#: Fields an observation must hold to be usable by the lane-keeping env.
REQUIRED_FIELDS = (
    "angle", "track", "trackPos", "speedX", "speedY", "speedZ", "wheelSpinVel", "rpm",
)  # fmt: skip

_EXPECTED_LEN = {"track": 19, "wheelSpinVel": 4, "opponents": 36, "focus": 5}


class ScrParseError(ValueError):
    """A datagram that is not a well-formed SCR message."""


class ScrTimeout(TimeoutError):
    """No (valid) message arrived in time."""


class ScrClosed(ConnectionError):
    """The server ended the race: ``***shutdown***`` or ``***restart***`` (see :attr:`kind`)."""

    def __init__(self, kind: str) -> None:
        super().__init__(f"server sent {kind}")
        self.kind = kind


def _text(data: bytes | str) -> str:
    if isinstance(data, str):
        return data
    if len(data) > MAX_DATAGRAM:
        raise ScrParseError(f"message of {len(data)} bytes exceeds {MAX_DATAGRAM}")
    try:
        return data.decode("ascii")
    except UnicodeDecodeError as exc:
        raise ScrParseError(f"non-ASCII bytes at {exc.start}") from None


def parse_groups(data: bytes | str) -> dict[str, list[float]]:
    """Parse ``(name v1 v2 ...)...`` into ``{name: [v1, v2, ...]}``.

    Raises :class:`ScrParseError` on anything else: text outside groups, nested or unbalanced
    parentheses, a group without a name or values, a non-numeric or non-finite value, a repeated
    name. A trailing NUL (C servers often send one) and surrounding whitespace are allowed.
    """
    text = _text(data).strip().rstrip("\x00").strip()
    if not text:
        raise ScrParseError("empty message")
    if text[-1] != ")":
        raise ScrParseError("message does not end with ')'")
    out: dict[str, list[float]] = {}
    # Splitting on ')' is several times faster than a regex and exact for well-formed input;
    # every malformed case is caught by the checks on each piece.
    for piece in text[:-1].split(")"):
        piece = piece.strip()
        if not piece or piece[0] != "(" or "(" in piece[1:]:
            raise ScrParseError(f"bad group {piece[:40]!r}")
        fields = piece[1:].split()
        if len(fields) < 2:
            raise ScrParseError(f"group without values {piece[:40]!r}")
        name = fields[0]
        if not name[0].isalpha() or name in out:
            raise ScrParseError(f"bad or repeated name {name[:40]!r}")
        try:
            values = [float(v) for v in fields[1:]]
        except ValueError:
            raise ScrParseError(f"non-numeric value in {name!r}") from None
        for v in values:
            if not math.isfinite(v):
                raise ScrParseError(f"non-finite value in {name!r}")
        out[name] = values
    return out


def parse_sensors(data: bytes | str) -> dict[str, float | list[float]]:
    """Parse an observation: scalars as ``float``, vectors as ``list[float]``.

    Checks that the fields the env needs are present and that vector fields have their protocol
    length (19 ``track``, 4 ``wheelSpinVel``, 36 ``opponents``, 5 ``focus``).
    """
    return _sensors_from_groups(parse_groups(data))


def _sensors_from_groups(groups: dict[str, list[float]]) -> dict[str, float | list[float]]:
    for name in REQUIRED_FIELDS:
        if name not in groups:
            raise ScrParseError(f"missing field {name!r}")
    out: dict[str, float | list[float]] = {}
    for name, values in groups.items():
        if name in SCALAR_FIELDS:
            if len(values) != 1:
                raise ScrParseError(f"field {name!r} has {len(values)} values, expected 1")
            out[name] = values[0]
        else:
            want = _EXPECTED_LEN.get(name)
            if want is not None and len(values) != want:
                raise ScrParseError(f"field {name!r} has {len(values)} values, expected {want}")
            out[name] = values
    return out


#: Vector fields that rarely change (no opponents, unsupported focus): converted only when
#: their text changes.
_STATIC_FIELDS = frozenset({"opponents", "focus"})


class SensorParser:
    """:func:`parse_sensors` with a fast path for servers that repeat one message layout.

    A server sends the same fields with the same value counts every step, so the layout (where
    the names sit among the whitespace-separated tokens) is learnt from the first message and
    later messages are checked against it token-wise: the names must sit at the same places and
    every value must convert to a finite float. Any mismatch falls back to the full parser,
    which raises :class:`ScrParseError` for malformed input. Results equal :func:`parse_sensors`.
    """

    def __init__(self) -> None:
        self._ntokens = -1
        self._names_at: Callable[[list[bytes]], tuple[bytes, ...]] = tuple
        self._names: tuple[bytes, ...] = ()
        self._nums_at: Callable[[list[bytes]], tuple[bytes, ...]] = tuple
        self._fields: list[tuple[str, int, int]] = []  # (name, start, stop); stop<0: scalar
        # name -> (tokens getter, last tokens, last floats)
        self._static: dict[str, tuple[Callable[[list[bytes]], tuple[bytes, ...]], Any, Any]] = {}

    def parse(self, data: bytes) -> dict[str, float | list[float]]:
        """Parse one observation datagram (see :func:`parse_sensors`)."""
        if len(data) > MAX_DATAGRAM:
            raise ScrParseError(f"message of {len(data)} bytes exceeds {MAX_DATAGRAM}")
        body = data.rstrip(b"\x00 \t\r\n")
        if body[:1] == b"(" and body[-1:] == b")" and b"\x00" not in body:
            tokens = body[1:-1].replace(b")(", b" ").split()
            if len(tokens) == self._ntokens and self._names_at(tokens) == self._names:
                out = self._fast(tokens)
                if out is not None:
                    return out
        out = parse_sensors(data)
        self._learn(body, out)
        return out

    def _fast(self, tokens: list[bytes]) -> dict[str, float | list[float]] | None:
        try:
            nums = list(map(float, self._nums_at(tokens)))
        except ValueError:
            return None
        # A sum is finite iff every term is (values this large are garbage anyway); a stray
        # parenthesis or any other junk inside a token fails float().
        if not math.isfinite(sum(nums)):
            return None
        out: dict[str, float | list[float]] = {
            n: (nums[a] if b < 0 else nums[a:b]) for n, a, b in self._fields
        }
        for name, (get, last_tokens, last_vals) in self._static.items():
            toks = get(tokens)
            if toks != last_tokens:
                try:
                    last_vals = list(map(float, toks))
                except ValueError:
                    return None
                if not math.isfinite(sum(last_vals)):
                    return None
                self._static[name] = (get, toks, last_vals)
            out[name] = list(last_vals)
        return out

    def _learn(self, body: bytes, out: dict[str, float | list[float]]) -> None:
        tokens = body[1:-1].replace(b")(", b" ").split()
        name_idx: list[int] = []
        num_idx: list[int] = []
        fields: list[tuple[str, int, int]] = []
        static: dict[str, tuple[Callable[[list[bytes]], tuple[bytes, ...]], Any, Any]] = {}
        i = 0
        for name, v in out.items():
            n = 1 if isinstance(v, float) else len(v)
            name_idx.append(i)
            idx = list(range(i + 1, i + 1 + n))
            if name in _STATIC_FIELDS and n >= 2:
                static[name] = (itemgetter(*idx), None, None)
            else:
                k = len(num_idx)
                fields.append((name, k, -1 if isinstance(v, float) else k + n))
                num_idx.extend(idx)
            i += 1 + n
        names = tuple(n.encode() for n in out)
        if i != len(tokens) or tuple(tokens[j] for j in name_idx) != names or len(num_idx) < 2:
            self._ntokens = -1  # unusual spacing: no fast path for this layout
            return
        self._ntokens = len(tokens)
        self._names_at = itemgetter(*name_idx)
        self._names = names
        self._nums_at = itemgetter(*num_idx)
        self._fields = fields
        self._static = static


def _num(v: float | int) -> str:
    if isinstance(v, int) or float(v).is_integer():
        return str(int(v))
    return f"{float(v):.6g}"


_ACTION_FMT = b"(accel %.6g)(brake %.6g)(gear %d)(steer %.6g)(clutch %.6g)(focus %.6g)(meta %d)"


def format_action(
    steer: float,
    accel: float,
    brake: float,
    *,
    gear: int = 0,
    clutch: float = 0.0,
    focus: float = 0.0,
    meta: int = 0,
    step: int | None = None,
    autogear: bool = False,
) -> bytes:
    """Format a client → server action message (values clipped to the protocol ranges).

    Field order follows the SCR clients (accel, brake, gear, steer, clutch, focus, meta); the
    sorlbridge extras ``autogear`` and ``step`` come last, so servers that look fields up by name
    (all SCR servers) ignore them.
    """
    steer = min(1.0, max(-1.0, float(steer)))
    accel = min(1.0, max(0.0, float(accel)))
    brake = min(1.0, max(0.0, float(brake)))
    clutch = min(1.0, max(0.0, float(clutch)))
    if not -1 <= gear <= 6:
        raise ValueError(f"gear {gear} outside -1..6")
    msg = _ACTION_FMT % (accel, brake, int(gear), steer, clutch, float(focus), int(meta))
    if autogear:
        msg += b"(autogear 1)"
    if step is not None:
        msg += b"(step %d)" % int(step)
    return msg


def parse_action(data: bytes | str) -> dict[str, float]:
    """Parse an action message into ``{field: value}`` (first value of each group)."""
    return {k: v[0] for k, v in parse_groups(data).items()}


def format_sensors(sensors: Mapping[str, float | Iterable[float]]) -> bytes:
    """Format an observation (server side; used by test servers and tools)."""
    parts = []
    for name, v in sensors.items():
        vals = [v] if isinstance(v, int | float) else list(v)
        parts.append(f"({name} {' '.join(_num(x) for x in vals)})")
    return "".join(parts).encode("ascii")


def format_init(angles: Sequence[float] = DEFAULT_ANGLES, client_id: str = "SCR") -> bytes:
    """The handshake ``ID(init a1 ... a19)``; angles in degrees, -180..180."""
    if len(angles) > 19:
        raise ValueError("at most 19 range-finder angles")
    if any(not -180 <= a <= 180 for a in angles):
        raise ValueError("range-finder angles must lie in -180..180 degrees")
    if not client_id or any(c in client_id for c in "() \t\n"):
        raise ValueError(f"bad client id {client_id!r}")
    return f"{client_id}(init {' '.join(_num(a) for a in angles)})".encode("ascii")


def parse_init(data: bytes | str) -> tuple[str, list[float]]:
    """Parse a handshake into ``(client_id, angles)``, filling missing angles with the defaults."""
    text = _text(data).strip().rstrip("\x00")
    head, sep, rest = text.partition("(init")
    if not sep or not rest.endswith(")") or any(c in head for c in "() "):
        raise ScrParseError("not an SCR init message")
    try:
        angles = [float(v) for v in rest[:-1].split()]
    except ValueError:
        raise ScrParseError("non-numeric init angle") from None
    if len(angles) > 19:
        raise ScrParseError("more than 19 init angles")
    return head, angles + [float(a) for a in DEFAULT_ANGLES[len(angles) :]]


@dataclass
class ScrStats:
    """Counters kept by :class:`ScrClient`."""

    garbled: int = 0  #: datagrams that did not parse (ignored)
    stale: int = 0  #: observations older than one already seen (ignored)
    skipped: int = 0  #: observations superseded by a newer one queued behind them
    handshake_sends: int = 0  #: ``init`` datagrams sent


class ScrClient:
    """UDP client of an SCR server (sorlbridge, or any SCR-patched TORCS).

    The socket is ``connect()``-ed to the server, so the kernel drops datagrams from anyone else
    and reports an unbound server port as ``ECONNREFUSED``.

    Args:
        port: server UDP port (SCR default 3001).
        host: server address (loopback: sorlbridge binds 127.0.0.1 only).
        angles: range-finder angles sent in the handshake.
        client_id: the identifier before ``(init`` (SCR servers may match it, e.g. ``SCR``).
        send_step: echo the observation's ``step`` in each action when the server sent one.
    """

    def __init__(
        self,
        port: int = 3001,
        host: str = "127.0.0.1",
        *,
        angles: Sequence[float] = DEFAULT_ANGLES,
        client_id: str = "SCR",
        send_step: bool = True,
    ) -> None:
        self.address = (host, int(port))
        self._init_msg = format_init(angles, client_id)
        self.send_step = send_step
        self.stats = ScrStats()
        self.identified = False
        self.last_step: int | None = None  #: step of the last observation returned
        self._warned = False
        self._parser = SensorParser()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.connect(self.address)
        self._poller = select.poll()
        self._poller.register(self._sock, select.POLLIN)
        self._timeout: float | None = -1.0

    # -- plumbing ---------------------------------------------------------------------------
    def fileno(self) -> int:
        """The socket's file descriptor (for ``select``)."""
        return self._sock.fileno()

    def close(self) -> None:
        """Close the socket (idempotent)."""
        self._sock.close()

    def __enter__(self) -> ScrClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _settimeout(self, t: float | None) -> None:
        if t != self._timeout:  # settimeout is a syscall-free but not free call: skip repeats
            self._sock.settimeout(t)
            self._timeout = t

    def _recv(self, timeout: float) -> bytes | None:
        """One datagram, or None on timeout. ``ECONNREFUSED`` (nobody bound yet) → None."""
        self._settimeout(max(timeout, 0.0))
        try:
            return self._sock.recv(MAX_DATAGRAM + 1)
        except TimeoutError:
            return None
        except ConnectionRefusedError:
            return None

    def _count_garbled(self, data: bytes, exc: Exception) -> None:
        self.stats.garbled += 1
        if not self._warned:
            self._warned = True
            log.warning("ignoring malformed SCR datagram (%s): %r", exc, data[:80])

    def send_raw(self, data: bytes) -> None:
        """Send one datagram; an unbound server port (``ECONNREFUSED``) is ignored."""
        try:  # noqa: SIM105 -- contextlib.suppress costs more than the send on this hot path
            self._sock.send(data)
        except ConnectionRefusedError:
            pass

    # -- protocol ---------------------------------------------------------------------------
    def handshake(
        self,
        timeout: float = 5.0,
        retry_interval: float = 1.0,
        alive: Callable[[], bool] | None = None,
    ) -> None:
        """Send ``init`` and wait for ``***identified***``.

        The init is resent slowly (every ``retry_interval`` s) so that duplicate
        acknowledgements do not pile up; it is resent quickly only when the kernel reports the
        port unbound (the server is not up yet, so the earlier datagram was certainly dropped).

        Raises:
            ScrTimeout: no acknowledgement within ``timeout`` s, or ``alive()`` turned False.
        """
        deadline = time.monotonic() + timeout
        next_send = 0.0
        while True:
            now = time.monotonic()
            if now >= deadline:
                raise ScrTimeout(f"no SCR handshake from {self.address} in {timeout:.1f} s")
            if alive is not None and not alive():
                raise ScrTimeout("server process exited during the handshake")
            if now >= next_send:
                self.stats.handshake_sends += 1
                try:
                    self._sock.send(self._init_msg)
                    next_send = now + retry_interval
                except ConnectionRefusedError:  # a pending ICMP error from an earlier send
                    next_send = now + 0.002
            wait = min(deadline, next_send) - time.monotonic()
            self._settimeout(max(min(wait, 0.05), 0.0005))
            try:
                data = self._sock.recv(MAX_DATAGRAM + 1)
            except TimeoutError:
                continue
            except ConnectionRefusedError:
                next_send = time.monotonic() + 0.002  # not bound yet: the init was dropped
                continue
            text = data.strip(b"\x00 \t\r\n")
            if text == IDENTIFIED.encode():
                self.identified = True
                self.last_step = None
                return
            # Anything else before identification (a stale observation) is ignored.

    def recv_obs(self, timeout: float) -> dict[str, float | list[float]]:
        """The next observation, as :func:`parse_sensors` returns it.

        Extra ``***identified***`` datagrams, malformed datagrams (counted in
        :attr:`stats`), and observations older than the last one returned are skipped. If several
        observations are queued, the newest is returned (the server stepped on without us).

        Raises:
            ScrClosed: the server sent ``***shutdown***`` or ``***restart***``.
            ScrTimeout: nothing valid within ``timeout`` s.
        """
        deadline = time.monotonic() + timeout
        best: dict[str, float | list[float]] | None = None
        while True:
            if best is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise ScrTimeout(f"no observation from {self.address} in {timeout:.3f} s")
                data = self._recv(left)
                if data is None:
                    continue
            else:
                # Drain: anything queued behind `best` is newer. (A socket with a timeout polls
                # before recv even with MSG_DONTWAIT, so ask poll(0) first: one cheap syscall.)
                if not self._poller.poll(0):
                    break
                data = self._recv(0.0)
                if data is None:
                    break
            obs = self._classify(data)
            if obs is None:
                continue
            if best is not None:
                self.stats.skipped += 1
            best = obs
        step = best.get("step")
        if isinstance(step, float):
            self.last_step = int(step)
        return best

    def _classify(self, data: bytes) -> dict[str, float | list[float]] | None:
        head = data[:3]
        if head == b"***":
            text = data.strip(b"\x00 \t\r\n").decode("ascii", "replace")
            if text == IDENTIFIED:
                return None
            if text in (SHUTDOWN, RESTART):
                self.identified = False
                raise ScrClosed(text)
            self._count_garbled(data, ScrParseError("unknown control message"))
            return None
        try:
            obs = self._parser.parse(data)
        except ScrParseError as exc:
            self._count_garbled(data, exc)
            return None
        step = obs.get("step")
        if isinstance(step, float) and self.last_step is not None and step <= self.last_step:
            self.stats.stale += 1
            return None
        return obs

    def send_action(
        self,
        steer: float,
        accel: float,
        brake: float,
        *,
        gear: int = 0,
        clutch: float = 0.0,
        meta: int = 0,
        step: int | None = None,
        autogear: bool = False,
    ) -> None:
        """Send an action. ``step`` defaults to the last observation's step (if the server sends
        steps and ``send_step`` is on), so that a late action is discarded, never misapplied."""
        if step is None and self.send_step:
            step = self.last_step
        self.send_raw(
            format_action(
                steer, accel, brake, gear=gear, clutch=clutch, meta=meta, step=step,
                autogear=autogear,
            )
        )

    def request_restart(self, timeout: float = 1.0) -> str | None:
        """Send ``meta 1`` and wait for the server's ``***restart***``/``***shutdown***``.

        Returns the control message received, or None if none came in ``timeout`` s.
        """
        self.send_action(0.0, 0.0, 1.0, meta=1)
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                self.recv_obs(left)
            except ScrClosed as exc:
                return exc.kind
            except ScrTimeout:
                return None
        return None


def sensors_summary(obs: Mapping[str, float | Iterable[float]]) -> str:
    """A one-line human summary of an observation (for logs)."""
    def g(k: str) -> float:
        v = obs.get(k, math.nan)
        return float(v) if isinstance(v, int | float) else math.nan

    return (
        f"step={g('step'):.0f} dist={g('distRaced'):.1f}m v={g('speedX'):.1f}km/h "
        f"pos={g('trackPos'):+.2f} angle={g('angle'):+.3f}"
    )

