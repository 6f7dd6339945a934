"""``sorl train`` and ``sorl evaluate``: every ``train`` option is a field of
:class:`sorl.config.TrainConfig`, spelled ``--section.field`` for nested ones; ``--config FILE``
reads a TOML file first and options on the command line win."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tomllib
import traceback
import typing
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

from sorl import interrupt
from sorl.cli.common import Parser, Recording, clip, video_path
from sorl.config import TrainConfig, coerce, field_docs, load_toml, merge, validate
from sorl.errors import ConfigError, NonFiniteLossError, SorlError


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _add_fields(p: argparse.ArgumentParser, cls: type, prefix: str = "") -> None:
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        key = prefix + f.name
        if dataclasses.is_dataclass(tp):
            g = p.add_argument_group(
                f"{f.name} ({tp.__doc__.splitlines()[0] if tp.__doc__ else ''})"
            )
            _add_fields(g, tp, key + ".")  # type: ignore[arg-type]
            continue
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        # the field's docstring in sorl.config: one source for --help, TOML and the API
        doc = field_docs(cls).get(f.name, "").replace("%", "%%")
        kw: dict[str, Any] = {"dest": key, "default": None, "help": f"{doc} (default: {default})"}
        if get_origin(tp) is Literal:
            kw["choices"] = get_args(tp)
            kw["metavar"] = "{" + ",".join(get_args(tp)) + "}"
        elif get_origin(tp) is tuple:
            kw["nargs"] = "+"
            kw["metavar"] = "V"
        elif get_origin(tp) is dict or tp is dict:
            kw["nargs"] = "*"
            kw["metavar"] = "KEY=VALUE"
        elif tp is bool:
            kw["metavar"] = "{true,false}"
        else:
            kw["metavar"] = getattr(tp, "__name__", "V").upper()
        p.add_argument(_flag(prefix + f.name), **kw)


def _kv(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for it in items:
        if "=" not in it:
            raise ConfigError(f"env_kwargs: expected KEY=VALUE, got {it!r}")
        k, v = it.split("=", 1)
        try:
            out[k] = tomllib.loads(f"v = {v}")["v"]
        except tomllib.TOMLDecodeError:
            out[k] = v
    return out


def _config_file(path: str) -> dict[str, Any]:
    """A ``--config`` file's settings, with the grid recipe it may ``include`` beneath them
    (``include = "../experiments/recipes/torcs-ou-reflect.toml"``: one TORCS recipe for the
    grids and the main job)."""
    data = load_toml(path)
    if "include" not in data:
        return data
    from sorl.experiments.plan.recipes import GridError, train_config_file

    try:
        return train_config_file(path, data)
    except GridError as e:
        raise ConfigError(f"--config {path}: {e}") from None


def _overrides(ns: argparse.Namespace) -> dict[str, Any]:
    """Nested dict of the options actually given on the command line."""
    hints = typing.get_type_hints(TrainConfig)
    out: dict[str, Any] = {}
    for key, value in vars(ns).items():
        if value is None or key in ("config", "resume", "command"):
            continue
        parts = key.split(".")
        if parts[0] not in hints:
            continue
        if key == "env_kwargs":
            value = _kv(value)
        elif len(parts) == 1:
            value = coerce(value, hints[key], key)
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = value
    return out


def train_main(argv: list[str]) -> int:
    p = Parser(prog="sorl train", description="Train an agent (any Gymnasium Box-action env).")
    p.add_argument("--config", help="TOML file of settings (command-line options win)")
    p.add_argument("--resume", metavar="RUN_DIR", help="continue the run in RUN_DIR")
    p.add_argument("--json", action="store_true",
                   help="print the final summary as one JSON line instead of a table")
    _add_fields(p, TrainConfig)
    p._option_string_actions["--episodes"].help = (
        "stop after N episodes (default: 0, no limit); given without --steps (here or in "
        "--config), it lifts the step limit too (--steps 0), as sorl.train(episodes=N) does"
    )
    ns = p.parse_args(argv)
    from sorl import api, checkpoint
    from sorl.training.records import CKPT

    file = _config_file(ns.config) if ns.config else {}
    over = _overrides(ns)
    if ("episodes" in over or "episodes" in file) and "steps" not in over and "steps" not in file:
        # An episode budget alone would otherwise still stop at the default 50,000 steps.
        over["steps"] = 0
    if ns.resume:
        merged: dict[str, Any] = {}
        for src in (file, over):
            for k, v in src.items():
                merged[k] = {**merged.get(k, {}), **v} if isinstance(v, dict) else v
        cfg = api.resume_config(ns.resume, merged)
        ckpt = Path(cfg.run_dir) / CKPT
        if ckpt.exists():
            # A corrupt checkpoint is refused here, before the "training ..." line.
            checkpoint.load(ckpt)
    else:
        cfg = validate(merge(merge(TrainConfig(), file) if file else TrainConfig(), over))
        if not cfg.run_dir:
            cfg = dataclasses.replace(cfg, run_dir=api.default_run_dir(cfg))
        api.check_fresh_run_dir(cfg.run_dir)
    env = api.make_env(cfg.env, **cfg.env_kwargs)
    try:
        agent = api.agent_from_config(cfg, env)
        print(
            f"sorl: training {cfg.algo} on {cfg.env} (seed {cfg.seed}) -> {cfg.run_dir}",
            file=sys.stderr,
        )
        interrupt.sigterm_as_interrupt()
        try:
            summary = api.train(agent, env, run_dir=cfg.run_dir, resume=bool(ns.resume))
        except KeyboardInterrupt:
            print(
                f"sorl: {interrupt.how()}; checkpoint saved, continue with: "
                + resume_command(cfg.run_dir),
                file=sys.stderr,
            )
            return interrupt.exit_status()
        except Exception as e:
            return _died(e, cfg.run_dir)
    finally:
        env.close()
    _print_summary(summary, as_json=ns.json)
    try:
        from sorl.plots import learning_curve

        png = learning_curve(cfg.run_dir)
        print(f"sorl: learning curve {png}", file=sys.stderr)
    except Exception as e:  # a plot must never fail a finished run
        print(f"sorl: could not draw the learning curve ({e})", file=sys.stderr)
    return 0


def _died(e: Exception, run_dir: str) -> int:
    """One line on why a run stopped and how to continue it: exit 2, or 1 (and a traceback)
    for an error that is not one of sorl's own (a bug to report)."""
    from sorl.training.records import CKPT

    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    why = lines[0] if lines else type(e).__name__
    if not isinstance(e, SorlError):
        traceback.print_exception(e)
        why = f"{type(e).__name__}: {why}"
    if (Path(run_dir) / CKPT).exists() and not isinstance(e, NonFiniteLossError):
        why += f"; the checkpoint is kept, continue with: {resume_command(run_dir)}"
    print(f"sorl train: error: {why}", file=sys.stderr)
    return 2 if isinstance(e, SorlError) else 1


