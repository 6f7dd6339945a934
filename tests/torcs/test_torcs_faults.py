"""Fault injection against the real TORCS (issue 14): deaths at reset, a foreign init mid-race."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import time

import pytest
from test_torcs_real import alive, torcs_pids

from sorl.envs.torcs.controllers import pcontroller
from sorl.envs.torcs.env import TorcsLaneKeepingEnv
from sorl.errors import SimulatorError

pytestmark = pytest.mark.torcs

INIT = b"SCR(init -90 -75 -60 -45 -30 -20 -15 -10 -5 0 5 10 15 20 30 45 60 75 90)"


def _drain(client) -> None:  # type: ignore[no-untyped-def]
    """Drop whatever the robot already sent ``client``."""
    with socket.fromfd(client.fileno(), socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.setblocking(False)
        with contextlib.suppress(BlockingIOError, ConnectionRefusedError):
            while True:
                sock.recv(65536)


def kill_after_launch(env: TorcsLaneKeepingEnv, k: int) -> list[int]:
    """Make the env's launcher kill -9 each new TORCS right after the handshake, ``k`` times:
    the simulator dies between the handshake and the first observation."""
    real = env._launcher.launch
    killed: list[int] = []

    def launch():  # type: ignore[no-untyped-def]
        proc, client = real()
        if len(killed) < k:
            os.kill(proc.pid, signal.SIGKILL)
            proc.proc.wait()
            killed.append(proc.pid)
            # The robot may have sent the first observation already; drop it, as if it had
            # died just before (the window of the issue: ~1 ms of a ~15 ms reset).
            _drain(client)
        return proc, client

    env._launcher.launch = launch
    return killed


def kill_after_next_race(env: TorcsLaneKeepingEnv, k: int) -> list[int]:
    """The same for the fork server's races: kill -9 each new race right after its handshake."""
    real = env._launcher.next_race
    killed: list[int] = []

    def next_race(client):  # type: ignore[no-untyped-def]
        ok = real(client)
        if ok and len(killed) < k:
            race = env._launcher.process.race
            os.kill(race, signal.SIGKILL)
            while alive(race):
                time.sleep(0.001)
            killed.append(race)
            _drain(client)
        return ok

    env._launcher.next_race = next_race
    return killed


def test_death_before_the_first_observation_is_relaunched() -> None:
    env = TorcsLaneKeepingEnv(max_episode_steps=200, reset_attempts=3)
    try:
        killed = kill_after_launch(env, 2)
        _, info = env.reset()
        assert len(killed) == 2 and env.sim_failures == 2
        for _ in range(50):
            _, _, term, trunc, info = env.step(pcontroller(info["sensors"]))
            assert not term and not trunc
        # and at a later reset, where the fork server's race dies: a relaunch
        launches = env._launcher.launches
        raced = kill_after_next_race(env, 1)
        _, info = env.reset()
        assert len(raced) == 1 and env.sim_failures == 3
        assert env._launcher.launches == launches + 1
        for _ in range(20):
            _, _, term, trunc, info = env.step(pcontroller(info["sensors"]))
            assert not term and not trunc
    finally:
        env.close()
    assert not torcs_pids()


def test_deaths_at_every_launch_end_in_one_typed_error() -> None:
    env = TorcsLaneKeepingEnv(reset_attempts=2)
    try:
        kill_after_launch(env, 99)
        with pytest.raises(SimulatorError, match=r"no first observation in 2 launches"):
            env.reset()
        assert env.sim_failures == 2 and not torcs_pids()
    finally:
        env.close()


def test_a_foreign_init_mid_race_does_not_take_over() -> None:
    env = TorcsLaneKeepingEnv(max_episode_steps=400)
    intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    intruder.setblocking(False)
    try:
        _, info = env.reset()
        answers = 0
        for t in range(300):
            if t % 50 == 10:  # a valid init from another socket, several times mid-race
                intruder.sendto(INIT, ("127.0.0.1", env.port))
            _, _, term, trunc, info = env.step(pcontroller(info["sensors"]))
            assert not info.get("sim_failure"), (t, info)
            assert not term and not trunc, (t, info.get("termination"))
            with contextlib.suppress(BlockingIOError):
                intruder.recvfrom(4096)
                answers += 1
        time.sleep(0.2)
        with contextlib.suppress(BlockingIOError):
            intruder.recvfrom(4096)
            answers += 1
        assert answers == 0  # the intruder was neither identified nor sent observations
        assert info["steps"] == 300
        proc = env._proc
        assert env._client.request_restart(timeout=2.0) == "***restart***"  # ends the race
        deadline = time.monotonic() + 10
        while proc.racing() and time.monotonic() < deadline:  # the race (a forked one) exits
            time.sleep(0.05)
        summary = [ln for ln in proc.output().splitlines() if "foreign" in ln]
        assert summary and int(summary[-1].split(", ")[-1].split()[0]) >= 6, summary
    finally:
        intruder.close()
        env.close()
