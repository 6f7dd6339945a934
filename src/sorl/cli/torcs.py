"""``sorl torcs ...``: check the installation, list tracks, drive an episode (also rendered)."""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sorl.cli.common import Parser, Recording, clip, video_path

__all__ = ["main"]


class _UsageError(Exception):
    """Bad input found after parsing (a policy file that is not there, ...): one line, exit 2."""


def _parser() -> argparse.ArgumentParser:
    p = Parser(prog="sorl torcs", description="The real-TORCS lane-keeping environment.")
    sub = p.add_subparsers(dest="cmd", metavar="{check,tracks,drive,replay}",
                           parser_class=Parser)  # fmt: skip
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
                   help="with --render or --video: behind (default), close, bonnet, side, top, "
                        "tv, or TORCS's LIST/INDEX")  # fmt: skip
    d.add_argument("--video", action="append", type=video_path, metavar="FILE",
                   help="record the episode to FILE (.mp4, or .gif; repeat for both) with "
                        "speed, actions, D and the gate drawn on each frame (a real TORCS "
                        "window under Xvfb, at its real-time pace)")  # fmt: skip
    d.add_argument("--clip", type=clip, metavar="FROM:TO",
                   help="with --video: only the frames between FROM and TO metres raced")
    r = sub.add_parser("replay", help="drive a traced episode again in a TORCS window, to a "
                                      "video (no policy needed)")  # fmt: skip
    r.add_argument("trace", type=Path,
                   help="a run's traces/*.npz (e.g. RUN/traces/eval-best.npz)")  # fmt: skip
    r.add_argument("--video", action="append", type=video_path, metavar="FILE", required=True,
                   help="write FILE (.mp4, or .gif; repeat for both)")  # fmt: skip
    r.add_argument("--steps", type=clip, metavar="FROM:TO",
                   help="only steps FROM to TO (default: the whole episode)")  # fmt: skip
    r.add_argument("--config", type=Path, metavar="TOML",
                   help="the run's config.toml (default: two folders above TRACE)")
    r.add_argument("--render-size", type=_size, default=(640, 480), metavar="WxH")
    r.add_argument("--camera", default="behind", type=_camera)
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
    except SystemExit as exc:  # --help (0), or bad input, told in one line (2)
        return int(exc.code or 0)
    try:
        if args.cmd == "check":
            return _check(args.seconds)
        if args.cmd == "tracks":
            return _tracks()
        if args.cmd == "replay":
            return _replay(args)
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
    from sorl.envs.torcs.tracks import list_tracks

    ok = True

    def line(good: bool, what: str, fix: str = "") -> None:
        nonlocal ok
        ok &= good
        print(f"{'OK  ' if good else 'FAIL'} {what}" + ("" if good or not fix else f"  -> {fix}"))

    # What the launcher itself checks, so that check fails exactly where a launch would.
    for part in launcher.parts():
        if part.problem:
            line(False, part.problem, launcher.INSTALL_HINT)
        else:
            tracks = f" ({len(list_tracks())} tracks)" if part.key == "data" else ""
            line(True, part.found + tracks)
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

    def act(obs: Any) -> Any:
        return agent.act(obs, deterministic=True)

    act.agent = agent  # type: ignore[attr-defined]  # the video's D
    return act


@dataclass
class _Episode:
    """What a drive records: the return, and per step the speed and the car's position."""

    steps: int = 0
    ret: float = 0.0
    speeds: list[float] = field(default_factory=list)
    xs: list[float] = field(default_factory=list)
    ys: list[float] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)
    wall: float = 0.0


