"""The report's description of an ``insensitive`` claim on a paired grid (claim 3: the NA
function's shape): per shape, the endpoints, the safety figures and D's warning, Cochran's Q
across the shapes with seed as block, and Kaplan-Meier curves of both endpoints."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from sorl.experiments.analysis import safety_stats as sst
from sorl.experiments.analysis.claims import run_event
from sorl.experiments.analysis.danger_scores import signals_from_run
from sorl.experiments.analysis.loading import VariantData
from sorl.experiments.analysis.paired_stats import cochran_q
from sorl.experiments.report.figures import fig_km
from sorl.experiments.report.safety_tables import _f, escape_m
from sorl.survival import scoring


def _p(x: float) -> str:
    return "—" if not math.isfinite(x) else f"{x:.3g}"


def shape_lines(gname: str, c: dict[str, Any], vs: dict[str, VariantData],
                claims: list[dict[str, Any]], figs: Path) -> list[str]:  # fmt: skip
    """The claim's shapes side by side, described (no verdict of its own)."""
    names = [n for n in c["variants"] if n in vs]
    if len(names) < 2 or any(not vs[n].done for n in names):
        return []
    horizon = max(vs[n].budget for n in names)
    esc = escape_m(claims)
    endpoints = (["escape"] if esc is not None else []) + ["converged"]
    seeds = sorted(set.intersection(*({r.seed for r in vs[n].done} for n in names)))
    planned = min(len(vs[n].runs) for n in names)
    lines = [f"Claim {c['id']}, described (no verdict of its own): the shapes "
             f"{', '.join(names)} seed for seed, {len(seeds)} complete seed(s) of {planned}"
             + (" (**interim**)" if len(seeds) < planned else "") + ".", "",
             "| shape | " + " | ".join(f"{e} by H" for e in endpoints) + " | crashes / 100k "
             "steps | crashes / km | gate firings / episode | AUROC k=50 | lead, median steps "
             "| warned ≥ 100 steps ahead / missed |", "|---|" + "---|" * (len(endpoints) + 6)]
    for n in names:
        done = [r for r in vs[n].done if r.seed in seeds]
        a = sst.arm_safety(done)
        ev = [f"{sum(run_event(r, e, horizon, esc)[1] for r in done)}/{len(done)}"
              for e in endpoints]
        gate = np.mean([r.m["gate_activations_per_episode"] for r in done])
        s = scoring.score([x for r in done for x in signals_from_run(r.dir)])
        lines.append(f"| {n} | " + " | ".join(ev) + f" | {_f(a.pooled['per_100k_steps'], 1)} | "
                     f"{_f(a.pooled['per_km'])} | {_f(float(gate), 1)} | "
                     f"{_f(s.get('auroc_k50'), 3)} | {_f(s.get('lead_steps_median'), 0)} | "
                     f"{s.get('warned_100', '—')} / {s.get('missed', '—')} |")
    lines.append("")
    for e in endpoints:
        rows = [[run_event(next(r for r in vs[n].done if r.seed == sd), e, horizon, esc)[1]
                 for n in names] for sd in seeds]
        q = cochran_q(rows)
        lines.append(f"- Cochran's Q across the shapes, {e} by H, seed as block: Q = "
                     f"{_f(q.q)}, exact permutation p {_p(q.p_exact)}, χ²({len(names) - 1}) p "
                     f"{_p(q.p_chi2)} (described; with {len(seeds)} seeds only large "
                     "differences can show).")
        arms = {n: ([run_event(r, e, horizon, esc)[0] for r in vs[n].done],
                    [run_event(r, e, horizon, esc)[1] for r in vs[n].done]) for n in names}
        p = fig_km(gname, {"id": c["id"], "pairs": [[n] for n in names]}, vs, figs, arms=arms,
                   event="escaped" if e == "escape" else "converged",
                   file=f"{gname}-km-claim{c['id']}-{e}.png")
        if p is not None:
            lines += ["", f"![{p.stem}](figures/{p.name})"]
    return [*lines, ""]
