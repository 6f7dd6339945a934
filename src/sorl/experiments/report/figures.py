"""The report's figures (PNG): learning curves, episodes to convergence, the track map of the
survival run whose gate fired most, Kaplan-Meier curves of survival claims, and what explains
a run: every evaluation's return, crashes, gate firings and D per episode, where training
episodes end on the track, and the speed of
each arm's best evaluation along the track with its corners shaded."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from sorl.experiments.analysis import metrics
from sorl.experiments.analysis import survival_stats as ss
from sorl.experiments.analysis.loading import Run, VariantData


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, p: Path) -> Path:
    """Lay out ``fig``, write it to ``p`` and free it."""
    fig.tight_layout()
    fig.savefig(p)
    _plt().close(fig)
    return p


_COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#17becf"]
#: Past this many seeds in one panel the per-seed figures take a colour each from tab20 and put
#: their legend beside the axes: 7 repeating colours and a legend over the lines say nothing.
_MANY_SEEDS = len(_COLOURS)


def _seed_colour(k: int, n: int) -> str:
    """The colour of the ``k``-th of ``n`` seeds in a per-seed panel (distinct up to 20)."""
    if n <= _MANY_SEEDS:
        return _COLOURS[k % len(_COLOURS)]
    from matplotlib import colormaps
    from matplotlib.colors import to_hex

    return to_hex(colormaps["tab20"](k % 20))


def _seed_legend(ax: Any, n: int) -> None:
    """A per-seed panel's legend: inside the axes for a few seeds, beside them for many."""
    if n <= _MANY_SEEDS:
        ax.legend(fontsize=7, loc="best")
    else:
        ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
                  ncol=1 if n <= 18 else 2)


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
        d = np.where(np.isfinite(t["danger"]), t["danger"], np.nan)
        sc = ax.scatter(t["x"], t["y"], c=d, cmap="viridis", vmin=0.0, vmax=1.0, s=4,
                        zorder=3)
        fired = t["fired"] > 0.5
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
#: A car this close before the start line (m of distFromStart) has not crossed it yet: TORCS
#: starts the car before the line, so a run's first samples read nearly the track's length.
BEFORE_LINE_M = 300.0

#: Corners the figures shade: curves of at most this radius (m).
CORNER_RADIUS_M = 150.0


def track_geometry(track: str | None) -> tuple[float | None, list[tuple[float, float, float, str]],
                                              str]:
    """The track's length (m) and its corners (:func:`sorl.envs.torcs.tracks.corners`, radius
    at most :data:`CORNER_RADIUS_M`), or (None, [], why) where TORCS's track data is absent."""
    if not track:
        return None, [], "no track named in the grid"
    try:
        from sorl.envs.torcs.tracks import corners, resolve_track

        info = resolve_track(track)
        return info.length, corners(info, CORNER_RADIUS_M), ""
    except Exception as e:  # no TORCS data here: the figures go without the corners
        return None, [], f"track data unavailable ({e}): corners not shaded"


def unwrap_start(dist: np.ndarray, length: float | None,
                 raced: np.ndarray | None = None) -> np.ndarray:
    """``distFromStart`` samples of one episode on one axis: those before the car first crosses
    the start line (within :data:`BEFORE_LINE_M` of the track's end) become ``dist - length``,
    negative m before the line. Later laps keep TORCS's coordinate. Without ``length`` (no
    track data) it is read off the first crossing (with ``raced``, distRaced, for the step
    across it); with neither, ``dist`` is returned as it is."""
    d = np.asarray(dist, np.float64).copy()
    ok = np.flatnonzero(np.isfinite(d))
    if ok.size < 1:
        return d
    if length is None:
        drop = np.flatnonzero(np.diff(d[ok]) < -0.5 * max(float(np.nanmax(d)), 1.0))
        if not drop.size:
            return d
        i, j = ok[drop[0]], ok[drop[0] + 1]
        step = float(raced[j] - raced[i]) if raced is not None and len(raced) == len(d) else 0.0
        length = float(d[i] + step - d[j])
    first = ok[0]
    if d[first] <= length - BEFORE_LINE_M:
        return d
    k = first
    while k < len(d) and not (np.isfinite(d[k]) and d[k] <= length - BEFORE_LINE_M):
        k += 1
    d[first:k] -= length
    return d


def _lap_breaks(x: np.ndarray, *ys: np.ndarray) -> tuple[np.ndarray, ...]:
    """``x`` and ``ys`` with a NaN after each wrap of ``x`` back to the start line (a new lap),
    so that a line plot does not draw the jump across the track."""
    cut = np.flatnonzero(np.diff(x) < -BEFORE_LINE_M) + 1
    return tuple(np.insert(np.asarray(a, np.float64), cut, np.nan) for a in (x, *ys))


def _shade_corners(ax: Any, corners: list[tuple[float, float, float, str]],
                   length: float | None, lo: float, hi: float) -> None:
    """Shade the ``corners`` that fall in [lo, hi] m, labelled L/R and radius; a corner near
    the track's end is shaded before the line too (at negative m)."""
    ax.set_xlim(lo, hi)
    for s0, s1, radius, side in corners:
        shifts = [0.0] + ([-length] if length is not None else [])
        for sh in shifts:
            a, b = s0 + sh, s1 + sh
            if b < lo or a > hi:
                continue
            ax.axvspan(a, b, color="0.85", zorder=0, lw=0)
            ax.text((max(a, lo) + min(b, hi)) / 2, 0.98, f"{side[0].upper()}{radius:.0f}",
                    transform=ax.get_xaxis_transform(), ha="center", va="top", fontsize=7,
                    color="0.35")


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


