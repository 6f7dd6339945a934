"""``sorl report RESULTS_DIR``: the report (``report.md``) and its figures from a results dir.

Everything shown is computed from the run directories with :mod:`sorl.experiments.metrics` and
:mod:`sorl.experiments.stats`; the manifest says which runs belong to which grid and variant.
Only complete runs (``summary.json``) enter the statistics; failed and unfinished runs are
listed as such.
"""

from __future__ import annotations

import datetime as dt
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sorl.experiments import metrics, stats
from sorl.experiments import survival_stats as ss
from sorl.experiments.runner import ResultsError, git_commit, machine, read_manifest
from sorl.runlog import read_jsonl


@dataclass
class Run:
    """One run directory as the report sees it."""

    run_id: str
    dir: Path
    state: str  # done | failed | incomplete | missing
    episodes: list[dict[str, Any]] = field(default_factory=list)
    evals: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)
    speed: dict[str, Any] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)
    m: dict[str, Any] = field(default_factory=dict)


def _json(p: Path) -> dict[str, Any]:
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def load_run(results: Path, run_id: str, target: float, budget: int) -> Run:
    d = results / "runs" / run_id
    status = _json(d / "status.json")
    if (d / "summary.json").exists():
        state = "done"
    elif status.get("state") == "failed":
        state = "failed"
    elif d.exists():
        state = "incomplete"
    else:
        state = "missing"
    r = Run(run_id, d, state, read_jsonl(d / "episodes.jsonl"), read_jsonl(d / "evals.jsonl"),
            _json(d / "summary.json"), _json(d / "speed.json"), list(status.get("errors", [])))
    r.m = metrics.run_metrics(r.episodes, r.evals, target, budget)
    return r


@dataclass
class VariantData:
    name: str
    algo: str
    reward: str | None
    label: str | None
    target: float
    budget: int
    runs: list[Run]

    @property
    def done(self) -> list[Run]:
        return [r for r in self.runs if r.state == "done"]

    def conv(self) -> tuple[list[float], list[bool]]:
        return ([float(r.m["convergence_episode"]) for r in self.done],
                [bool(r.m["converged"]) for r in self.done])

    def final(self) -> list[float]:
        return [r.m["final_return"] for r in self.done if math.isfinite(r.m["final_return"])]


def load_results(results: Path) -> tuple[dict[str, Any], dict[str, dict[str, VariantData]]]:
    """The manifest and, per grid and variant, its runs with their metrics."""
    m = read_manifest(results)
    if m is None:
        raise ResultsError(f"{results} has no manifest.json: not a results directory written "
                           "by sorl reproduce; check the path")
    grids: dict[str, dict[str, VariantData]] = {}
    cache: dict[str, Run] = {}
    for gname, g in m["grids"].items():
        grids[gname] = {}
        for vname, v in g["variants"].items():
            runs = []
            for rid in v["runs"]:
                if rid not in cache:
                    cache[rid] = load_run(results, rid, float(v["target"]), int(g["episodes"]))
                runs.append(cache[rid])
            grids[gname][vname] = VariantData(vname, v["algo"], v.get("reward"), v.get("label"),
                                              float(v["target"]), int(g["episodes"]), runs)
    return m, grids


# -- figures -----------------------------------------------------------------------------------
def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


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
    fig.tight_layout()
    p = out / f"{gname}-curves.png"
    fig.savefig(p)
    plt.close(fig)
    return p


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
    fig.tight_layout()
    p = out / f"{gname}-convergence.png"
    fig.savefig(p)
    plt.close(fig)
    return p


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
        ax.set_title(f"{run.run_id}\ntraining episode {ep} ({len(t['x'])} steps{far})",
                     fontsize=8)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    if sc is not None:
        fig.colorbar(sc, ax=axes[0].tolist(), shrink=0.8, label="predicted danger D")
    p = out / "track-map.png"
    fig.savefig(p)
    plt.close(fig)
    return p, note


# -- tables ------------------------------------------------------------------------------------
def _f(x: float, digits: int = 2) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _g(x: float) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.3g}"


