"""Verdicts on the claims of a grid (docs/metrics.md): ``faster`` (episodes to convergence,
bootstrap intervals), ``insensitive`` (the NA shapes against each other), ``survival``
(log-rank on episodes to convergence censored at the budget, by the grid file's rule) and
``paired`` (the runs of one seed as a pair: exact McNemar tests on endpoints met by the
budget, Holm over the claim's tests, by the grid file's rule)."""

from __future__ import annotations

import math
from typing import Any

from sorl.experiments.analysis import metrics, stats
from sorl.experiments.analysis import paired_stats as pst
from sorl.experiments.analysis import survival_stats as ss
from sorl.experiments.analysis.loading import Run, VariantData


def claim_verdicts(claims: list[dict[str, Any]], variants: dict[str, VariantData],
                   reps: int) -> list[tuple[dict[str, Any], stats.Verdict, list[str]]]:
    """Each claim of a grid with its verdict and the probability-of-improvement lines."""
    out = []
    for c in claims:
        details: list[str] = []
        if any(not variants[n].done for n in claim_variants(c)):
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
        elif c["kind"] in ("survival", "insensitive") and (short := [
                f"{n} {d}/{k}" for n, d, k in runs_done(c, variants) if d < k]):
            # a pre-registered rule is read once, on the planned sample: an interim look is
            # described, never given a verdict
            v = stats.Verdict(stats.INCONCLUSIVE, "the grid is not complete (runs done: "
                              f"{', '.join(short)}); the verdict waits for every planned run")
        elif c["kind"] == "survival":
            v = survival_verdict(survival_comparisons(c, variants))
        elif c["kind"] == "paired":
            v, details = paired_claim(c, variants)
        else:
            shapes = {n: variants[n].conv() for n in c["variants"]}
            b = variants[c["baseline"]]
            v = stats.insensitive_verdict(shapes, (b.name, *b.conv()), reps=reps)
        out.append((c, v, details))
    return out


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
    parts = "; ".join(f"{x.arm} vs {x.baseline}: {x.verdict} (log-rank p {p_value(x.p_logrank)}, "
                      f"adjusted {p_value(x.p_holm)})" for x in cs)
    yes = [f"{x.arm} vs {x.baseline}" for x in cs if x.verdict == ss.SUPPORTED]
    if len(yes) == len(cs):
        return stats.Verdict(stats.SUPPORTED, parts)
    if not yes:
        return stats.Verdict(stats.NOT_SUPPORTED, parts)
    return stats.Verdict(f"supported for {', '.join(yes)} only", parts)


def complete_pairs(arm: VariantData, base: VariantData
                   ) -> tuple[list[tuple[int, Run, Run]], int]:
    """The pairs of two variants of a grid with ``pairing = "seed"``: (seed, arm run, baseline
    run) for each seed both planned and both completed, in seed order, and how many seeds both
    planned."""
    ra = {r.seed: r for r in arm.runs}
    rb = {r.seed: r for r in base.runs}
    planned = sorted(s for s in ra if s is not None and s in rb)
    done = [(s, ra[s], rb[s]) for s in planned
            if ra[s].state == "done" and rb[s].state == "done"]
    return done, len(planned)


def run_event(r: Run, endpoint: str, horizon: int, escape_m: float | None
              ) -> tuple[float, bool]:
    """(the episode of the run's endpoint event, True), or (``horizon``, False) when it did
    not happen by the horizon H: "converged", the convergence metric (the first evaluation that
    survives and reaches R*); "escape", the first ungated evaluation that raced at least
    ``escape_m`` metres (:func:`sorl.experiments.analysis.metrics.escape_episode`)."""
    if endpoint == "converged":
        ep = int(r.m["convergence_episode"])
        ok = bool(r.m["converged"]) and ep <= horizon
        return (float(ep), True) if ok else (float(horizon), False)
    if endpoint == "escape":
        if escape_m is None:
            raise ValueError("the escape endpoint needs escape_m")
        e = metrics.escape_episode(r.evals, float(escape_m), horizon)
        return (float(horizon), False) if e is None else (float(e), True)
    raise ValueError(f"unknown paired endpoint {endpoint!r}")


def paired_horizon(c: dict[str, Any], variants: dict[str, VariantData]) -> int:
    """H of a paired claim: the budget (training episodes) of the variants it names."""
    return max(variants[n].budget for n in claim_variants(c))


def paired_comparisons(c: dict[str, Any], variants: dict[str, VariantData]
                       ) -> list[pst.PairedComparison]:
    """Every (pair, endpoint) test of a ``paired`` claim over its complete pairs, by the rule
    of the grid file (alpha, correction over all of the claim's tests)."""
    horizon = paired_horizon(c, variants)
    esc = c.get("escape_m")
    tests = []
    for a, b in c["pairs"]:
        done, _planned = complete_pairs(variants[a], variants[b])
        for ep in c["endpoints"]:
            ea = [run_event(ra, ep, horizon, esc) for _s, ra, _rb in done]
            eb = [run_event(rb, ep, horizon, esc) for _s, _ra, rb in done]
            tests.append(pst.Endpoint(
                a, b, ep, tuple(s for s, _ra, _rb in done), tuple(t for t, _e in ea),
                tuple(e for _t, e in ea), tuple(t for t, _e in eb), tuple(e for _t, e in eb)))
    return pst.compare(tests, alpha=float(c.get("alpha", 0.05)),
                       correction=str(c.get("correction", "holm")))


