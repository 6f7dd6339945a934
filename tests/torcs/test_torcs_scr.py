"""SCR message parsing/formatting and the UDP client, against a scripted server."""

from __future__ import annotations

import random
import time

import pytest
from fake_scr_server import FakeScrServer, sensors

from sorl.envs.torcs import scr


def msg(**over: object) -> bytes:
    return scr.format_sensors(sensors(**over))


def test_parse_roundtrip() -> None:
    s = sensors(speedX=55.5, trackPos=-0.25, track=list(range(19)))
    out = scr.parse_sensors(scr.format_sensors(s))
    assert out["speedX"] == 55.5 and out["trackPos"] == -0.25
    assert out["track"] == [float(i) for i in range(19)]
    assert isinstance(out["step"], float) and len(out["opponents"]) == 36


def test_parse_accepts_nul_and_whitespace() -> None:
    assert scr.parse_sensors(msg() + b"\x00")["angle"] == 0.0
    assert scr.parse_groups(b" (a 1) (b 2 3)\n") == {"a": [1.0], "b": [2.0, 3.0]}


@pytest.mark.parametrize(
    "bad",
    [
        b"", b"   ", b"\xff\xfe(angle 1)", b"(angle 1", b"angle 1)", b"(angle 1)junk",
        b"(angle (1))", b"(angle)", b"(1 2)", b"(angle x)", b"(angle nan)", b"(angle inf)",
        b"(angle 1)(angle 2)", b"((angle 1)", b"(angle 1))", b"()", b"(" + b"a 1" * 2000 + b")",
    ],
)  # fmt: skip
def test_parse_groups_rejects_garbage(bad: bytes) -> None:
    with pytest.raises(scr.ScrParseError):
        scr.parse_groups(bad)


def test_parse_sensors_checks_fields() -> None:
    s = sensors()
    del s["trackPos"]
    with pytest.raises(scr.ScrParseError, match="trackPos"):
        scr.parse_sensors(scr.format_sensors(s))
    with pytest.raises(scr.ScrParseError, match="track"):
        scr.parse_sensors(msg(track=[1.0] * 18))
    with pytest.raises(scr.ScrParseError, match="angle"):
        scr.parse_sensors(msg(angle=[1.0, 2.0]))


def test_random_bytes_never_crash() -> None:
    rng = random.Random(0)
    good = msg()
    parser = scr.SensorParser()
    parser.parse(good)
    for _ in range(3000):
        if rng.random() < 0.5:
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200)))
        else:  # a good message with a few bytes flipped: the fast path must catch it too
            b = bytearray(good)
            for _ in range(rng.randrange(1, 4)):
                b[rng.randrange(len(b))] = rng.randrange(256)
            data = bytes(b)
        try:
            fast = parser.parse(data)
        except scr.ScrParseError:
            with pytest.raises(scr.ScrParseError):
                scr.parse_sensors(data)
        else:
            assert fast == scr.parse_sensors(data)


def test_fast_parser_matches_and_relearns() -> None:
    p = scr.SensorParser()
    for m in (msg(), msg(speedX=12.25), msg(step=5.0)):
        assert p.parse(m) == scr.parse_sensors(m)
    other = scr.format_sensors({k: v for k, v in sensors().items() if k != "focus"})
    assert p.parse(other) == scr.parse_sensors(other)
    with pytest.raises(scr.ScrParseError):
        p.parse(msg().replace(b"(speedX 0)", b"(speedX zz)"))


def test_format_action() -> None:
    a = scr.parse_action(scr.format_action(2.0, -1.0, 0.5, gear=3, step=7, autogear=True))
    assert a == {"accel": 0.0, "brake": 0.5, "gear": 3.0, "steer": 1.0, "clutch": 0.0,
                 "focus": 0.0, "meta": 0.0, "autogear": 1.0, "step": 7.0}  # fmt: skip
    assert b"step" not in scr.format_action(0, 0, 0)
    with pytest.raises(ValueError):
        scr.format_action(0, 0, 0, gear=9)