def _mean(xs: list[float]) -> float:
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return float(np.mean(xs)) if xs else float("nan")


def variant_table(variants: dict[str, VariantData], reps: int) -> list[str]:
    rows = ["| variant | runs (done/planned) | converged | episodes to convergence, IQM [95% CI] "
            "| final return, IQM [95% CI] | training survival | crashes / 1000 ep "
            "| gate activations / ep |",
            "|---|---|---|---|---|---|---|---|"]
    for v in variants.values():
        done = v.done
        bad = sum(r.state == "failed" for r in v.runs)
        runs = f"{len(done)}/{len(v.runs)}" + (f" ({bad} failed)" if bad else "")
        if done:
            x, c = v.conv()
            ci = stats.iqm(x, reps=reps)
            lb = "≥ " if stats.iqm_is_lower_bound(x, [not k for k in c]) else ""
            conv = ci.fmt(0, lb) + ("" if all(c) else f" ({len(c) - sum(c)} censored at "
                                                      f"{v.budget})")
            fin = v.final()
            fr = stats.iqm(fin, reps=reps).fmt(0) if fin else "—"
            surv = _f(_mean([r.m["survival_rate"] for r in done]))
            crash = _f(_mean([r.m["crashes_per_1000"] for r in done]), 0)
            gate = (_f(_mean([r.m["gate_activations_per_episode"] for r in done]), 1)
                    if v.algo.startswith("so-") else "—")
            nconv = f"{sum(c)}/{len(c)}"
        else:
            conv = fr = surv = crash = gate = nconv = "—"
        rows.append(f"| {v.name} | {runs} | {nconv} | {conv} | {fr} | {surv} | {crash} | {gate} |")
    return rows


def claim_verdicts(claims: list[dict[str, Any]], variants: dict[str, VariantData],
                   reps: int) -> list[tuple[dict[str, Any], stats.Verdict, list[str]]]:
    """Each claim of a grid with its verdict and the probability-of-improvement lines."""
    out = []
    for c in claims:
        details: list[str] = []
        if any(not variants[n].done for n in _claim_variants(c)):
            out.append((c, stats.Verdict(stats.INCONCLUSIVE, "a variant it needs has no "
                                         "complete run"), details))
            continue
        if c["kind"] == "faster":
            parts = []
            for a, b in c["pairs"]:
                va, vb = variants[a], variants[b]
                (xa, ca), (xb, cb) = va.conv(), vb.conv()
                verdict, _pi = stats.faster_verdict(xa, ca, xb, cb, names=(a, b), reps=reps)
                parts.append(verdict)
                details.append(f"{a} vs {b}, episodes to convergence: {verdict.line()}")
                fa, fb = va.final(), vb.final()
                if fa and fb:
                    pf = stats.probability_of_improvement(fa, fb, reps=reps)
                    details.append(f"{a} vs {b}, final return: P({a} > {b}) = {pf.fmt(2)}")
            v = parts[0] if len(parts) == 1 else stats.all_of(parts, "every reward")
        elif c["kind"] == "survival":
            v = survival_verdict(survival_comparisons(c, variants))
        else:
            shapes = {n: variants[n].conv() for n in c["variants"]}
            b = variants[c["baseline"]]
            v = stats.insensitive_verdict(shapes, (b.name, *b.conv()), reps=reps)
        out.append((c, v, details))
    return out


# -- survival claims -------------------------------------------------------------------------
def survival_comparisons(c: dict[str, Any], variants: dict[str, VariantData]
                         ) -> list[ss.Comparison]:
    """The comparisons of a ``survival`` claim on episodes to convergence censored at the
    budget H, by the rule of the grid file (alpha, correction)."""
    pairs = [tuple(p) for p in c["pairs"]]
    names = list(dict.fromkeys(n for p in pairs for n in p))
    horizon = max(variants[n].budget for n in names)
    arms = {n: variants[n].conv() for n in names}
    return ss.compare(arms, pairs, horizon, alpha=float(c.get("alpha", 0.05)),  # type: ignore[arg-type]
                      correction=str(c.get("correction", "holm")))


