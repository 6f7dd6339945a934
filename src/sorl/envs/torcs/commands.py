"""``sorl torcs ...``: check the installation, list tracks, drive an episode."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any, NoReturn

__all__ = ["main"]


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    """argparse that reports bad input as one line (``sorl torcs: error: ...``), exit 2."""

    def error(self, message: str) -> NoReturn:
        raise _UsageError(message)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="sorl torcs", description="The real-TORCS lane-keeping environment.")
    sub = p.add_subparsers(dest="cmd", metavar="{check,tracks,drive}", parser_class=_Parser)
    sub.required = True
    c = sub.add_parser("check", help="check the TORCS installation (and run a 1 s race)")
    c.add_argument("--seconds", type=float, default=1.0, help="simulated seconds to drive")
    sub.add_parser("tracks", help="list installed tracks")
    d = sub.add_parser("drive", help="drive one episode and print a summary")
    d.add_argument("--policy", default="pcontroller",
                   help="'pcontroller' or a saved agent (sorl.load PATH)")  # fmt: skip
    d.add_argument("--track", default="road/g-track-1")
    d.add_argument("--reward", default="paper-a", choices=["paper-a", "paper-b", "ddpg"])
    d.add_argument("--action-mode", default="3d", choices=["3d", "2d"])
    d.add_argument("--max-steps", type=int, default=3000, help="max-allowed step (n_max)")
    d.add_argument("--target-kmh", type=float, default=70.0, help="pcontroller cruise speed")
    d.add_argument("--plot", type=Path, metavar="PNG",
                   help="save the driven line over the track map")  # fmt: skip
    d.add_argument("--render", type=Path, metavar="DIR",
                   help="save PNG screenshots of a real TORCS window (Xvfb) into DIR")  # fmt: skip
    d.add_argument("--render-every", type=int, default=50, metavar="N",
                   help="with --render: a screenshot every N steps (and the last one)")  # fmt: skip
    d.add_argument("--render-size", type=_size, default=(640, 480), metavar="WxH",
                   help="with --render: window size (default 640x480)")  # fmt: skip
    d.add_argument("--camera", default="behind", type=_camera,
                   help="with --render: behind (default), close, bonnet, side, top, tv, "
                        "or TORCS's LIST/INDEX")  # fmt: skip
    return p


def _camera(text: str) -> str:
    from sorl.envs.torcs.render import parse_camera

    try:
        parse_camera(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _size(text: str) -> tuple[int, int]:
    w, sep, h = text.lower().partition("x")
    if not (sep and w.isdigit() and h.isdigit()) or not (160 <= int(w) <= 4096 >= int(h) >= 120):
        raise argparse.ArgumentTypeError(f"expected WxH (e.g. 800x600), not {text!r}")
    return int(w), int(h)


def main(argv: list[str]) -> int:
    """Run ``sorl torcs ARGV``; returns the exit status (2 for bad input)."""
    try:
        args = _parser().parse_args(argv)
    except _UsageError as exc:
        print(f"sorl torcs: error: {exc}", file=sys.stderr)
        return 2
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    try:
        if args.cmd == "check":
            return _check(args.seconds)
        if args.cmd == "tracks":
            return _tracks()
        return _drive(args)
    except _UsageError as exc:
        print(f"sorl torcs: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sorl torcs: interrupted", file=sys.stderr)
        return 130


# -- check ------------------------------------------------------------------------------------
def _check(seconds: float) -> int:
    from sorl.envs.torcs import launcher
    from sorl.envs.torcs.tracks import data_dir, list_tracks

    ok = True

    def line(good: bool, what: str, fix: str = "") -> None:
        nonlocal ok
        ok &= good
        print(f"{'OK  ' if good else 'FAIL'} {what}" + ("" if good or not fix else f"  -> {fix}"))

    home = launcher.torcs_home()
    lib_dir = launcher.SYSTEM_LIB_DIR
    line((lib_dir / "torcs-bin").is_file(), f"torcs-bin in {lib_dir}", "apt-get install torcs")
    tracks = list_tracks()
    line(bool(tracks), f"TORCS data in {data_dir()} ({len(tracks)} tracks)",
         "apt-get install torcs-data")  # fmt: skip
    line((home / "libs").is_dir() and (home / "local").is_dir(), f"overlay in {home}",
         launcher.INSTALL_HINT)  # fmt: skip
    robot = home / "libs" / "drivers" / launcher.ROBOT / f"{launcher.ROBOT}.so"
    line(robot.is_file(), f"robot built: {robot}", launcher.INSTALL_HINT)
    if not ok:
        return 1
    from sorl.envs.torcs.controllers import pcontroller
    from sorl.envs.torcs.env import TorcsLaneKeepingEnv

    try:
        env = TorcsLaneKeepingEnv()
    except Exception as exc:
        line(False, f"environment: {exc}", launcher.INSTALL_HINT)
        return 1
    try:
        obs, info = env.reset()
        steps = max(1, int(seconds / 0.02))
        t0 = time.perf_counter()
        for _ in range(steps):
            obs, _, term, trunc, info = env.step(pcontroller(obs))
            if term or trunc:
                break
        wall = time.perf_counter() - t0
        line(True, f"handshake on port {env.port}, reset {env.last_reset_ms:.0f} ms; drove "
             f"{steps} steps ({info['distance']:.1f} m) at {steps / wall:.0f} steps/s")  # fmt: skip
    except Exception as exc:
        line(False, f"1-second race: {exc}", launcher.INSTALL_HINT)
    finally:
        env.close()
    return 0 if ok else 1


# -- tracks -----------------------------------------------------------------------------------
def _tracks() -> int:
    from rich.console import Console
    from rich.table import Table

    from sorl.envs.torcs.tracks import data_dir, list_tracks

    tracks = list_tracks()
    if not tracks:
        print(f"sorl torcs: error: no tracks under {data_dir()} (apt-get install torcs-data)",
              file=sys.stderr)  # fmt: skip
        return 1
    table = Table(title=f"TORCS tracks in {data_dir()}")
    for col, kw in (("track", {}), ("name", {}), ("category", {}),
                    ("length (m)", {"justify": "right"}), ("width (m)", {"justify": "right"})):
        table.add_column(col, **kw)  # type: ignore[arg-type]  # fmt: skip
    for t in tracks:
        table.add_row(t.id, t.title, t.category, f"{t.length:.1f}", f"{t.width:.1f}")
    Console().print(table)
    return 0


# -- drive ------------------------------------------------------------------------------------
def _policy(spec: str, target_kmh: float, action_mode: str) -> Any:
    if spec == "pcontroller":
        from sorl.envs.torcs.controllers import pcontroller

        return lambda obs: pcontroller(obs, target_kmh, action_mode=action_mode)
    path = Path(spec)
    if not path.exists():
        raise _UsageError(f"--policy {spec!r}: neither 'pcontroller' nor an existing path")
    import sorl  # lazily: pulls in jax

    agent = sorl.load(path)  # type: ignore[attr-defined]
    return lambda obs: agent.act(obs, deterministic=True)


def print_drive_summary(track: Any, args: argparse.Namespace, steps: int, ret: float,
                        info: dict[str, Any], speeds: list[float]) -> str:
    """Print the common lines of a drive's summary; returns the termination reason."""
    reason = info.get("termination") or info.get("sim_failure") or "time_limit"
    print(f"track        {track.id} ({track.title}, {track.length:.0f} m)")
    print(f"policy       {args.policy}" + (f" @ {args.target_kmh:g} km/h"
                                          if args.policy == "pcontroller" else ""))  # fmt: skip
    print(f"steps        {steps} / {args.max_steps}")
    print(f"return       {ret:.1f} ({args.reward})")
    print(f"distance     {info['distance']:.1f} m")
    print(f"mean speed   {sum(speeds) / len(speeds):.1f} km/h")
    print(f"termination  {reason}")
    return reason


