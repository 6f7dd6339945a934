"""The report's tables (Markdown lines): per variant, per survival claim, per seed of a paired
grid, speed, and every run with what it is (``grid:variant``, seed)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from sorl.experiments.analysis import metrics, stats
from sorl.experiments.analysis.claims import (
    claim_variants,
    endpoint_name,
    p_value,
    run_event,
    runs_done,
    survival_comparisons,
)
from sorl.experiments.analysis.loading import Run, VariantData
from sorl.experiments.report.figures import fig_km


def fmt(x: float, digits: int = 2) -> str:
    """``x`` with ``digits`` decimals (— when it is missing or not finite)."""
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
            surv = fmt(_mean([r.m["survival_rate"] for r in done]))
            crash = fmt(_mean([r.m["crashes_per_1000"] for r in done]), 0)
            gate = (fmt(_mean([r.m["gate_activations_per_episode"] for r in done]), 1)
                    if v.algo.startswith("so-") else "—")
            nconv = f"{sum(c)}/{len(c)}"
        else:
            conv = fr = surv = crash = gate = nconv = "—"
        rows.append(f"| {v.name} | {runs} | {nconv} | {conv} | {fr} | {surv} | {crash} | {gate} |")
    return rows


def final_return_note(variants: dict[str, VariantData]) -> list[str]:
    """Which runs' final return was scored where the convergence rule stopped them, not at the
    budget: the two are not the same episode."""
    cells = []
    for v in variants.values():
        stopped = [r for r in v.done if r.summary.get("stop_reason") == "converged"]
        if stopped:
            eps = ", ".join(f"{r.seed} ({len(r.episodes)})" for r in stopped)
            cells.append(f"{v.name} {len(stopped)}/{len(v.done)}: seeds {eps}")
    if not cells:
        return []
    return ["Final return: runs stopped by the convergence rule are scored at their stop, the "
            "confirmed policy (seed (episodes)); the others at the budget, so the IQMs compare "
            "different episodes. Stopped by the rule: " + "; ".join(cells) + "."]


def secondary_table(variants: dict[str, VariantData]) -> list[str]:
    """Descriptive endpoints per variant, no verdict (docs/metrics.md): how many runs had an
    evaluation at R* (survival not required) and the median episodes to the first, the best
    evaluation return (median over runs, and the best run's), gated for SO variants, and how
    many runs froze into one repeated evaluation (:func:`sorl.diagnostics.frozen_since`)."""
    rows = ["| variant | reached R* in an evaluation | episodes to the first, median "
            "| best evaluation return, median [best run] | best gated evaluation return, median "
            "[best run] | frozen runs | collapsed runs |", "|---|---|---|---|---|---|---|"]

    def med_best(xs: list[float]) -> str:
        xs = [x for x in xs if math.isfinite(x)]
        return f"{np.median(xs):.0f} [{max(xs):.0f}]" if xs else "—"

    for v in variants.values():
        done = v.done
        if not done:
            rows.append(f"| {v.name} | — | — | — | — | — | — |")
            continue
        first = [r.m["first_target_episode"] for r in done
                 if r.m.get("first_target_episode") is not None]
        gated = (med_best([r.m.get("best_eval_return_gated", math.nan) for r in done])
                 if v.algo.startswith("so-") else "—")
        rows.append(f"| {v.name} | {len(first)}/{len(done)} | "
                    f"{f'{np.median(first):.0f}' if first else '—'} | "
                    f"{med_best([r.m.get('best_eval_return', math.nan) for r in done])} | "
                    f"{gated} | {sum(frozen(r) is not None for r in done)}/{len(done)} | "
                    f"{sum(r.m.get('collapsed_episode') is not None for r in done)}"
                    f"/{len(done)} |")
    return rows


def marks_table(variants: dict[str, VariantData]) -> list[str]:
    """Convergence with shorter max-allowed steps (the grid's ``target_at``), per variant and
    step k: how many complete runs converged by the budget (an evaluation alive at step k with
    a return over its first k steps >= R* at k, :func:`metrics.convergence_at`) and the median
    episodes to it. Nothing when no variant has ``target_at``."""
    steps = sorted({k for v in variants.values() for k in v.target_at})
    if not steps:
        return []
    rows = ["Secondary endpoints, described (no verdict): convergence with a max-allowed step "
            "of " + " and ".join(str(k) for k in steps) + " (an evaluation alive at that step "
            "whose return over it reaches R* there).", "",
            "| variant | " + " | ".join(f"converged at {k} steps (R* {_r(variants, k)}), "
                                       "median episodes" for k in steps) + " |",
            "|---|" + "---|" * len(steps)]
    for v in variants.values():
        cells = []
        for k in steps:
            if k not in v.target_at or not v.done:
                cells.append("—")
                continue
            cs = [metrics.convergence_at(r.evals, k, v.target_at[k], v.budget) for r in v.done]
            eps = [c.episode for c in cs if c.converged]
            cells.append(f"{len(eps)}/{len(cs)}, " + (f"{np.median(eps):.0f}" if eps else "—"))
        rows.append(f"| {v.name} | " + " | ".join(cells) + " |")
    return [*rows, ""]


def _r(variants: dict[str, VariantData], k: int) -> str:
    rs = sorted({v.target_at[k] for v in variants.values() if k in v.target_at})
    return " / ".join(f"{r:.10g}" for r in rs)


def survival_lines(gname: str, c: dict[str, Any], variants: dict[str, VariantData],
                   figs: Path, reps: int) -> list[str]:
    """The Kaplan-Meier figure and the table of a survival claim."""
    if any(not variants[n].done for n in claim_variants(c)):
        return [f"Claim {c['id']}: no survival analysis yet (a variant has no complete run).", ""]
    cs = survival_comparisons(c, variants)
    horizon = max(variants[n].budget for p in c["pairs"] for n in p)
    corr = str(c.get("correction", "holm"))
    counts = runs_done(c, variants)
    interim = any(d < k for _n, d, k in counts)
    done = ", ".join(f"{n} {d}/{k}" for n, d, k in counts)
    lines = [f"**Interim look** (runs done: {done}): the table describes the runs so far; "
             "the verdict waits for every planned run.", ""] if interim else []
    lines += [f"Claim {c['id']} ({c['text']}): episodes to convergence censored at H = "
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
            f"{x.rmst[1]:.0f} | {x.rmst_diff.fmt(0)} | {fmt(x.z, 2)} | {p_value(x.p_logrank)} | "
            f"{p_value(x.p_fisher)} | {p_value(x.p_holm)} | {pi} | "
            f"{'— (interim)' if interim else f'**{x.verdict}**'} |")
    lines.append("")
    p = fig_km(gname, c, variants, figs)
    if p is not None:
        lines += [f"![{p.stem}](figures/{p.name})", ""]
    return lines


#: How the paired figures and table name each endpoint's event.
EVENT = {"escape": "escaped", "converged": "converged"}


def paired_figures(gname: str, c: dict[str, Any], variants: dict[str, VariantData],
                   figs: Path) -> list[str]:
    """A paired claim's Kaplan-Meier figure per endpoint: P(no event yet) per arm over the
    complete runs, the time to the event censored at H (:func:`sorl.experiments.analysis.claims.
    run_event`)."""
    names = claim_variants(c)
    if any(not variants[n].done for n in names):
        return []
    horizon = max(variants[n].budget for n in names)
    lines: list[str] = []
    for ep in c.get("endpoints", []):
        arms = {}
        for n in dict.fromkeys(names):
            ev = [run_event(r, ep, horizon, c.get("escape_m")) for r in variants[n].done]
            arms[n] = ([t for t, _e in ev], [e for _t, e in ev])
        p = fig_km(gname, c, variants, figs, arms=arms, event=EVENT[ep],
                   file=f"{gname}-km-claim{c['id']}-{ep}.png")
        if p is not None:
            lines += [f"Claim {c['id']}, Kaplan-Meier of the time to the endpoint "
                      f"{endpoint_name(c, ep, horizon)}, every complete run, censored at H (+).",
                      "", f"![{p.stem}](figures/{p.name})", ""]
    return lines


def paired_table(variants: dict[str, VariantData], claims: list[dict[str, Any]]) -> list[str]:
    """One row per seed of a grid with ``pairing = "seed"``: for each arm, the episode it
    escaped (the distance of the grid's first paired claim with an "escape" endpoint; the
    column is left out without one), converged (both by H), its best evaluation return and the
    episode from which it was frozen (— where not); a run not complete shows its state."""
    esc = next((float(c["escape_m"]) for c in claims
                if c.get("kind") == "paired" and c.get("escape_m") is not None), None)
    cols = (["escaped"] if esc is not None else []) + ["converged", "best eval return",
                                                        "frozen", "collapsed"]
    vs = list(variants.values())
    seeds = sorted({r.seed for v in vs for r in v.runs if r.seed is not None})
    horizon = max(v.budget for v in vs)
    head = " | ".join(f"{v.name}: {col}" for v in vs for col in cols)
    lines = [("Paired runs, one row per seed (the arms of a seed share their random streams): "
              + (f"escaped = the first evaluation that raced ≥ {esc:g} m, " if esc is not None
                 else "") + f"converged = episodes to convergence, both by H = {horizon} "
              "(— : not by H); best evaluation return (gate-free); frozen = the episode from "
              "which the evaluations repeat one trajectory after exploration ended; collapsed ="
              " from which they repeat one saturated trajectory, whatever the noise."), "",
             f"| seed | {head} |", "|---|" + "---|" * (len(vs) * len(cols))]

    def cells(r: Run | None) -> list[str]:
        if r is None or r.state != "done":
            return [r.state if r else "not planned"] + ["—"] * (len(cols) - 1)

        def when(ep: str) -> str:
            t, e = run_event(r, ep, horizon, esc)
            return f"{t:.0f}" if e else "—"

        f, c = frozen(r), r.m.get("collapsed_episode")
        return ([when("escape")] if esc is not None else []) + [
            when("converged"), _g(r.m.get("best_eval_return", math.nan)),
            "—" if f is None else str(f), "—" if c is None else str(c)]

    for s in seeds:
        row = [c for v in vs for c in cells(next((r for r in v.runs if r.seed == s), None))]
        lines.append(f"| {s} | " + " | ".join(row) + " |")
    return [*lines, ""]


def run_bound_s(r: Run, rate: float, concurrent: int) -> float:
    """The run's lower bound: updates × FLOPs per update ÷ (matmul rate × the machine share it
    had). The run's own ``speed.json`` gives the rate and share when it has them (runs since
    they were recorded); otherwise ``rate`` and ``concurrent`` runs sharing the machine."""
    from sorl.experiments.run.speed import lower_bound_s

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
        rows.append(f"| {v.name} | {len(done)} | {ups} | {wall:.0f} | {fmt(flops / 1e6, 3)} "
                    f"| {_g(bound)} | {_g(ratio)} |")
    return rows, ratios


def frozen(r: Run) -> int | None:
    """The training episode from which run ``r``'s evaluations repeat one trajectory (its
    ``frozen_episode`` metric), or None."""
    f = r.m.get("frozen_episode")
    return None if f is None else int(f)


def frozen_cell(r: Run) -> str:
    """``frozen since episode N`` for a frozen run, ``collapsed since episode N`` for a
    collapsed one, else —."""
    f, c = frozen(r), r.m.get("collapsed_episode")
    cells = ([] if f is None else [f"frozen since episode {f}"]) + (
        [] if c is None else [f"collapsed since episode {c}"])
    return "; ".join(cells) or "—"


def runs_table(grids: dict[str, dict[str, VariantData]]) -> list[str]:
    """Every planned run once, by id, with what it is (its ``grid:variant`` names and seed),
    its state, the episodes it logged and whether it froze (its last
    :data:`~sorl.experiments.analysis.loading.FROZEN_K` or more evaluations after exploration ended
    drove one trajectory): the run id names only algorithm, reward, label and seed, so two
    arms of a grid can look alike (docs/reproduce.md, "Run ids")."""
    rows = ["| run id | grid:variant | seed | state | episodes | frozen |",
            "|---|---|---|---|---|---|"]
    seen: set[str] = set()
    for vs in grids.values():
        for v in vs.values():
            for r in v.runs:
                if r.run_id in seen:
                    continue
                seen.add(r.run_id)
                seed = "—" if r.seed is None else r.seed
                rows.append(f"| `{r.run_id}` | {r.label or '—'} | {seed} | {r.state} | "
                            f"{len(r.episodes)} | {frozen_cell(r)} |")
    return rows


def generalisation_rows(grids: dict[str, dict[str, VariantData]]) -> list[str]:
    """One row per converged run with a ``generalisation.json``: the episode of the policy
    evaluated (its first passing evaluation's), the tracks it survives
    (gate-free, and gated for SO runs) and, per track, its return over the reference
    controller's (``s`` marks a track survived). Empty when no run has the file."""
    import json

    from sorl.experiments.generalise import FILE

    rows: list[str] = []
    seen: set[str] = set()
    for vs in grids.values():
        for v in vs.values():
            for r in v.done:
                p = r.dir / FILE
                if r.run_id in seen or not p.exists():
                    continue
                seen.add(r.run_id)
                g = json.loads(p.read_text())
                tracks = g["tracks"]
                if not rows:
                    names = " | ".join(t["track"].split("/")[-1] for t in tracks)
                    rows = [f"| run | policy at episode | survived | survived, gated | {names} |",
                            "|---|---|---|---|" + "---|" * len(tracks)]
                gated = g.get("survived_fraction_gated")
                cells = " | ".join(
                    f"{fmt(t['return_over_reference'])}{' s' if t['policy']['survived'] else ''}"
                    if t.get("return_over_reference") is not None else "—" for t in tracks)
                rows.append(f"| {r.label} s{r.seed} | {g.get('policy_episode', '—')} | "
                            f"{g['survived_fraction']:.0%} | "
                            f"{'—' if gated is None else f'{gated:.0%}'} | {cells} |")
    return rows