def fig_end_distance(gname: str, variants: dict[str, VariantData], track: str | None,
                     out: Path) -> Path | None:
    """Where training episodes end along the track (``end_from_start``, m; before the start
    line negative), one step histogram per variant as a fraction of its episodes, the track's
    corners shaded. None when no run logged the field (runs before it was logged)."""
    got = [(v, [[e for e in r.episodes if e.get("end_from_start") is not None]
                 for r in v.runs]) for v in variants.values()]
    got = [(v, [eps for eps in runs if eps]) for v, runs in got]
    got = [(v, runs) for v, runs in got if runs]
    if not got:
        return None
    length, corners, _note = track_geometry(track)
    data: list[tuple[VariantData, np.ndarray, int]] = []
    for v, runs in got:
        ends = []
        for eps in runs:
            for e in eps:
                d = float(e["end_from_start"])
                raced = e.get("end_distance")
                if (length is not None and raced is not None and float(raced) < BEFORE_LINE_M
                        and d > length - BEFORE_LINE_M):
                    d -= length  # ended before the car crossed the start line
                ends.append(d)
        data.append((v, np.asarray(ends, np.float64), len(runs)))
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9.0, 4.0), dpi=110)
    allv = np.concatenate([d for _v, d, _n in data])
    allv = allv[np.isfinite(allv)]
    lo, hi = (float(allv.min()), float(allv.max())) if allv.size else (0.0, 1.0)
    bins = np.arange(math.floor(lo / 20.0) * 20.0, hi + 20.0 + 1e-9, 20.0)
    for i, (v, d, n) in enumerate(data):
        d = d[np.isfinite(d)]
        ax.hist(d, bins=bins, weights=np.full(d.size, 1.0 / max(d.size, 1)), histtype="step",
                lw=1.5, color=_COLOURS[i % len(_COLOURS)],
                label=f"{v.name} ({d.size} episodes, {n} runs)")
    _shade_corners(ax, corners, length, bins[0] - 10.0, bins[-1] + 10.0)
    ax.set_xlabel("distance from the start line where the episode ended (m; < 0: before it)")
    ax.set_ylabel("fraction of the variant's episodes")
    ax.set_title(f"{gname}: where training episodes end (20 m bins)"
                 + (f"; shaded: corners of radius ≤ {CORNER_RADIUS_M:.0f} m" if corners else ""),
                 fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    return _save(fig, out / f"{gname}-end-distance.png")


def best_eval_trace(v: VariantData) -> tuple[Run, dict[str, np.ndarray]] | None:
    """The trace of the variant's best evaluation (``traces/eval-best.npz``) of the run whose
    best evaluation return is largest among the runs that have one, with ``dist`` and
    ``speed``; None when none has (runs before the trace was logged, or not TORCS)."""
    def best(r: Run) -> float:
        b = float(r.m.get("best_eval_return", math.nan))
        return b if math.isfinite(b) else -math.inf

    for r in sorted(v.runs, key=best, reverse=True):
        p = r.dir / "traces" / "eval-best.npz"
        if not p.exists():
            continue
        try:
            with np.load(p) as z:
                t = {k: z[k] for k in z.files}
        except (OSError, ValueError):
            continue
        if "dist" in t and "speed" in t and np.isfinite(t["dist"]).any():
            return r, t
    return None


def fig_speed_distance(gname: str, variants: dict[str, VariantData], track: str | None,
                       out: Path) -> tuple[Path | None, str]:
    """Speed (km/h) against distance from the start line (m, before the line negative) over the
    best evaluation of each variant (:func:`best_eval_trace`), the end of each marked with a
    cross, the track's corners shaded; with a note (why the shading is missing)."""
    picks = [(v, *bt) for v in variants.values() if (bt := best_eval_trace(v)) is not None]
    if not picks:
        return None, ""
    length, corners, note = track_geometry(track)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(10.0, 4.4), dpi=110)
    lo, hi = math.inf, -math.inf
    for i, (v, r, t) in enumerate(picks):
        x = unwrap_start(t["dist"], length, t.get("raced"))
        y = np.asarray(t["speed"], np.float64)
        n = min(len(x), len(y))
        x, y = x[:n], y[:n]
        ok = np.isfinite(x) & np.isfinite(y)
        if not ok.any():
            continue
        x, y = x[ok], y[ok]
        lo, hi = min(lo, float(x.min())), max(hi, float(x.max()))
        c = _COLOURS[i % len(_COLOURS)]
        bx, by = _lap_breaks(x, y)
        ret = r.m.get("best_eval_return", math.nan)
        ax.plot(bx, by, color=c, lw=1.3,
                label=f"{v.name}: seed {r.seed}, return {ret:.0f}, {n} steps")
        ax.plot(x[-1], y[-1], marker="x", color=c, ms=8, mew=1.5, zorder=4)
    if not math.isfinite(lo):
        plt.close(fig)
        return None, ""
    pad = max(10.0, 0.01 * (hi - lo))
    _shade_corners(ax, corners, length, lo - pad, hi + pad)
    ax.set_xlabel("distance from the start line (m, distFromStart; < 0: before it)")
    ax.set_ylabel("speed (km/h)")
    ax.set_title(f"{gname}: best evaluation of each variant; x: where it ended"
                 + (f"; shaded: corners of radius ≤ {CORNER_RADIUS_M:.0f} m (L/R, radius m)"
                    if corners else ""), fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    return _save(fig, out / f"{gname}-speed-distance.png"), note
