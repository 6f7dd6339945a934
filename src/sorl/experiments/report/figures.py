"""The report's figures (PNG): learning curves, episodes to convergence, the track map of the
survival run whose gate fired most, Kaplan-Meier curves of survival claims, and what explains
a run: every evaluation's return, crashes, gate firings and D per episode. The figures along
the track (where training episodes end, the speed of each arm's best evaluation, its corners
shaded) are :mod:`.track_figures`'; the style they share, :mod:`.plotting`'s."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from sorl.experiments.analysis import metrics
from sorl.experiments.analysis import survival_stats as ss
from sorl.experiments.analysis.loading import Run, VariantData
from sorl.experiments.report.plotting import _COLOURS, _plt, _save, _seed_colour, _seed_legend
from sorl.experiments.report.track_figures import (
    BEFORE_LINE_M,
    CORNER_RADIUS_M,
    best_eval_trace,
    fig_end_distance,
    fig_speed_distance,
    track_geometry,
    unwrap_start,
)

# The report's figures, those of track_figures included: they are imported from here.
__all__ = [
    "BEFORE_LINE_M",
    "CORNER_RADIUS_M",
    "ROLL",
    "best_eval_trace",
    "fig_convergence",
    "fig_curves",
    "fig_end_distance",
    "fig_episodes",
    "fig_eval_returns",
    "fig_km",
    "fig_speed_distance",
    "fig_track_map",
    "track_geometry",
    "unwrap_start",
]


def fig_curves(gname: str, variants: dict[str, VariantData], out: Path) -> Path | None:
    """Running max of episode return (median across seeds, min-max band), one panel per
    reward, R* dashed: the paper's Fig. 5 / Fig. 6 style."""
    plt = _plt()
    rewards = list(dict.fromkeys(v.reward for v in variants.values()))
    fig, axes = plt.subplots(1, len(rewards), figsize=(6.2 * len(rewards), 4.2), dpi=110,
                             squeeze=False)
    drew = False
    for ax, rw in zip(axes[0], rewards, strict=True):
        for i, v in enumerate(x for x in variants.values() if x.reward == rw):
            curves = [metrics.running_max(metrics.episode_returns(r.episodes)) for r in v.runs
                      if r.episodes]
            if not curves:
                continue
            n = max(len(c) for c in curves)
            a = metrics.aligned_curves(curves, n)
            x = np.arange(1, n + 1)
            c = _COLOURS[i % len(_COLOURS)]
            ax.plot(x, np.nanmedian(a, axis=0), color=c, lw=1.6,
                    label=f"{v.name} (median of {len(curves)})")
            if len(curves) > 1:
                ax.fill_between(x, np.nanmin(a, axis=0), np.nanmax(a, axis=0), color=c,
                                alpha=0.18, lw=0)
            drew = True
        tgt = next(v.target for v in variants.values() if v.reward == rw)
        ax.axhline(tgt, color="k", ls="--", lw=0.8, label=f"R* = {tgt:.6g}")
        ax.set_title(f"{gname}: reward {rw}" if rw else gname)
        ax.set_xlabel("training episode")
        ax.set_ylabel("max achieved total reward")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    if not drew:
        plt.close(fig)
        return None
    fig.suptitle("Running max of episode return; band: min-max across seeds", fontsize=9)
    return _save(fig, out / f"{gname}-curves.png")