def endpoint_name(c: dict[str, Any], endpoint: str, horizon: int) -> str:
    """An endpoint as the report writes it, e.g. ``escape (an evaluation races >= 980 m by H =
    1000)``."""
    if endpoint == "escape":
        return f"escape (an evaluation races ≥ {float(c['escape_m']):g} m by H = {horizon})"
    return f"converged (by H = {horizon})"


def paired_lines(c: dict[str, Any], cs: list[pst.PairedComparison], horizon: int,
                 interim: bool) -> list[str]:
    """Per (pair, endpoint): the verdict line (the paired 2×2 counts, McNemar b and c, the
    one-sided exact p, the adjusted p, the verdict) and the secondary one (the log-rank
    stratified by seed and the Cox hazard ratio, described)."""
    corr = str(c.get("correction", "holm"))
    alpha = float(c.get("alpha", 0.05))
    out = []
    for x in cs:
        t = x.test
        both, arm_only, base_only, neither = x.counts
        head = f"Claim {c['id']}, {t.arm} vs {t.baseline}, {endpoint_name(c, t.endpoint, horizon)}"
        adj = f"Holm-adjusted {p_value(x.p_adjusted)}" if corr == "holm" else "no correction"
        verdict = ("interim look, no verdict" if interim
                   else f"**{x.verdict}** at alpha {alpha:g}")
        out.append(f"{head}: {len(t.seeds)} pairs: both {both}, {t.arm} only {arm_only}, "
                   f"{t.baseline} only {base_only}, neither {neither}; exact McNemar b = {x.b}, "
                   f"c = {x.c}, one-sided p {p_value(x.p)}, {adj}: {verdict}")
        lr = x.logrank
        lrs = (f"log-rank stratified by seed: not computed ({lr.why})" if lr.why else
               f"log-rank stratified by seed χ² {lr.chi2:.3g}, Z {lr.z:.2f}, one-sided p "
               f"{p_value(lr.p)} ({t.arm}'s events observed − expected {lr.o_minus_e:+.2f})")
        hr = x.hazard_ratio
        hrs = (f"Cox hazard ratio {t.arm} / {t.baseline} (seed strata) not estimable: "
               f"{x.hr_why}" if hr is None else
               f"Cox hazard ratio {t.arm} / {t.baseline} (seed strata) {hr.hr:.3g} [95% CI "
               f"{hr.lo:.3g}, {hr.hi:.3g}]")
        out.append(f"{head}, secondary (described, no verdict): exact two-sided McNemar p "
                   f"{p_value(x.p_two_sided)} (either arm more often); time to the event, "
                   f"censored at H: {lrs}; {hrs}")
    return out


def paired_verdict(cs: list[pst.PairedComparison]) -> stats.Verdict:
    """Supported if every (pair, endpoint) test is, not supported if none is, else which."""
    parts = "; ".join(
        f"{x.test.arm} vs {x.test.baseline}, {x.test.endpoint}: {x.verdict} (McNemar b {x.b}, "
        f"c {x.c}, p {p_value(x.p)}, adjusted {p_value(x.p_adjusted)})" for x in cs)
    yes = [f"{x.test.arm} vs {x.test.baseline} ({x.test.endpoint})" for x in cs
           if x.verdict == pst.SUPPORTED]
    if len(yes) == len(cs):
        return stats.Verdict(stats.SUPPORTED, parts)
    if not yes:
        return stats.Verdict(stats.NOT_SUPPORTED, parts)
    return stats.Verdict(f"supported for {', '.join(yes)} only", parts)


def paired_claim(c: dict[str, Any], variants: dict[str, VariantData]
                 ) -> tuple[stats.Verdict, list[str]]:
    """A ``paired`` claim's verdict and its lines. Read once, on the planned pairs: while some
    pair of seeds is not complete the verdict is inconclusive, and the lines describe the
    complete pairs so far."""
    counts = [(a, b, *complete_pairs(variants[a], variants[b])) for a, b in c["pairs"]]
    short = [f"{a} vs {b} {len(done)}/{k}" for a, b, done, k in counts if len(done) < k]
    horizon = paired_horizon(c, variants)
    if short:
        v = stats.Verdict(stats.INCONCLUSIVE, "the grid is not complete (complete pairs: "
                          f"{', '.join(short)}); the verdict waits for every planned pair")
        if all(done for _a, _b, done, _k in counts):
            return v, paired_lines(c, paired_comparisons(c, variants), horizon, interim=True)
        return v, []
    cs = paired_comparisons(c, variants)
    return paired_verdict(cs), paired_lines(c, cs, horizon, interim=False)


def p_value(p: float) -> str:
    """A p-value as verdicts and tables write it (— when there is none)."""
    return "—" if p is None or not math.isfinite(p) else f"{p:.3g}"


def runs_done(c: dict[str, Any], variants: dict[str, VariantData]) -> list[tuple[str, int, int]]:
    """(variant, complete runs, planned runs) for each variant a claim names, once each: an
    interim look is one where some variant has fewer complete runs than planned."""
    return [(n, len(variants[n].done), len(variants[n].runs))
            for n in dict.fromkeys(claim_variants(c))]


def claim_variants(c: dict[str, Any]) -> list[str]:
    """Every variant a claim names (its pairs, its variants and its baseline)."""
    return [x for p in c.get("pairs", []) for x in p] + list(c.get("variants", [])) + (
        [c["baseline"]] if c.get("baseline") else [])
