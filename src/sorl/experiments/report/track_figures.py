"""The report's figures along the track: distance from the start line (before it negative),
the track's corners shaded: where training episodes end, and the speed of each variant's best
evaluation. The helpers that put a run on that axis are shared with :mod:`.clips`."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from sorl.experiments.analysis.loading import Run, VariantData
from sorl.experiments.report.plotting import _COLOURS, _plt, _save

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