def test_init_roundtrip() -> None:
    ident, angles = scr.parse_init(scr.format_init())
    assert ident == "SCR" and angles == [float(a) for a in scr.DEFAULT_ANGLES]
    _, few = scr.parse_init(b"X(init 1 2)")
    assert few[:2] == [1.0, 2.0] and few[2:] == [float(a) for a in scr.DEFAULT_ANGLES[2:]]
    with pytest.raises(ValueError):
        scr.format_init([200.0])
    with pytest.raises(scr.ScrParseError):
        scr.parse_init(b"(angle 1)")


def _steps(n: int):
    def script(step: int, last: object) -> dict | None:
        return sensors(speedX=float(step)) if step < n else None

    return script


def test_client_handshake_step_and_shutdown() -> None:
    with FakeScrServer(_steps(5)) as srv:
        srv.wait_ready()
        with scr.ScrClient(srv.port) as c:
            c.handshake(timeout=2.0)
            assert c.identified and c.stats.handshake_sends == 1
            for i in range(5):
                obs = c.recv_obs(1.0)
                assert obs["step"] == i and c.last_step == i
                c.send_action(0.1, 0.5, 0.0)
            with pytest.raises(scr.ScrClosed) as exc:
                c.recv_obs(1.0)
            assert exc.value.kind == scr.SHUTDOWN
        assert [a["step"] for a in srv.actions] == [0, 1, 2, 3, 4]


def test_client_handshake_before_server_is_up_is_fast() -> None:
    with FakeScrServer(_steps(1), delay_bind=0.1) as srv:
        with scr.ScrClient(srv.port) as c:
            t0 = time.monotonic()
            c.handshake(timeout=3.0, retry_interval=1.0)
            # Refused sends are retried quickly, not after the slow 1 s interval.
            assert time.monotonic() - t0 < 0.6
        assert srv.inits == 1


def test_client_handshake_timeout_and_dead_server() -> None:
    with scr.ScrClient(9) as c, pytest.raises(scr.ScrTimeout):
        c.handshake(timeout=0.2)
    with scr.ScrClient(9) as c, pytest.raises(scr.ScrTimeout, match="exited"):
        c.handshake(timeout=5.0, alive=lambda: False)


def test_client_skips_garbled_and_takes_newest() -> None:
    sent: list[bytes] = []

    def script(step: int, last: object) -> dict | bytes | None:
        if step == 1:
            sent.append(b"garbage((")
            return b"garbage(("
        return sensors(speedX=float(step)) if step < 4 else None

    with FakeScrServer(script) as srv:
        srv.wait_ready()
        with scr.ScrClient(srv.port) as c:
            c.handshake(2.0)
            assert c.recv_obs(1.0)["step"] == 0
            c.send_action(0, 1, 0)
            obs = c.recv_obs(1.0)  # garbage then step 2 (the server did not wait)
            assert obs["step"] == 2 and c.stats.garbled == 1
            c.send_action(0, 1, 0)
            assert c.recv_obs(1.0)["step"] == 3


def test_client_without_step_field() -> None:
    """A plain SCR server (gym_torcs's patched TORCS) sends no step: none is echoed."""
    with FakeScrServer(_steps(3), send_step=False) as srv:
        srv.wait_ready()
        with scr.ScrClient(srv.port) as c:
            c.handshake(2.0)
            for _ in range(3):
                assert "step" not in c.recv_obs(1.0)
                c.send_action(0, 1, 0)
            with pytest.raises(scr.ScrClosed):
                c.recv_obs(1.0)
        assert all("step" not in a for a in srv.actions) and len(srv.actions) == 3


def test_client_restart() -> None:
    with FakeScrServer(_steps(100)) as srv:
        srv.wait_ready()
        with scr.ScrClient(srv.port) as c:
            c.handshake(2.0)
            c.recv_obs(1.0)
            assert c.request_restart(1.0) == scr.RESTART
            assert srv.restarts == 1 and not c.identified


def test_recv_timeout() -> None:
    with FakeScrServer(lambda s, a: sensors(), reply_timeout=5.0) as srv:
        srv.wait_ready()
        with scr.ScrClient(srv.port) as c:
            c.handshake(2.0)
            c.recv_obs(1.0)
            t0 = time.monotonic()
            with pytest.raises(scr.ScrTimeout):
                c.recv_obs(0.05)
            assert time.monotonic() - t0 < 0.5