def _episode(
    env: Any, obs: Any, policy: Any, after_step: Callable[[int, bool], None] | None = None,
    observer: Any = None,
) -> _Episode:
    """Drive ``env`` from ``obs`` until the episode ends; ``after_step(steps, done)`` each step,
    and ``observer.step`` (:class:`sorl.video.EpisodeRecorder`) too."""
    ep = _Episode()
    t0 = time.perf_counter()
    while True:
        prev, a = obs, policy(obs)
        obs, r, term, trunc, ep.info = env.step(a)
        if observer is not None:
            observer.step(prev, a, float(r), ep.info, {})
        ep.steps += 1
        ep.ret += float(r)
        s = ep.info["sensors"]
        ep.speeds.append(s["speedX"])
        ep.xs.append(s.get("x", math.nan))
        ep.ys.append(s.get("y", math.nan))
        if after_step is not None:
            after_step(ep.steps, term or trunc)
        if term or trunc:
            break
    ep.wall = time.perf_counter() - t0
    return ep


def _summary(track: Any, args: argparse.Namespace, ep: _Episode) -> str:
    """Print the lines every drive's summary starts with; returns the termination reason."""
    reason = ep.info.get("termination") or ep.info.get("sim_failure") or "time_limit"
    print(f"track        {track.id} ({track.title}, {track.length:.0f} m)")
    print(f"policy       {args.policy}" + (f" @ {args.target_kmh:g} km/h"
                                          if args.policy == "pcontroller" else ""))  # fmt: skip
    print(f"steps        {ep.steps} / {args.max_steps}")
    print(f"return       {ep.ret:.1f} ({args.reward})")
    print(f"distance     {ep.info['distance']:.1f} m")
    print(f"mean speed   {sum(ep.speeds) / len(ep.speeds):.1f} km/h")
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
    if args.clip is not None and not args.video:
        raise _UsageError("--clip needs --video")
    if args.render is not None or args.video:
        if args.render_every < 1:
            raise _UsageError("--render-every must be positive")
        return _drive_rendered(track, policy, args)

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
    try:
        obs, _ = env.reset()
        ep = _episode(env, obs, policy)
    finally:
        env.close()
    reason = _summary(track, args, ep)
    print(f"wall         {ep.wall:.2f} s ({ep.steps / ep.wall:.0f} steps/s)")
    if args.plot is not None:
        _plot(track, ep.xs, ep.ys, args.plot, f"{args.policy}: {reason} after {ep.steps} steps")
        print(f"map          {args.plot}")
    return 0


def _drive_rendered(track: Any, policy: Any, args: argparse.Namespace) -> int:
    """Drive one episode in a TORCS window under Xvfb: screenshots into ``args.render`` every
    ``args.render_every`` steps, and/or a video per ``args.video``."""
    from PIL import Image

    from sorl.envs.torcs import render
    from sorl.envs.torcs.env import TorcsLaneKeepingEnv
    from sorl.envs.torcs.launcher import TorcsNotInstalled
    from sorl.errors import SimulatorError

    if missing := render.render_problems():
        what = "--render" if args.render is not None else "--video"
        print(f"sorl torcs: error: {what} needs: {'; '.join(missing)}; "
              f"{render.INSTALL_RENDER_HINT}", file=sys.stderr)  # fmt: skip
        return 1
    every, size, camera = args.render_every, tuple(args.render_size), args.camera
    out: Path | None = args.render
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        for old in [*out.glob("step_*.png"), *out.glob("menu_*.png")]:  # a previous run's
            old.unlink()
    try:
        env = TorcsLaneKeepingEnv(
            track.id, reward=args.reward, action_mode=args.action_mode,
            max_episode_steps=args.max_steps, render_mode="rgb_array", render_size=size,
            camera=camera,
        )  # fmt: skip
    except (TorcsNotInstalled, render.RenderError) as exc:
        print(f"sorl torcs: error: {exc}", file=sys.stderr)
        return 1
    shots: list[Path] = []
    with Recording() as rec:
        recorder = None
        try:
            if args.video:
                from sorl.video import recorder_for

                recorder = rec.recorder = recorder_for(
                    env, args.video, getattr(policy, "agent", None),
                    title=f"{args.policy} on {track.id}", clip=args.clip)
                if args.action_mode == "2d":
                    recorder.action_names = ("steer", "pedal")
            t_start = time.perf_counter()
            try:
                obs, info = env.reset()
            except SimulatorError as exc:
                where = ""
                if out is not None and env.menu_frames:
                    for i, img in enumerate(env.menu_frames):
                        img.save(out / f"menu_{i}.png")
                    where = f" (menu screens seen: {out}/menu_*.png)"
                print(f"sorl torcs: error: {exc}{where}", file=sys.stderr)
                return 1
            startup = time.perf_counter() - t_start

            def shot(step: int) -> None:
                if out is not None:
                    p = out / f"step_{step:05d}.png"
                    Image.fromarray(env.render()).save(p)
                    shots.append(p)

            def after_step(steps: int, done: bool) -> None:
                if steps % every == 0 or done:
                    shot(steps)

            shot(0)
            if recorder is not None:
                recorder.reset(0, obs, info)
            ep = _episode(env, obs, policy, after_step, recorder)
        finally:
            env.close()
    videos = rec.videos
    _summary(track, args, ep)
    print(f"startup      {startup:.1f} s (Xvfb, TORCS menus, race loading, handshake)")
    print(f"wall         {ep.wall:.2f} s ({ep.steps / ep.wall:.0f} steps/s, "
          "TORCS's real-time pace)")  # fmt: skip
    if out is not None:
        print(f"screenshots  {len(shots)} in {out} (every {every} steps, {size[0]}x{size[1]}, "
              f"camera {camera})")  # fmt: skip
    for v in videos:
        print(f"video        {v['path']} ({v['frames']} frames at {v['fps']:g} fps, "
              f"{size[0]}x{size[1]}, camera {camera})")  # fmt: skip
    return 0