def survival_verdict(cs: list[ss.Comparison]) -> stats.Verdict:
    """Supported if every comparison is, not supported if none is, else which ones are."""
    parts = "; ".join(f"{x.arm} vs {x.baseline}: {x.verdict} (log-rank p {_p(x.p_logrank)}, "
                      f"adjusted {_p(x.p_holm)})" for x in cs)
    yes = [f"{x.arm} vs {x.baseline}" for x in cs if x.verdict == ss.SUPPORTED]
    if len(yes) == len(cs):
        return stats.Verdict(stats.SUPPORTED, parts)
    if not yes:
        return stats.Verdict(stats.NOT_SUPPORTED, parts)
    return stats.Verdict(f"supported for {', '.join(yes)} only", parts)


def _p(p: float) -> str:
    return "—" if p is None or not math.isfinite(p) else f"{p:.3g}"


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
        ax.step(x, s, where="post", color=col, lw=1.6,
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
    fig.tight_layout()
    p = out / f"{gname}-km-claim{c['id']}.png"
    fig.savefig(p)
    plt.close(fig)
    return p


def survival_lines(gname: str, c: dict[str, Any], variants: dict[str, VariantData],
                   figs: Path, reps: int) -> list[str]:
    """The Kaplan-Meier figure and the table of a survival claim."""
    if any(not variants[n].done for n in _claim_variants(c)):
        return [f"Claim {c['id']}: no survival analysis yet (a variant has no complete run).", ""]
    cs = survival_comparisons(c, variants)
    horizon = max(variants[n].budget for p in c["pairs"] for n in p)
    corr = str(c.get("correction", "holm"))
    lines = [f"Claim {c['id']} ({c['text']}): episodes to convergence censored at H = "
             f"{horizon}; rule fixed in the grid file: supported when the one-sided log-rank p"
             + (" (Holm-adjusted over the comparisons)" if corr == "holm" else "")
             + f" < {c.get('alpha', 0.05)}.", "",
             "| comparison | n | converged by H | median episodes | RMST at H | "
             "RMST difference [95% CI] | log-rank Z | log-rank p (one-sided) | Fisher p "
             f"(one-sided) | {'Holm-adjusted p' if corr == 'holm' else 'p used'} | "
             "P(converges faster), description | verdict |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]

    def med(x: float | None) -> str:
        return "not reached" if x is None else f"{x:.0f}"

    for x in cs:
        (xa, ca), (xb, cb) = variants[x.arm].conv(), variants[x.baseline].conv()
        if any(ca) or any(cb):
            pi = stats.probability_of_improvement(xa, xb, lower_is_better=True,
                                                  reps=reps).fmt(2)
        else:
            pi = "—"
        lines.append(
            f"| {x.arm} vs {x.baseline} | {x.n[0]} / {x.n[1]} | {x.converged[0]} / "
            f"{x.converged[1]} | {med(x.median[0])} / {med(x.median[1])} | {x.rmst[0]:.0f} / "
            f"{x.rmst[1]:.0f} | {x.rmst_diff.fmt(0)} | {_f(x.z, 2)} | {_p(x.p_logrank)} | "
            f"{_p(x.p_fisher)} | {_p(x.p_holm)} | {pi} | **{x.verdict}** |")
    lines.append("")
    p = fig_km(gname, c, variants, figs)
    if p is not None:
        lines += [f"![{p.stem}](figures/{p.name})", ""]
    return lines


def _claim_variants(c: dict[str, Any]) -> list[str]:
    return [x for p in c.get("pairs", []) for x in p] + list(c.get("variants", [])) + (
        [c["baseline"]] if c.get("baseline") else [])


def run_bound_s(r: Run, rate: float, concurrent: int) -> float:
    """The run's lower bound: updates × FLOPs per update ÷ (matmul rate × the machine share it
    had). The run's own ``speed.json`` gives the rate and share when it has them (runs since
    they were recorded); otherwise ``rate`` and ``concurrent`` runs sharing the machine."""
    from sorl.experiments.speed import lower_bound_s

    sp = r.speed
    rate = float(sp.get("matmul_flops") or rate)
    k = int(sp.get("concurrent_runs") or concurrent)
    cores, total = sp.get("cores"), sp.get("machine_cores")
    share = 1.0 / max(k, 1)
    if cores and total:
        share = min(share, cores / total)
    return lower_bound_s(int(r.summary.get("updates", 0)),
                         float(sp.get("flops_per_update") or "nan"), rate * share)


def speed_rows(
    variants: dict[str, VariantData], rate: float, concurrent: int
) -> tuple[list[str], list[float]]:
    """The speed table's lines, and each variant's wall / bound."""
    ratios: list[float] = []
    rows = ["| variant | complete runs | updates (sum) | wall s (sum) | MFLOP / update "
            "| lower bound s (sum) | wall / bound |", "|---|---|---|---|---|---|---|"]
    for v in variants.values():
        done = v.done
        if not done:
            continue
        ups = sum(int(r.summary.get("updates", 0)) for r in done)
        wall = sum(float(r.summary.get("wall_s", 0.0)) for r in done)
        fl = [float(r.speed["flops_per_update"]) for r in done
              if r.speed.get("flops_per_update")]
        flops = float(np.mean(fl)) if fl else float("nan")
        bound = sum(run_bound_s(r, rate, concurrent) for r in done)
        ratio = wall / bound if bound > 0 else float("nan")
        ratios.append(ratio)
        rows.append(f"| {v.name} | {len(done)} | {ups} | {wall:.0f} | {_f(flops / 1e6, 3)} "
                    f"| {_g(bound)} | {_g(ratio)} |")
    return rows, ratios


# -- the report --------------------------------------------------------------------------------
def write_report(results: Path, reps: int | None = None) -> Path:
    """Write ``RESULTS/report.md`` and ``RESULTS/figures/*.png``; returns the report's path."""
    m, grids = load_results(results)
    reps = reps or (2000 if m.get("preset") == "quick" else stats.REPS)
    figs = results / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    invs = m.get("invocations", [])
    lines = [f"# sorl reproduce — {', '.join(grids)} (preset {m.get('preset')})", ""]
    mach = invs[-1]["machine"] if invs else machine()
    total = sum(float(i.get("wall_s") or 0.0) for i in invs)
    lines += [
        "## Provenance", "",
        f"- machine: {mach.get('nproc')} cores, {mach.get('cpu')} (host {mach.get('host')}, "
        f"Python {mach.get('python')})",
        f"- wall time: {total:.0f} s over {len(invs)} invocation(s)",
        f"- report written {dt.datetime.now(dt.UTC).isoformat(timespec='seconds')} at commit "
        f"`{git_commit()}`",
        "",
        "| command | started (UTC) | commit | backend | workers | wall s | finished | runs done "
        "/ skipped / failed |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for i in invs:
        failed = i.get("runs_failed") or []
        lines.append(f"| `{i.get('command')}` | {i.get('started')} | `{i.get('commit')}` | "
                     f"{i.get('backend')} | {i.get('workers')} | {_f(i.get('wall_s'), 0)} | "
                     f"{'yes' if i.get('finished') else 'no (interrupted)'} | "
                     f"{i.get('runs_done', 0)} / {i.get('runs_skipped', 0)} / {len(failed)} |")
    lines.append("")
    # claims first: what users come for
    verdicts: list[tuple[str, dict[str, Any], stats.Verdict, list[str]]] = []
    for gname, vs in grids.items():
        for c, v, det in claim_verdicts(m["grids"][gname].get("claims", []), vs, reps):
            verdicts.append((gname, c, v, det))
    lines += ["## Claims", "",
              "Verdicts by the rules in `docs/metrics.md`: 95% bootstrap intervals; survival "
              "claims: the one-sided log-rank test at the grid file's alpha and correction.",
              ""]
    if not verdicts:
        lines.append("No claim is attached to these grids.")
    for gname, c, v, _det in sorted(verdicts, key=lambda t: t[1]["id"]):
        lines.append(f"- **Claim {c['id']}** ({c['text']}; {gname}): **{v.verdict}** — "
                     f"{v.reason}")
    lines.append("")
    for gname, vs in grids.items():
        g = m["grids"][gname]
        lines += [f"## {g.get('title', gname)}", "",
                  f"Grid file `{g['file']}` (sha256 {g['file_sha256'][:12]}, plan "
                  f"{g['plan_hash']}); env {g['env']}, max_episode_steps "
                  f"{g.get('max_episode_steps')}, budget {g['episodes']} episodes per run. "
                  "R* per variant: " + ", ".join(f"{v.name} {v.target:.6g}"
                                                 for v in vs.values()) + ".", ""]
        lines += variant_table(vs, reps)
        lines.append("")
        det = list(dict.fromkeys(d for gn, _c, _v, ds in verdicts if gn == gname for d in ds))
        if det:
            lines += [f"- {d}" for d in det] + [""]
        for c in g.get("claims", []):
            if c["kind"] == "survival":
                lines += survival_lines(gname, c, vs, figs, reps)
        for fig in (fig_curves(gname, vs, figs), fig_convergence(gname, vs, figs)):
            if fig is not None:
                lines += [f"![{fig.stem}](figures/{fig.name})", ""]
    track = None
    for g in m["grids"].values():
        for rid in next(iter(g["variants"].values()))["runs"]:
            cfg = results / "runs" / rid / "config.toml"
            if cfg.exists():
                from sorl.config import load_toml

                track = load_toml(cfg).get("env_kwargs", {}).get("track")
                break
        if track:
            break
    p, note = fig_track_map(grids, track, figs)
    lines += ["## Track map", ""]
    if p is not None:
        lines += ["Driven line of the SO-DDPG run whose gate fired most, on the track outline "
                  "(TORCS's track data), "
                  "coloured by the predicted danger D, red crosses where the gate fired; the "
                  "circle is where the episode ended. Left: earliest traced training episode; "
                  "right: latest.", "", f"![track map](figures/{p.name})", ""]
    if note:
        lines += [note, ""]
    # The best rate any invocation measured: a rate measured on a busy machine is too low and
    # would flatter every ratio below.
    rates = [float(i["matmul_flops"]) for i in invs if i.get("matmul_flops")]
    rate = max(rates) if rates else float("nan")
    concurrent = int(invs[-1].get("workers") or 1) if invs else 1
    lines += ["## Speed", "",
              "Lower bound of a run = its updates × FLOPs per update (XLA cost analysis) ÷ (the "
              "float32 1024×1024 matmul rate × the share of the machine the run had: 1 / the "
              "runs training at once, or its pinned cores / all cores). Rates measured at the "
              f"start of each invocation: {', '.join(_f(x / 1e9, 1) for x in rates) or 'none'} "
              "GFLOP/s; runs that did not record theirs use the highest. The bound ignores "
              "acting, the simulator and evaluations, and the update's own batch-32 products "
              "run well below the 1024×1024 rate (`benchmarks/train_throughput.py` prints "
              "both), so wall / bound cannot come near 1.",
              ""]
    seen: set[str] = set()
    for gname, vs in grids.items():
        uniq = {k: v for k, v in vs.items() if k not in seen}
        seen |= set(vs)
        rows, ratios = speed_rows(uniq, rate, concurrent)
        if ratios:
            lines += [f"{gname}:", "", *rows, ""]
            if any(x < 1.0 for x in ratios):
                lines += ["**A wall / bound below 1 is impossible**: the matmul rate was "
                          "measured while the machine was busy (too low). Treat these ratios "
                          "as unknown.", ""]
    bad = {r.run_id: r for vs in grids.values() for v in vs.values() for r in v.runs
           if r.state != "done"}
    lines += ["## Runs not in the statistics", ""]
    if not bad:
        lines.append("None: every planned run is complete.")
    for r in bad.values():
        why = f": {r.errors[-1]}" if r.errors else ""
        lines.append(f"- `{r.run_id}`: {r.state}{why}")
    lines.append("")
    out = results / "report.md"
    out.write_text("\n".join(lines))
    return out
