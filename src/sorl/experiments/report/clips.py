"""The report's GIFs: each variant's best evaluation driven again in a TORCS window, around the
decisive part of the track (``sorl report RESULTS --gifs``).

No policy is needed: an evaluation's trace (``traces/eval-best.npz``) holds every executed
action, and TORCS is deterministic, so :func:`sorl.video.replay` drives the same episode again
and says whether it matched (its speed equal at every step). The decisive part is the tightest
corner of the track (g-track-1: the 60 m left at 931-1026 m) for a drive that reached it, and the
last :data:`TAIL_M` metres before the end for one that did not.

Each grid's GIFs are described in ``figures/GRID-best-evals.json`` (which trace, which steps,
matched or not), so that a report written later without ``--gifs`` embeds them only while they
still show the current best evaluations.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from sorl.experiments.analysis.loading import VariantData
from sorl.experiments.report.figures import best_eval_trace, track_geometry, unwrap_start

__all__ = ["LEAD_M", "TAIL_M", "clip_lines", "decisive_steps", "write_gifs"]

#: Metres of the approach shown before the decisive corner, and after it.
LEAD_M, AFTER_M = 80.0, 20.0
#: Metres shown before the end of a drive that did not reach the corner.
TAIL_M = 100.0
#: At most this many steps per clip (a car creeping along would make a long GIF).
MAX_STEPS = 600
_SIZE = (320, 240)


def decisive_steps(trace: dict[str, np.ndarray], track: str | None) -> tuple[int, int, str]:
    """(first step, last step, what they show) of the decisive part of a traced episode."""
    n = len(trace["action"])
    length, corners, _why = track_geometry(track)
    raced = np.asarray(trace.get("raced", np.full(n, np.nan)), np.float64)
    if corners and "dist" in trace:
        c0, c1, radius, side = min(corners, key=lambda c: (c[2], c[0]))
        dist = unwrap_start(np.asarray(trace["dist"], np.float64), length, raced)
        inside = np.flatnonzero((dist >= c0 - LEAD_M) & (dist <= c1 + AFTER_M))
        if inside.size and np.nanmax(dist) >= c1:
            i0 = int(inside[0])
            gaps = np.flatnonzero(np.diff(inside) > 1)  # the first pass only (not a later lap)
            i1 = int(inside[gaps[0]] if gaps.size else inside[-1]) + 1
            return i0, min(i1, i0 + MAX_STEPS), (f"the {radius:.0f} m {side} corner at "
                                                  f"{c0:.0f}-{c1:.0f} m from the line")  # fmt: skip
    ok = np.isfinite(raced)
    end = float(raced[ok][-1]) if ok.any() else 0.0
    i0 = int(np.argmax(raced >= end - TAIL_M)) if ok.any() else 0
    return max(i0, n - MAX_STEPS), n, f"its last {min(TAIL_M, end):.0f} m, up to where it ended"


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _env_kwargs(run_dir: Path) -> dict[str, Any]:
    from sorl.config import load_toml

    return dict(load_toml(run_dir / "config.toml").get("env_kwargs", {}))


def write_gifs(gname: str, variants: dict[str, VariantData], track: str | None, figs: Path,
               paired: bool) -> Path | None:  # fmt: skip
    """Replay each variant's best evaluation around its decisive part into GIFs under
    ``figs`` (one, side by side, where the grid pairs its variants; else one per variant) and
    their description ``figs/GRID-best-evals.json``; returns that file (None: no trace)."""
    from sorl.video import VideoWriter, replay, side_by_side

    arms: list[dict[str, Any]] = []
    clips: list[list[np.ndarray]] = []
    for v in variants.values():
        best = best_eval_trace(v)
        if best is None:
            continue
        run, trace = best
        i0, i1, what = decisive_steps(trace, track)
        frames: list[np.ndarray] = []
        meta = replay(trace, _env_kwargs(run.dir), frames.append, steps=(i0, i1), size=_SIZE,
                      title=f"{v.name} seed {run.seed}")  # fmt: skip
        arms.append({"variant": v.name, "run": run.dir.name, "seed": run.seed,
                     "trace_sha256": _sha(run.dir / "traces" / "eval-best.npz"),
                     "steps": list(meta["steps"]), "shows": what, "matched": meta["matched"],
                     "max_speed_diff": meta["max_speed_diff"],
                     "best_eval_return": run.m.get("best_eval_return")})  # fmt: skip
        clips.append(frames)
    if not arms:
        return None
    if paired:
        groups = [(f"{gname}-best-evals.gif", arms, side_by_side(clips, _SIZE[0]))]
    else:
        groups = [(f"{gname}-best-eval-{a['variant']}.gif", [a], c)
                  for a, c in zip(arms, clips, strict=True)]  # fmt: skip
    gifs = []
    for name, members, frames in groups:
        width = _SIZE[0] * len(members)
        with VideoWriter(figs / name, fps=50.0, gif_every=2, gif_width=width) as w:
            for f in frames:
                w.add(f)
        gifs.append({"file": name, "variants": [a["variant"] for a in members]})
    meta_path = figs / f"{gname}-best-evals.json"
    tmp = meta_path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"grid": gname, "arms": arms, "gifs": gifs}, indent=1) + "\n")
    tmp.replace(meta_path)
    return meta_path


def clip_lines(gname: str, variants: dict[str, VariantData], figs: Path) -> list[str]:
    """The report's lines embedding the grid's GIFs, when ``figs/GRID-best-evals.json`` still
    describes the current best evaluations (else a line saying how to make them again)."""
    meta_path = figs / f"{gname}-best-evals.json"
    if not meta_path.exists():
        return []
    meta = json.loads(meta_path.read_text())
    current = {}
    for v in variants.values():
        best = best_eval_trace(v)
        if best is not None:
            current[v.name] = _sha(best[0].dir / "traces" / "eval-best.npz")
    arms = meta.get("arms", [])
    if any(current.get(a["variant"]) != a["trace_sha256"] for a in arms) or not arms:
        return [f"The GIFs of the best evaluations (`figures/{gname}-best-evals*.gif`) show "
                "older best evaluations; `sorl report RESULTS --gifs` makes them again.", ""]
    lines = ["Each variant's best evaluation driven again in a TORCS window from its executed "
             "actions (no policy involved), around the decisive part of the track; the overlay "
             "shows speed, distance raced, return and the executed steer / throttle / brake:"]
    for a in arms:
        ok = ("the replay's speed equalled the evaluation's at every step" if a["matched"] else
              f"**the replay drifted from the evaluation** (speed off by up to "
              f"{a['max_speed_diff']:.3g} km/h)")  # fmt: skip
        ret = a.get("best_eval_return")
        best = "" if ret is None else f", best evaluation return {ret:.6g}"
        lines.append(f"- {a['variant']}: seed {a['seed']} (`{a['run']}`){best}; steps "
                     f"{a['steps'][0]}-{a['steps'][1]}, {a['shows']}; {ok}.")  # fmt: skip
    lines.append("")
    for g in meta.get("gifs", []):
        lines += [f"![{', '.join(g['variants'])}](figures/{g['file']})", ""]
    return lines
