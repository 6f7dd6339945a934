"""Against the real TORCS (skipped without the install; SORL_REQUIRE_TORCS=1 makes that fail)."""

from __future__ import annotations

import os
import random
import signal
import socket
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from sorl.envs.torcs import ENV_ID, procs, register
from sorl.envs.torcs.controllers import pcontroller
from sorl.envs.torcs.env import TorcsLaneKeepingEnv
from sorl.envs.torcs.launcher import TorcsLauncher, TorcsLaunchError, live_processes
from sorl.envs.torcs.tracks import track_outline

pytestmark = pytest.mark.torcs

LAP = 2057.0  # g-track-1


def torcs_pids(
    parents: set[int] | None = None, names: tuple[str, ...] = ("torcs-bin",)
) -> set[int]:
    """Live (non-zombie) processes named in ``names`` (default torcs-bin) whose parent is in
    ``parents`` (default: us)."""
    parents = parents or {os.getpid()}
    return {p.pid for p in procs.scan() if p.name in names and p.ppid in parents}


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


def rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS")


def drive(env: TorcsLaneKeepingEnv, n: int, policy=None) -> tuple[list[dict], dict]:
    _, info = env.reset()
    infos = []
    for _ in range(n):
        a = policy(info["sensors"]) if policy else pcontroller(info["sensors"])
        _obs, _r, term, trunc, info = env.step(a)
        infos.append(info)
        if term or trunc:
            break
    return infos, info


@pytest.fixture
def env():
    e = TorcsLaneKeepingEnv(max_episode_steps=6000)
    yield e
    e.close()
    assert not torcs_pids()


def test_handshake_and_first_observation() -> None:
    launcher = TorcsLauncher("g-track-1")
    try:
        proc, client = launcher.launch()
        assert client.identified and proc.alive()
        obs = client.recv_obs(2.0)
        assert obs["step"] == 0 and len(obs["track"]) == 19
        for key in ("x", "y", "yaw", "collision", "time", "distFromStart"):
            assert key in obs
        client.close()
    finally:
        launcher.close()
    assert not torcs_pids() and not live_processes()


def test_pcontroller_drives_a_full_lap(env: TorcsLaneKeepingEnv) -> None:
    infos, _last = drive(env, 6000, lambda s: pcontroller(s, 90.0))
    dist = [i["sensors"]["distRaced"] for i in infos]
    reached = next(k for k, d in enumerate(dist) if d >= LAP)  # StopIteration = fail
    assert all(i["termination"] is None for i in infos[: reached + 1])
    # It passed the sharp left ~980 m from the start at speed.
    assert max(i["sensors"]["speedX"] for i in infos[: reached + 1]) > 80


def test_track_outline_matches_car_position(env: TorcsLaneKeepingEnv) -> None:
    o = track_outline("road/g-track-1", spacing=0.5)
    infos, _ = drive(env, 3000)
    errs = []
    for info in infos[::25]:
        s = info["sensors"]
        p = np.array([s["x"], s["y"]])
        i = int(np.hypot(*(o.centre - p).T).argmin())
        half = o.left[i] - o.centre[i]
        w = float(np.hypot(*half))
        errs.append(abs(float(np.dot(p - o.centre[i], half) / w**2) - s["trackPos"]))
    assert max(errs) < 0.01  # trackPos units: < 7.5 cm on g-track-1


def test_hard_steer_ends_off_track(env: TorcsLaneKeepingEnv) -> None:
    infos, last = drive(env, 1000, lambda s: np.array([1.0, 0.6, 0.0], np.float32))
    assert last["termination"] == "off_track" and len(infos) < 400


def test_no_throttle_ends_stuck(env: TorcsLaneKeepingEnv) -> None:
    infos, last = drive(env, 1000, lambda s: np.array([0.0, 0.0, 0.0], np.float32))
    assert last["termination"] == "stuck"
    assert len(infos) == env.stuck_grace_steps + 1  # slow from the first step


def test_episodes_leave_nothing_behind_and_memory_is_flat() -> None:
    env = TorcsLaneKeepingEnv()
    rss = []
    resets = []
    try:
        for _ in range(50):
            drive(env, 30)
            assert len(torcs_pids()) == 1
            rss.append(rss_kb(env.pid))
            resets.append(env.last_reset_ms)
    finally:
        env.close()
    assert not torcs_pids() and not live_processes()
    assert max(rss[10:]) <= rss[5] * 1.05 + 512, rss  # RSS of each fresh simulator: flat
    assert np.median(resets) < 200