def resume_command(run_dir: str) -> str:
    """The command that continues ``run_dir``, spelled so that it runs when pasted: ``sorl`` if
    that is the program on PATH, else the path this one was started as (``.venv/bin/sorl``), else
    ``python -m sorl.cli``."""
    import os
    import shlex
    import shutil

    argv0 = sys.argv[0] if sys.argv and sys.argv[0] else ""
    if os.path.basename(argv0) == "sorl" and os.path.exists(argv0):
        on_path = shutil.which("sorl")
        same = on_path is not None and os.path.samefile(on_path, argv0)
        prog = "sorl" if same else shlex.quote(argv0 if "/" in argv0 else "./" + argv0)
    else:
        prog = f"{shlex.quote(sys.executable)} -m sorl.cli"
    return f"{prog} train --resume {shlex.quote(str(run_dir))}"


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:,.0f}" if abs(v) >= 1e4 else f"{v:.4g}"
    if isinstance(v, dict):
        return ", ".join(f"{a} {_fmt(b)}" for a, b in v.items())
    return str(v)


def _print_summary(summary: dict[str, Any], as_json: bool = False) -> None:
    """The run's summary, once: a table, or with ``as_json`` one JSON line (for scripts)."""
    if as_json:
        print(json.dumps(summary), flush=True)
        return
    from rich.console import Console
    from rich.table import Table

    t = Table(title="sorl run summary", show_header=False)
    for k, v in summary.items():
        t.add_row(k, _safety_cell(v) if k == "safety" else _fmt(v))
    Console().print(t)


