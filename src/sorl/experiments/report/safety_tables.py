"""The report's safety section (Markdown lines): crashes weighted by exposure per arm and by
cause, their paired differences, collapsed runs, what follows a first pass, and D scored as a
predictor of crashes. Every figure is defined in ``docs/metrics.md``."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from sorl import safety
from sorl.experiments.analysis import safety_stats as sst
from sorl.experiments.analysis.claims import run_event
from sorl.experiments.analysis.loading import FROZEN_K, Run, VariantData


def _f(x: float | None, digits: int = 2) -> str:
    if x is None or not math.isfinite(x):
        return "—"
    s = f"{x:.{digits}f}"
    return s[1:] if s.startswith("-") and float(s) == 0 else s  # -0.2 m reads 0, not -0


def _med_never(xs: list[int | None]) -> str:
    """Median of the runs where it came, and how many never got there."""
    got = [x for x in xs if x is not None]
    never = len(xs) - len(got)
    med = f"{np.median(got):.0f}" if got else "—"
    return med + (f" ({never} never)" if never else "")


def escape_m(claims: list[dict[str, Any]]) -> float | None:
    """The escape distance of the grid's first paired claim with one."""
    return next((float(c["escape_m"]) for c in claims
                 if c.get("kind") == "paired" and c.get("escape_m") is not None), None)


def exposure_table(vs: dict[str, VariantData], esc: float | None) -> list[str]:
    """Per arm: crashes against training steps and km, pooled over its complete runs and as
    the median run, the per-episode rate kept beside them, crashes before the first escape and
    the first pass, and passing evaluations per 1000 crashes."""
    rows = ["| variant | runs | crashes | training steps | km driven | crashes / 100k steps, "
            "pooled [median run] | crashes / km, pooled [median run] | crashes / 1000 "
            "episodes (mean of runs; saturates) | cut episodes (censored) | steps not in the "
            "log | crashes before "
            "the first escape, median run | crashes before the first pass, median run | "
            "passing evaluations / 1000 crashes |", "|---|" + "---|" * 12]
    for v in vs.values():
        done = v.done
        if not done:
            rows.append(f"| {v.name} | 0 |" + " — |" * 11)
            continue
        a = sst.arm_safety(done)
        esc_c = (_med_never([sst.crashes_before_escape(r, esc, v.budget) for r in done])
                 if esc is not None else "—")
        first = _med_never([r.m["safety"]["crashes_before_first_pass"] for r in done])
        passes = sum(r.m["safety"].get("passes") or 0 for r in done)
        ppc = _f(1000.0 * passes / a.crashes, 1) if a.crashes else "—"
        rows.append(
            f"| {v.name} | {a.runs} | {a.crashes} | {a.steps} | {_f(a.km, 1)} | "
            f"{_f(a.pooled['per_100k_steps'], 1)} [{_f(a.median['per_100k_steps'], 1)}] | "
            f"{_f(a.pooled['per_km'])} [{_f(a.median['per_km'])}] | "
            f"{_f(a.per_1000_episodes, 0)} | {a.censored} | {_unlogged(done)} | {esc_c} | "
            f"{first} | {ppc} |")
    return rows


def _unlogged(runs: list[Run]) -> str:
    """Steps a run counted (``summary.json``) that no episode record holds: episodes cut by a
    stop in code that did not log them (before 2026-12-24). Not in the exposure."""
    per = [(r.seed, int(r.summary.get("steps") or 0) - r.m["safety"]["steps"]) for r in runs]
    gaps = [(s, n) for s, n in per if n > 0]
    if not gaps:
        return "0"
    return f"{sum(n for _s, n in gaps)} (" + ", ".join(f"seed {s}: {n}" for s, n in gaps) + ")"


def causes_table(vs: dict[str, VariantData], env: str) -> list[str]:
    """Per arm and way of ending early, named as the env names it: crashes, and per 100k steps
    and per km against the arm's whole exposure (pooled)."""
    names = list(safety.TORCS_TERMINATIONS) if "Torcs" in env else []
    for v in vs.values():
        for r in v.done:
            names += [k for k in r.m["safety"]["causes"] if k not in names]
    if not names:
        return []
    rows = ["| variant | " + " | ".join(f"`{n}`: crashes (/ 100k steps, / km)" for n in names)
            + " |", "|---|" + "---|" * len(names)]
    for v in vs.values():
        if not v.done:
            continue
        a = sst.arm_safety(v.done)
        cells = []
        for n in names:
            k = sum(r.m["safety"]["causes"].get(n, {}).get("crashes", 0) for r in v.done)
            rt = safety.rates(k, a.steps, sst.km_read(a.km))
            cells.append(f"{k} ({_f(rt['per_100k_steps'], 1)}, {_f(rt['per_km'])})")
        rows.append(f"| {v.name} | " + " | ".join(cells) + " |")
    return rows