def _drive(args: argparse.Namespace) -> int:
    from sorl.envs.torcs.tracks import resolve_track

    if args.max_steps < 1:
        raise _UsageError("--max-steps must be positive")
    try:
        track = resolve_track(args.track)
    except ValueError as exc:
        raise _UsageError(str(exc)) from None
    policy = _policy(args.policy, args.target_kmh, args.action_mode)
    if args.render is not None:
        if args.render_every < 1:
            raise _UsageError("--render-every must be positive")
        from sorl.envs.torcs.render import drive_rendered

        return drive_rendered(track, policy, args)

    from sorl.envs.torcs.env import TorcsLaneKeepingEnv
    from sorl.envs.torcs.launcher import TorcsLaunchError, TorcsNotInstalled

    try:
        env = TorcsLaneKeepingEnv(
            track.id, reward=args.reward, action_mode=args.action_mode,
            max_episode_steps=args.max_steps,
        )  # fmt: skip
    except (TorcsNotInstalled, TorcsLaunchError) as exc:
        print(f"sorl torcs: error: {exc}", file=sys.stderr)
        return 1
    xs, ys = [], []
    try:
        obs, info = env.reset()
        ret, speeds, steps = 0.0, [], 0
        t0 = time.perf_counter()
        while True:
            obs, r, term, trunc, info = env.step(policy(obs))
            steps += 1
            ret += float(r)
            s = info["sensors"]
            speeds.append(s["speedX"])
            xs.append(s.get("x", math.nan))
            ys.append(s.get("y", math.nan))
            if term or trunc:
                break
        wall = time.perf_counter() - t0
    finally:
        env.close()
    reason = print_drive_summary(track, args, steps, ret, info, speeds)
    print(f"wall         {wall:.2f} s ({steps / wall:.0f} steps/s)")
    if args.plot is not None:
        _plot(track, xs, ys, args.plot, f"{args.policy}: {reason} after {steps} steps")
        print(f"map          {args.plot}")
    return 0


def _plot(track: Any, xs: list[float], ys: list[float], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sorl.envs.torcs.tracks import track_outline

    o = track_outline(track)
    fig, ax = plt.subplots(figsize=(7, 7))
    ax.plot(o.left[:, 0], o.left[:, 1], "k-", lw=0.8)
    ax.plot(o.right[:, 0], o.right[:, 1], "k-", lw=0.8)
    ax.plot(o.centre[:, 0], o.centre[:, 1], "k:", lw=0.5)
    ax.plot(xs, ys, "r-", lw=1.2, label="car")
    ax.plot(xs[:1], ys[:1], "go", label="start")
    ax.set_aspect("equal")
    ax.set_title(f"{track.title} — {title}")
    ax.legend(loc="best")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
