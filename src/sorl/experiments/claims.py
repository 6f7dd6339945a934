"""Verdicts on the claims of a grid (docs/metrics.md): ``faster`` (episodes to convergence,
bootstrap intervals), ``insensitive`` (the NA shapes against each other) and ``survival``
(log-rank on episodes to convergence censored at the budget, by the grid file's rule)."""

from __future__ import annotations

import math
from typing import Any

from sorl.experiments import stats
from sorl.experiments import survival_stats as ss
from sorl.experiments.loading import VariantData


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
        elif c["kind"] == "survival":
            short = [f"{n} {d}/{k}" for n, d, k in runs_done(c, variants) if d < k]
            if short:
                # a pre-registered test is read once, on the planned sample: an interim look
                # is described, never given a verdict
                v = stats.Verdict(stats.INCONCLUSIVE, "the grid is not complete (runs done: "
                                  f"{', '.join(short)}); the verdict waits for every planned "
                                  "run")
            else:
                v = survival_verdict(survival_comparisons(c, variants))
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