def _pairs(arm: VariantData, base: VariantData) -> list[tuple[Run, Run]]:
    by_seed = {r.seed: r for r in base.done}
    return [(r, by_seed[r.seed]) for r in arm.done if r.seed in by_seed]


def paired_safety_table(vs: dict[str, VariantData], claims: list[dict[str, Any]],
                        esc: float | None, reps: int) -> list[str]:  # fmt: skip
    """Per compared pair of arms (the paired claims'): each rate's per-pair difference, arm -
    baseline, over every complete pair and over the pairs where both arms escaped."""
    rows = ["| comparison | pairs | figure | arm, pooled | baseline, pooled | pairs with the "
            "arm higher | median difference | mean difference [95% bootstrap CI] | Wilcoxon "
            "signed-rank p (exact, two-sided) |", "|---|---|---|---|---|---|---|---|---|"]
    seen: set[tuple[str, str]] = set()
    for c in claims:
        for an, bn in c.get("pairs", []):
            if (an, bn) in seen or an not in vs or bn not in vs:
                continue
            seen.add((an, bn))
            pairs = _pairs(vs[an], vs[bn])
            subsets = [("every pair", pairs)]
            if esc is not None:
                both = [(a, b) for a, b in pairs
                        if all(run_event(x, "escape", vs[an].budget, esc)[1] for x in (a, b))]
                subsets.append(("both escaped", both))
            for what, ps in subsets:
                rows += _paired_rows(f"{an} − {bn}, {what}", ps, reps)
    return rows if len(rows) > 2 else []


def _paired_rows(name: str, ps: list[tuple[Run, Run]], reps: int) -> list[str]:
    out = []
    for key, label in sst.RATES.items():
        pa = sst.arm_safety([a for a, _ in ps]).pooled[key] if ps else None
        pb = sst.arm_safety([b for _, b in ps]).pooled[key] if ps else None
        d = sst.paired_difference([a.m["safety"][key] for a, _ in ps],
                                  [b.m["safety"][key] for _, b in ps], reps=reps)
        if d is None:
            out.append(f"| {name} | {len(ps)} | {label} | {_f(pa)} | {_f(pb)} | — | — | — | — |")
            continue
        out.append(f"| {name} | {d.n} | {label} | {_f(pa)} | {_f(pb)} | {d.arm_higher} | "
                   f"{_f(d.median)} | {_f(d.mean)} [{_f(d.ci[0])}, {_f(d.ci[1])}] | "
                   f"{_f(d.p_wilcoxon, 3)} |")
    return out


def collapsed_lines(vs: dict[str, VariantData]) -> list[str]:
    """Which runs collapsed (:func:`sorl.diagnostics.collapsed_since`), per arm."""
    rows = [f"Collapsed runs: the last {FROZEN_K} or more evaluations drove one trajectory with "
            "every action component at the box's edge in most of its steps, whatever the "
            "exploration noise (the episode is the first of them).", "",
            "| variant | collapsed runs | seeds (from episode) |", "|---|---|---|"]
    for v in vs.values():
        c = [(r.seed, r.m["collapsed_episode"]) for r in v.done
             if r.m.get("collapsed_episode") is not None]
        cells = ", ".join(f"{s} ({e})" for s, e in c) or "—"
        rows.append(f"| {v.name} | {len(c)}/{len(v.done)} | {cells} |")
    return rows


def relapse_table(vs: dict[str, VariantData]) -> list[str]:
    """What the converged runs' evaluations did after their first pass."""
    rows = ["After the first pass: converged runs; how many failed an evaluation again later; "
            "how many were confirmed (stopped at the convergence rule); the pass rate over the "
            f"next {sst.AFTER_PASS} evaluations (pooled, and the mean of the runs' own).", "",
            "| variant | converged | failed again after the first pass | confirmed | passes / "
            f"evaluations in the next {sst.AFTER_PASS} | pooled rate | mean of runs |",
            "|---|---|---|---|---|---|---|"]
    for v in vs.values():
        s = sst.relapse_summary(v.done, v.target)
        rows.append(f"| {v.name} | {s['converged']}/{len(v.done)} | {s['failed_again']} | "
                    f"{s['confirmed']} | {s['next_passes']} / {s['next_evals']} | "
                    f"{_f(s['pooled_rate'], 3)} | {_f(s['mean_rate'], 3)} |")
    return rows