def fig_convergence(gname: str, variants: dict[str, VariantData], out: Path) -> Path | None:
    """Episodes to convergence per variant: box plot with every run as a dot; censored runs
    (never converged) as open triangles at the budget."""
    plt = _plt()
    vs = [v for v in variants.values() if v.done]
    if not vs:
        return None
    fig, ax = plt.subplots(figsize=(1.6 * len(vs) + 2.5, 4.0), dpi=110)
    rng = np.random.default_rng(0)
    data = [v.conv()[0] for v in vs]
    ax.boxplot(data, widths=0.5, showfliers=False)
    for i, v in enumerate(vs, start=1):
        x, c = v.conv()
        jit = rng.uniform(-0.12, 0.12, len(x))
        xs = np.asarray(x)
        cc = np.asarray(c, bool)
        ax.scatter(i + jit[cc], xs[cc], color=_COLOURS[(i - 1) % len(_COLOURS)], zorder=3, s=22)
        ax.scatter(i + jit[~cc], xs[~cc], facecolors="none", edgecolors="k", marker="^",
                   zorder=3, s=30, label="not converged (at budget)" if i == 1 or not cc.all()
                   else None)
    budget = max(v.budget for v in vs)
    ax.axhline(budget, color="k", ls=":", lw=0.8)
    ax.set_xticks(range(1, len(vs) + 1), [v.name for v in vs], rotation=20, fontsize=8)
    ax.set_ylabel("episodes to convergence")
    ax.set_title(f"{gname}: episodes to convergence (budget {budget})")
    handles, labels = ax.get_legend_handles_labels()
    uniq = dict(zip(labels, handles, strict=False))
    if uniq:
        ax.legend(uniq.values(), uniq.keys(), fontsize=8, loc="lower left")
    ax.grid(alpha=0.3, axis="y")
    return _save(fig, out / f"{gname}-convergence.png")


def _traces(run: Run) -> list[tuple[int, dict[str, np.ndarray]]]:
    out = []
    for p in sorted((run.dir / "traces").glob("episode-*.npz")):
        with np.load(p) as z:
            t = {k: z[k] for k in z.files}
        if "x" in t and np.isfinite(t["x"]).any():
            out.append((int(p.stem.split("-")[1]), t))
    return out


def _gate_total(r: Run) -> int:
    return sum(int(e.get("gate_activations") or 0) for e in r.episodes)


def fig_track_map(variants: dict[str, dict[str, VariantData]], track: str | None,
                  out: Path) -> tuple[Path | None, str]:
    """The car's driven line on the track outline, coloured by predicted danger D, gate firings
    marked, for the earliest and the latest traced episode of one survival run: the one whose
    gate fired most (where the map has most to show), the first such run on ties."""
    best: tuple[int, int] | None = None
    run = None
    order = 0
    for vs in variants.values():
        for v in vs.values():
            if not v.algo.startswith("so-"):
                continue
            for r in v.runs:
                order += 1
                if not _traces(r):
                    continue
                key = (_gate_total(r), -order)
                if best is None or key > best:
                    best, run = key, r
    if run is None:
        return None, "no survival run has a trace with positions (trace_every = 0, or no TORCS)"
    tr = _traces(run)
    picks = [tr[0], tr[-1]] if len(tr) > 1 else [tr[0]]
    outline = None
    if track:
        try:
            from sorl.envs.torcs.tracks import track_outline

            outline = track_outline(track)
        except Exception as e:  # no TORCS data here: draw the lines without the outline
            note = f"track outline unavailable ({e})"
        else:
            note = ""
    else:
        note = "no track named in the grid"
    plt = _plt()
    fig, axes = plt.subplots(1, len(picks), figsize=(6.0 * len(picks), 5.6), dpi=110,
                             squeeze=False)
    sc = None
    for ax, (ep, t) in zip(axes[0], picks, strict=True):
        if outline is not None:
            for edge in (outline.left, outline.right):
                ax.plot(edge[:, 0], edge[:, 1], color="0.55", lw=0.7)
            ax.plot(outline.centre[:, 0], outline.centre[:, 1], color="0.8", lw=0.5, ls="--")
            ax.plot(*outline.centre[0], marker="s", color="k", ms=4)
        # a base agent's traces have no danger and gate columns (since 2026-12-24)
        danger = t.get("danger", np.full(len(t["x"]), np.nan))
        d = np.where(np.isfinite(danger), danger, np.nan)
        sc = ax.scatter(t["x"], t["y"], c=d, cmap="viridis", vmin=0.0, vmax=1.0, s=4,
                        zorder=3)
        fired = t.get("fired", np.zeros(len(t["x"]))) > 0.5
        if fired.any():
            ax.scatter(t["x"][fired], t["y"][fired], marker="x", color="r", s=18, lw=0.8,
                       zorder=4, label=f"gate fired ({int(fired.sum())} steps)")
            ax.legend(fontsize=8, loc="upper right")
        ax.plot(t["x"][-1], t["y"][-1], marker="o", mfc="none", mec="r", ms=8, zorder=5)
        dist = t["dist"][np.isfinite(t["dist"])]
        far = f", {dist[-1]:.0f} m from start" if dist.size else ""
        ax.set_title(f"{run.label}, seed {run.seed}\n{run.run_id}\ntraining episode {ep} "
                     f"({len(t['x'])} steps{far})", fontsize=8)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    if sc is not None:
        fig.colorbar(sc, ax=axes[0].tolist(), shrink=0.8, label="predicted danger D")
    p = out / "track-map.png"
    fig.savefig(p)
    plt.close(fig)
    return p, note