def _episodes(env: TorcsLaneKeepingEnv, n: int = 120) -> list[np.ndarray]:
    """Three episodes, the middle one with other actions (full throttle, steering right), each as
    its observations and rewards end to end."""
    out = []
    for e in range(3):
        obs, info = env.reset()
        seq = [obs]
        for _ in range(n):
            a = pcontroller(info["sensors"]) if e != 1 else np.array([0.3, 1.0, 0.0], np.float32)
            obs, r, term, trunc, info = env.step(a)
            seq += [obs, np.array([r], np.float32)]
            if term or trunc:
                break
        out.append(np.concatenate(seq))
    return out


def test_forked_races_are_fresh_launches() -> None:
    """The fork server's races replay a fresh launch's bit for bit, whatever ran before them."""
    fresh, forked = TorcsLaneKeepingEnv(fork_server=False), TorcsLaneKeepingEnv()
    try:
        want = _episodes(fresh)
        got = _episodes(forked)
        assert fresh._launcher.launches == 3 and fresh._launcher.races == 0
        assert forked._launcher.launches == 1 and forked._launcher.races == 2
        race, server = forked.pid, forked._proc.pid
        ours = torcs_pids()
        assert race != server and server in ours and race not in ours  # the server's child
        assert alive(race)
    finally:
        fresh.close()
        forked.close()
    for w, g in zip(want, got, strict=True):
        np.testing.assert_array_equal(g, w)
    assert not np.array_equal(want[1], want[0])  # the middle episode did drive otherwise
    np.testing.assert_array_equal(want[2], want[0])  # and left nothing to the next
    assert not alive(race) and not torcs_pids()


def test_killed_fork_server_takes_its_race_and_is_relaunched() -> None:
    env = TorcsLaneKeepingEnv()
    try:
        drive(env, 20)
        _, info = env.reset()  # a forked race
        race = env.pid
        os.kill(env._proc.pid, signal.SIGKILL)
        deadline = time.monotonic() + 2.0
        while alive(race) and time.monotonic() < deadline:  # its parent-death signal
            time.sleep(0.01)
        assert not alive(race)
        _obs, _r, term, trunc, info = env.step(pcontroller(info["sensors"]))
        assert trunc and not term and info["sim_failure"] == "process_died"
        infos, last = drive(env, 50)
        assert len(infos) == 50 and last["termination"] is None
        assert env._launcher.launches == 2
    finally:
        env.close()
    assert not torcs_pids()


def test_two_envs_side_by_side_are_identical() -> None:
    a, b = TorcsLaneKeepingEnv(), TorcsLaneKeepingEnv()
    try:
        oa, ia = a.reset()
        ob, ib = b.reset()
        assert a.port != b.port and a.pid != b.pid
        for _ in range(300):
            oa, ra, *_, ia = a.step(pcontroller(ia["sensors"]))
            ob, rb, *_, ib = b.step(pcontroller(ib["sensors"]))
        np.testing.assert_array_equal(oa, ob)  # TORCS is deterministic
        assert ra == rb and ia["distance"] > 50
    finally:
        a.close()
        b.close()
    assert not torcs_pids()


@pytest.mark.parametrize("how", ["kill", "stop"])
def test_simulator_failure_is_survived(env: TorcsLaneKeepingEnv, how: str) -> None:
    _, info = env.reset()
    for _ in range(50):
        *_, info = env.step(pcontroller(info["sensors"]))
    pid = env.pid
    assert pid is not None
    os.kill(pid, signal.SIGKILL if how == "kill" else signal.SIGSTOP)
    t0 = time.monotonic()
    _obs, _r, term, trunc, info = env.step(pcontroller(info["sensors"]))
    assert trunc and not term
    assert info["sim_failure"] == ("process_died" if how == "kill" else "no_reply")
    assert time.monotonic() - t0 < 1.5
    assert not torcs_pids()  # the stopped one was killed too
    infos, last = drive(env, 100)
    assert len(infos) == 100 and last["termination"] is None and env.sim_failures == 1


def test_random_bytes_to_the_robot(env: TorcsLaneKeepingEnv) -> None:
    _, info = env.reset()
    rng = random.Random(1)
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for k in range(200):
            if k % 2 == 0:
                for _ in range(5):
                    data = bytes(rng.randrange(256) for _ in range(rng.choice([1, 50, 5000])))
                    junk.sendto(data, ("127.0.0.1", env.port))
                junk.sendto(b"(steer 1)(accel 1", ("127.0.0.1", env.port))
            _obs, _r, term, trunc, info = env.step(pcontroller(info["sensors"]))
            assert not trunc, info.get("sim_failure")
            assert not term, info["termination"]
        assert env.pid is not None
    finally:
        junk.close()