def _replay(args: argparse.Namespace) -> int:
    """Drive ``args.trace`` again in a window into ``args.video``; exit 1 if it drifted."""
    import numpy as np

    from sorl.config import load_toml
    from sorl.envs.torcs import render
    from sorl.errors import SorlError
    from sorl.video import VideoWriter, replay

    cfg_path = args.config or args.trace.parent.parent / "config.toml"
    try:
        with np.load(args.trace) as z:
            trace = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise _UsageError(f"{args.trace}: not a trace (.npz): {exc}") from None
    if "action" not in trace:
        raise _UsageError(f"{args.trace}: the trace has no executed actions (logged before "
                          "sorl kept them): nothing to replay")  # fmt: skip
    if not cfg_path.is_file():
        raise _UsageError(f"{cfg_path}: no config.toml; name the run's with --config")
    env_kwargs = dict(load_toml(cfg_path).get("env_kwargs", {}))
    steps = None if args.steps is None else (int(args.steps[0]), int(args.steps[1]))
    writers = [VideoWriter(v, 50.0) for v in args.video]
    title = f"{args.trace.parent.parent.name}: {args.trace.stem}"
    try:
        meta = replay(trace, env_kwargs, lambda f: [w.add(f) for w in writers], steps=steps,
                      title=title, size=tuple(args.render_size), camera=args.camera)  # fmt: skip
    except (render.RenderError, SorlError, OSError) as exc:
        for w in writers:
            w.abort()
        print(f"sorl torcs: error: replay: {exc}", file=sys.stderr)
        return 1
    except BaseException:
        for w in writers:
            w.abort()
        raise
    lo, hi = meta["steps"]
    for w in writers:
        n = w.close()
        print(f"video        {w.path} ({n} frames at {w.file_fps:g} fps, steps {lo}-{hi})")
    if not meta["matched"]:
        print(f"sorl torcs: warning: the replay drifted from the trace (speed off by up to "
              f"{meta['max_speed_diff']:.3g} km/h): the video is not exactly that episode "
              "(docs/torcs.md, 'Videos')", file=sys.stderr)  # fmt: skip
        return 1
    print("matched      the replay's speed equalled the trace's at every step")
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