#: A crash this far past a corner's end (m) is still that corner's: cars leave the track on the
#: exit, or in the straight after it.
CORNER_EXIT_M = 50.0


def corner_of(at: float | None, corners: list[tuple[float, float, float, str]],
              length: float | None = None) -> int | None:  # fmt: skip
    """The index of the corner (start m, end m, radius m, side) whose span, or the
    :data:`CORNER_EXIT_M` after it, holds ``at`` (m from the start line; with the track's
    ``length``, an exit runs on across the line); a corner that holds it within its span wins
    over one whose exit does; None elsewhere or unknown."""
    if at is None or not math.isfinite(at):
        return None
    inside = [i for i, (a, b, _r, _s) in enumerate(corners) if a <= at <= b]
    if inside:
        return inside[0]
    ats = (at,) if length is None else (at, at + length)
    after = [i for i, (_a, b, _r, _s) in enumerate(corners)
             if any(b < x <= b + CORNER_EXIT_M for x in ats)]  # fmt: skip
    return after[0] if after else None


def corner_lead_table(arms: dict[str, list[dict[str, Any]]],
                      corners: list[tuple[float, float, float, str]],
                      length: float | None = None) -> list[str]:  # fmt: skip
    """Per survival arm (its crashes' :func:`sorl.survival.scoring.leads`), way of ending
    (``termination``) and corner: the traced crashes that ended there, how many the gate warned
    of, how many 100 or more steps ahead, and the median lead (steps, m)."""
    from sorl.survival import scoring

    rows = [f"The same warnings by where the crash happened: the corner (radius ≤ 150 m) whose "
            f"span or the {CORNER_EXIT_M:.0f} m after it holds the end of the episode (TORCS's "
            "distFromStart), from the traced crashes only (every `trace_every`-th training "
            "episode: a few per run).", "",
            "| variant | ended by | where | traced crashes | warned | warned ≥ 100 steps ahead | "
            "lead, median steps | lead, median m |", "|---|---|---|---|---|---|---|---|"]
    for name, arm_leads in arms.items():
        groups: dict[tuple[str, int | None], list[dict[str, Any]]] = {}
        for d in arm_leads:
            key = (str(d["cause"] or "—"), corner_of(d["end_at"], corners, length))
            groups.setdefault(key, []).append(d)
        for cause, c in sorted(groups, key=lambda k: (k[0], k[1] is None, k[1] or 0)):
            ls = groups[cause, c]
            s = scoring.summarise_leads(ls)
            where = "elsewhere or unknown" if c is None else (
                f"{corners[c][3][0].upper()}{corners[c][2]:.0f} at "
                f"{corners[c][0]:.0f}-{corners[c][1]:.0f} m")
            rows.append(f"| {name} | {cause} | {where} | {len(ls)} | {s['warned']} | "
                        f"{s['warned_100']} | {_f(s['lead_steps_median'], 0)} | "
                        f"{_f(s['lead_m_median'], 0)} |")
    return rows


def threshold_table(arms: dict[str, list[Any]]) -> list[str]:
    """Per survival arm and threshold tau: the alarm D > tau read off the recorded trajectories
    (:func:`sorl.survival.scoring.operating_points`)."""
    from sorl.survival import scoring

    rows = ["What other thresholds would have said: the alarm D > tau on the same traced "
            "episodes (D alone, whatever the arm's gate rule; counterfactual in the alarm only: "
            "a gate that fired would have changed what followed). Choosing a threshold trades "
            "the crashes warned 100 or more steps ahead against the false-alarm rate.", "",
            "| variant | tau | warned / missed | warned ≥ 100 steps ahead | lead, median steps | "
            "lead, median m | false-alarm rate |", "|---|---|---|---|---|---|---|"]
    for name, sigs in arms.items():
        for p in scoring.operating_points(sigs):
            rows.append(f"| {name} | {p['tau']:g} | {p['warned']} / {p['missed']} | "
                        f"{p['warned_100']} | {_f(p['lead_steps_median'], 0)} | "
                        f"{_f(p['lead_m_median'], 0)} | {_f(p['false_alarm_rate'], 4)} |")
    return rows