def test_port_in_use_is_retried() -> None:
    launcher = TorcsLauncher("g-track-1")
    squatter = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    squatter.bind(("127.0.0.1", launcher.port))
    taken = launcher.port
    try:
        t0 = time.monotonic()
        _proc, client = launcher.launch()
        assert launcher.port != taken and client.identified
        assert launcher.failed_launches == 1 and time.monotonic() - t0 < 3.0
        client.close()
    finally:
        launcher.close()
        squatter.close()
    fixed = TorcsLauncher("g-track-1", port=taken, attempts=1)
    squatter = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    squatter.bind(("127.0.0.1", taken))
    try:
        with pytest.raises(TorcsLaunchError, match=r"in use|handshake|exited"):
            fixed.launch()
    finally:
        fixed.close()
        squatter.close()
    assert not torcs_pids()


def test_gym_make_and_time_limit() -> None:
    register()
    env = gym.make(ENV_ID, max_episode_steps=40, reward="paper-b")
    try:
        obs, info = env.reset(seed=3)
        assert env.observation_space.contains(obs)
        steps, trunc = 0, False
        while not trunc and steps < 100:
            obs, r, _, trunc, info = env.step(pcontroller(info["sensors"]))
            steps += 1
            assert r <= 70.0
        assert trunc and steps == 40
    finally:
        env.close()
    direct = TorcsLaneKeepingEnv(max_episode_steps=20)
    try:
        infos, last = drive(direct, 100)
        assert len(infos) == 20 and last["termination"] == "time_limit"
    finally:
        direct.close()


def test_vector_env_steps() -> None:
    from sorl.envs.torcs.vector import make_vec

    venv = make_vec(2, max_episode_steps=60)
    try:
        obs, _ = venv.reset(seed=0)
        assert obs.shape == (2, 29)
        workers = {p.pid for p in venv.processes}
        sims = torcs_pids(workers)
        assert len(sims) == 2
        ends = 0
        for _ in range(80):
            actions = np.stack([pcontroller(o) for o in obs])
            obs, r, term, trunc, _ = venv.step(actions)
            ends += int(np.sum(term | trunc))
        assert r.shape == (2,) and ends == 2  # both hit the limit once, then autoreset
        sims |= torcs_pids(workers)
    finally:
        venv.close()
    deadline = time.monotonic() + 2.0
    while any(alive(p) for p in sims) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(alive(p) for p in sims)


def test_pauses_longer_than_the_robot_timeout() -> None:
    # The robot steps on by itself after each timeout; the client catches up with the newest
    # observation, and later actions land on the right step again.
    env = TorcsLaneKeepingEnv(reply_timeout_ms=100, max_robot_timeouts=0)
    try:
        _, info = env.reset()
        for _ in range(20):
            *_, info = env.step(pcontroller(info["sensors"]))
        before = info["sensors"]["step"]
        time.sleep(0.45)
        *_, trunc, info = env.step(pcontroller(info["sensors"]))
        assert not trunc and info["sensors"]["step"] >= before + 4
        for _ in range(50):
            prev = info["sensors"]["step"]
            *_, trunc, info = env.step(pcontroller(info["sensors"]))
            assert not trunc and info["sensors"]["step"] == prev + 1
    finally:
        env.close()
    # With a limit on unanswered observations the robot ends the race: a truncation.
    env = TorcsLaneKeepingEnv(reply_timeout_ms=100, max_robot_timeouts=2)
    try:
        _, info = env.reset()
        time.sleep(0.5)
        _, _, term, trunc, info = env.step(pcontroller(info["sensors"]))
        assert trunc and not term and info["sim_failure"] == "client_timeout"
        drive(env, 10)
    finally:
        env.close()
    assert not torcs_pids()


def test_pipelined_vector_env_matches_single_env() -> None:
    from sorl.envs.torcs.vector import make_vec

    venv = make_vec(2, mode="pipelined", max_episode_steps=50)
    single = TorcsLaneKeepingEnv(max_episode_steps=50)
    try:
        obs, _ = venv.reset(seed=0)
        one, _ = single.reset()
        for k in range(60):
            obs, _, term, trunc, _ = venv.step(np.stack([pcontroller(o) for o in obs]))
            if k < 50:
                one, *_ = single.step(pcontroller(one))
                np.testing.assert_array_equal(obs[0], one)
                np.testing.assert_array_equal(obs[1], one)
            if k == 49:
                assert trunc.all()
        assert not (term | trunc).any()  # reset on step 51, then stepping again
    finally:
        venv.close()
        single.close()
    assert not torcs_pids()