def _safety_cell(s: dict[str, Any]) -> str:
    """The summary's crash figures in one line: the rates, then the crashes by cause."""
    km = "" if s.get("per_km") is None else f", {_fmt(s['per_km'])} / km"
    causes = ", ".join(f"{k} {c['crashes']}" for k, c in s.get("causes", {}).items())
    return (f"{s['crashes']} crashes in {s['steps']:,} steps: {_fmt(s['per_100k_steps'])} / "
            f"100k steps{km} ({causes}; {s['censored']} cut episodes)")


def evaluate_main(argv: list[str]) -> int:
    p = Parser(prog="sorl evaluate", description="Evaluate a trained agent without noise.")
    p.add_argument("run_dir", help="a run directory or checkpoint file")
    p.add_argument("--episodes", type=int, default=5, help="evaluation episodes (default: 5)")
    p.add_argument("--gate", action="store_true", help="act through the survival gate")
    p.add_argument("--seed", type=int, default=12345,
                   help="seed of the episode resets (default: 12345)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON line")
    p.add_argument("--video", action="append", type=video_path, metavar="FILE",
                   help="record the episodes to FILE (.mp4, or .gif; repeat for both) with "
                        "speed, actions, D and the gate drawn on each frame (TORCS: a real "
                        "window under Xvfb, at the simulator's real-time pace)")  # fmt: skip
    p.add_argument("--clip", type=clip, metavar="FROM:TO",
                   help="with --video: only the frames between FROM and TO metres raced "
                        "(g-track-1's decisive corner: 930:1030)")  # fmt: skip
    ns = p.parse_args(argv)
    if ns.episodes < 1:
        p.error("--episodes must be >= 1")
    if ns.clip is not None and not ns.video:
        p.error("--clip needs --video")
    from sorl import api, checkpoint

    payload = checkpoint.load(ns.run_dir)
    cfg = payload["config"]
    render = {"render_mode": "rgb_array"} if ns.video else {}
    env = api.make_env(cfg.env, **cfg.env_kwargs, **render)
    with Recording() as rec:
        try:
            agent = api.load(ns.run_dir, env)
            if ns.gate and "gated" not in agent.eval_modes:
                p.error(f"--gate needs a survival agent; {cfg.algo} has no gate")
            if ns.video:
                from sorl.video import recorder_for

                rec.recorder = recorder_for(env, ns.video, agent,
                                            title=f"{cfg.algo} seed {cfg.seed}", clip=ns.clip)
            ev = api.evaluate(agent, env, ns.episodes, gate=ns.gate, seed=ns.seed,
                              observer=rec.recorder)
        finally:
            env.close()
    videos = rec.videos
    if ns.json:
        out = {"run": str(ns.run_dir), "algo": cfg.algo, "env": cfg.env, **ev}
        if videos:
            out["videos"] = videos
        print(json.dumps(out))
        return 0
    line = (f"sorl evaluate: {cfg.algo} on {cfg.env}: return {ev['mean_return']:.1f} +/- "
            f"{ev['std_return']:.1f} over {ns.episodes} episode(s) (mean length "
            f"{ev['mean_length']:.0f}, survived {ev['survived']:.0%}")
    if ns.gate:
        line += f", gate activations {ev['gate_activations']:.1f} per episode"
    print(line + ")")
    for v in videos:
        print(f"sorl evaluate: video {v['path']} ({v['frames']} frames at {v['fps']:g} fps, "
              f"{v['avoid']} marked AVOID)")  # fmt: skip
    return 0