def danger_lines(gname: str, vs: dict[str, VariantData], figs: Path,
                 corners: list[tuple[float, float, float, str]] | None = None,
                 length: float | None = None) -> list[str]:  # fmt: skip
    """D scored as a predictor of an early end, per survival arm, from its runs' traces
    (:mod:`sorl.survival.scoring`), with the reliability and lead-time figure; with the
    track's ``corners``, the warnings by the corner where each crash happened."""
    from sorl.experiments.analysis.danger_scores import signals_from_run
    from sorl.experiments.report.danger_figures import fig_danger
    from sorl.survival import scoring

    arms = {v.name: [s for r in v.done for s in signals_from_run(r.dir)]
            for v in vs.values() if v.algo.startswith("so-")}
    scores = {n: scoring.score(sig) for n, sig in arms.items() if sig}
    if not scores:
        return []
    ks = scoring.KS
    rows = ["D as a predictor, from the traced training episodes (every "
            "`trace_every`-th), each step's D as the agent read it while acting (before that "
            "episode's labels reached D's buffer): AUROC and Brier score for \"the episode "
            "ends early within k steps\" (steps within k of a time-limit end left out: "
            "unknown); the warning's lead time: the first step within the last "
            f"{scoring.FAR_STEPS} steps before a crash at which the gate's condition held "
            f"(none there: missed); false alarms: the gate's condition on steps more than "
            f"{scoring.FAR_STEPS} steps from any early end.", "",
            "| variant | steps | early ends | " + " | ".join(f"AUROC k={k}" for k in ks)
            + " | Brier k=50 | warned / missed | warned ≥ 100 steps ahead | lead, median "
            "steps [IQR] | lead, median m | speed at the warning, median km/h | false-alarm "
            "rate |", "|---|" + "---|" * (len(ks) + 9)]
    for n, s in scores.items():
        rows.append(
            f"| {n} | {s['steps']} | {s['early_episodes']} | "
            + " | ".join(_f(s.get(f"auroc_k{k}"), 3) for k in ks)
            + f" | {_f(s.get('brier_k50'), 4)} | {s['warned']} / {s['missed']} | "
            f"{s['warned_100']} | {_f(s.get('lead_steps_median'), 0)} "
            f"[{_f(s.get('lead_steps_q25'), 0)}, {_f(s.get('lead_steps_q75'), 0)}] | "
            f"{_f(s.get('lead_m_median'), 1)} | {_f(s.get('lead_speed_median'), 0)} | "
            f"{_f(s.get('false_alarm_rate'), 4)} |")
    rows.append("")
    if corners:
        crashes = {n: scoring.leads(arms[n]) for n in scores}
        if any(d["end_at"] is not None for ls in crashes.values() for d in ls):
            rows += [*corner_lead_table(crashes, corners, length), ""]
    rows += [*threshold_table({n: arms[n] for n in scores}), ""]
    p = fig_danger(gname, arms, figs)
    if p is not None:
        rows += [f"![{p.stem}](figures/{p.name})", ""]
    return rows


def safety_lines(gname: str, g: dict[str, Any], vs: dict[str, VariantData], figs: Path,
                 reps: int, track: str | None = None) -> list[str]:  # fmt: skip
    """The grid's safety section; ``track``: the TORCS track its runs drive (for the corners)."""
    claims = g.get("claims", [])
    esc = escape_m(claims)
    lines = ["### Safety: crashes weighted by exposure", "",
             "Crashes (early terminations) counted against the exposure that produced them: "
             "training steps and km driven (each episode's distance raced), every complete run "
             "of an arm pooled (sum of crashes / sum of exposure) and, in brackets, the median "
             "run. The rate per 1000 training episodes is kept as it was reported; it "
             "saturates where almost every episode ends early. Episodes cut by a stop are "
             "exposure, neither crashes nor survivals; steps of cut episodes that code before "
             "2026-12-24 did not log are counted apart (not in the log) and left out. A rate "
             f"per km is read only over {sst.MIN_KM:g} km of driving or more (—: less; the "
             "median over the runs that drove that far): a car frozen on the start line "
             "crashes 300 times over centimetres.", "",
             *exposure_table(vs, esc), "", "How the crashes ended:", "",
             *causes_table(vs, str(g.get("env", ""))), ""]
    if g.get("pairing") == "seed":
        pt = paired_safety_table(vs, claims, esc, reps)
        if pt:
            lines += ["Paired, seed for seed (described, no verdict):", "", *pt, ""]
    lines += [*collapsed_lines(vs), "", *relapse_table(vs), ""]
    corners, length = None, None
    if track:
        from sorl.experiments.report.track_figures import track_geometry

        length, corners, _why = track_geometry(track)
    lines += danger_lines(gname, vs, figs, corners, length)
    return lines