def fig_km(gname: str, c: dict[str, Any], variants: dict[str, VariantData], out: Path, *,
           arms: dict[str, tuple[list[float], list[bool]]] | None = None,
           event: str = "converged", file: str | None = None) -> Path | None:
    """Kaplan-Meier curves of P(not yet converged) per arm of a survival claim, one step curve
    each, censored runs as + marks on their curve. ``arms`` (times, event flags per variant)
    draws another event instead, named by ``event`` (e.g. "escaped": a paired claim's time to
    escape), into ``file``."""
    names = list(dict.fromkeys(n for p in c["pairs"] for n in p))
    vs = [variants[n] for n in names if variants[n].done]
    if arms is not None:
        vs = [variants[n] for n in names if arms.get(n) and arms[n][0]]
    if not vs:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
    horizon = max(v.budget for v in vs)
    for i, v in enumerate(vs):
        t, conv = v.conv() if arms is None else arms[v.name]
        x, s = ss.km_steps(t, conv, horizon)
        col = _COLOURS[i % len(_COLOURS)]
        # arms that never converge share the line at 1: each its own dash, the first widest,
        # so that none hides another
        ax.step(x, s, where="post", color=col, lw=1.6 + 1.2 * (len(vs) - 1 - i) / max(len(vs), 1),
                ls=("-", "--", ":", "-.")[i % 4], zorder=2 + i,
                label=f"{v.name} ({sum(conv)}/{len(conv)} {event})")
        cens = np.asarray([ti for ti, k in zip(t, conv, strict=True) if not k], np.float64)
        if cens.size:
            ax.plot(cens, ss.survival(t, conv, cens), ls="none", marker="+", ms=10, mew=1.4,
                    color=col)
    ax.set_xlim(0, horizon * 1.02)
    ax.set_ylim(-0.02, 1.05)
    ax.set_xlabel("training episodes")
    ax.set_ylabel(f"P(not yet {event})")
    ax.set_title(f"{gname}, claim {c['id']}: Kaplan-Meier, censored at H = {horizon} (+)",
                 fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    return _save(fig, out / (file or f"{gname}-km-claim{c['id']}.png"))


# -- what explains a run ----------------------------------------------------------------------
def _eval_points(r: Run) -> tuple[np.ndarray, np.ndarray]:
    pts = [(float(e["episode"]), float(e["eval_return"])) for e in r.evals
           if e.get("eval_return") is not None and e.get("episode") is not None
           and not e.get("sim_failure")]
    a = np.asarray(pts, np.float64).reshape(-1, 2)
    return a[:, 0], a[:, 1]


def fig_eval_returns(gname: str, variants: dict[str, VariantData], out: Path) -> Path | None:
    """Every evaluation's return against the training episode it followed, one panel per
    variant, one line per seed (not the running max: a policy that got worse shows), R* dashed,
    a dotted line where a run froze (:func:`sorl.diagnostics.frozen_since`)."""
    vs = [v for v in variants.values() if any(_eval_points(r)[0].size for r in v.runs)]
    if not vs:
        return None
    plt = _plt()
    ncol = min(3, len(vs))
    nrow = math.ceil(len(vs) / ncol)
    share = len({v.reward for v in vs}) == 1
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 3.6 * nrow), dpi=110,
                             squeeze=False, sharey=share)
    for ax in axes.flat[len(vs):]:
        ax.set_visible(False)
    for ax, v in zip(axes.flat, vs, strict=False):
        for i, r in enumerate(v.runs):
            x, y = _eval_points(r)
            if not x.size:
                continue
            c = _seed_colour(i, len(v.runs))
            f = r.m.get("frozen_episode")
            lab = f"seed {r.seed}" + (f", frozen from {f}" if f is not None else "")
            ax.plot(x, y, color=c, lw=1.0, marker=".", ms=3, label=lab)
            if f is not None:
                ax.axvline(float(f), color=c, ls=":", lw=1.0)
        ax.axhline(v.target, color="k", ls="--", lw=0.8, label=f"R* = {v.target:.6g}")
        ax.set_title(f"{gname}: {v.name}", fontsize=9)
        ax.set_xlabel("training episode")
        ax.set_ylabel("evaluation return")
        ax.grid(alpha=0.3)
        _seed_legend(ax, len(v.runs))
    fig.suptitle("Return of every evaluation (noise-free, gate-free), per seed; dotted: frozen "
                 "from there (the same trajectory at every later evaluation)", fontsize=9)
    return _save(fig, out / f"{gname}-eval-returns.png")


