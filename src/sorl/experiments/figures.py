"""The report's figures (PNG): learning curves, episodes to convergence, the track map of the
survival run whose gate fired most, and Kaplan-Meier curves of survival claims."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from sorl.experiments import metrics
from sorl.experiments import survival_stats as ss
from sorl.experiments.loading import Run, VariantData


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


def fig_km(gname: str, c: dict[str, Any], variants: dict[str, VariantData], out: Path
           ) -> Path | None:
    """Kaplan-Meier curves of P(not yet converged) per arm of a survival claim, one step curve
    each, censored runs as + marks on their curve."""
    names = list(dict.fromkeys(n for p in c["pairs"] for n in p))
    vs = [variants[n] for n in names if variants[n].done]
    if not vs:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
    horizon = max(v.budget for v in vs)
    for i, v in enumerate(vs):
        t, conv = v.conv()
        x, s = ss.km_steps(t, conv, horizon)
        col = _COLOURS[i % len(_COLOURS)]
        # arms that never converge share the line at 1: each its own dash, the first widest,
        # so that none hides another
        ax.step(x, s, where="post", color=col, lw=1.6 + 1.2 * (len(vs) - 1 - i) / max(len(vs), 1),
                ls=("-", "--", ":", "-.")[i % 4], zorder=2 + i,
                label=f"{v.name} ({sum(conv)}/{len(conv)} converged)")
        cens = np.asarray([ti for ti, k in zip(t, conv, strict=True) if not k], np.float64)
        if cens.size:
            ax.plot(cens, ss.survival(t, conv, cens), ls="none", marker="+", ms=10, mew=1.4,
                    color=col)
    ax.set_xlim(0, horizon * 1.02)
    ax.set_ylim(-0.02, 1.05)
    ax.set_xlabel("training episodes")
    ax.set_ylabel("P(not yet converged)")
    ax.set_title(f"{gname}, claim {c['id']}: Kaplan-Meier, censored at H = {horizon} (+)",
                 fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    return _save(fig, out / f"{gname}-km-claim{c['id']}.png")