#: Episodes in the rolling means of :func:`fig_episodes`.
ROLL = 20


def _rolling(x: np.ndarray, k: int = ROLL) -> np.ndarray:
    """The mean of the last ``k`` values at each point (of all so far in the first ``k``)."""
    c = np.cumsum(np.concatenate([[0.0], np.asarray(x, np.float64)]))
    n = np.arange(1, len(x) + 1)
    lo = np.maximum(n - k, 0)
    return (c[n] - c[lo]) / (n - lo)


def fig_episodes(gname: str, variants: dict[str, VariantData], out: Path) -> Path | None:
    """Per training episode: the crash rate (terminated early, not by the time limit), and for
    survival variants the gate's firings and mean D, each a rolling mean over ``ROLL``
    episodes, one column per variant and one line per seed: when a run stopped crashing, when
    its gate took over, what D said meanwhile."""
    vs = [v for v in variants.values() if any(r.episodes for r in v.runs)]
    if not vs:
        return None
    so = any(v.algo.startswith("so-") for v in vs)
    rows = [("crash rate", lambda e: float(bool(e.get("terminated")))),
            *([("gate firings", lambda e: float(e.get("gate_activations") or 0.0)),
               ("mean D", lambda e: float(e.get("mean_danger", math.nan)))] if so else [])]
    plt = _plt()
    # not sharex: a baseline's column has one panel, which must keep its episode axis
    fig, axes = plt.subplots(len(rows), len(vs), figsize=(4.6 * len(vs), 2.5 * len(rows)),
                             dpi=110, squeeze=False)
    last = max(len(r.episodes) for v in vs for r in v.runs)
    for j, v in enumerate(vs):
        for i, (what, get) in enumerate(rows):
            ax = axes[i][j]
            if i > 0 and not v.algo.startswith("so-"):
                ax.set_visible(False)
                continue
            for k, r in enumerate(v.runs):
                if not r.episodes:
                    continue
                y = np.asarray([get(e) for e in r.episodes])
                if np.all(np.isnan(y)):
                    continue
                ax.plot(np.arange(len(y)), _rolling(np.nan_to_num(y)), lw=0.9,
                        color=_seed_colour(k, len(v.runs)), label=f"seed {r.seed}")
            ax.set_title(f"{gname}: {v.name}, {what}", fontsize=9)
            ax.set_xlim(0, last)
            ax.set_ylabel(what + (" per episode" if what == "gate firings" else ""))
            if what != "gate firings":
                ax.set_ylim(-0.03, 1.03)
            ax.grid(alpha=0.3)
            if i == len(rows) - 1 or not v.algo.startswith("so-"):
                ax.set_xlabel("training episode")
        _seed_legend(axes[0][j], len(v.runs))
    fig.suptitle(f"Per training episode, rolling means over {ROLL} episodes, per seed", fontsize=9)
    return _save(fig, out / f"{gname}-episodes.png")
