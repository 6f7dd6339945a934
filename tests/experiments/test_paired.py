"""The paired design: ``first_seed`` and ``pairing`` in grid files, the statistics of
``sorl.experiments.analysis.paired_stats`` against reference libraries and hand computations, and a
``kind = "paired"`` claim in the report (its verdict lines, the per-seed table, the figures)."""

from __future__ import annotations

import itertools
import json
import re
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as st

from sorl.cli import main
from sorl.experiments.analysis import paired_stats as ps
from sorl.experiments.plan.grid import GridError, load_grid
from sorl.experiments.run.manifest import prepare_results, write_manifest
from tests.experiments.conftest import MINI

FASTER = '''kind = "faster"
pairs = [["so-ddpg", "ddpg"]]'''
PAIRED = '''kind = "paired"
pairs = [["so-ddpg", "ddpg"]]
endpoints = ["escape", "converged"]
escape_m = 100.0
alpha = 0.05
correction = "holm"'''
STEPS = 40  # per training episode
DECAY = 100  # exploration noise ends at this step


# -- the statistics --------------------------------------------------------------------------
ARM = [True, True, True, True, True, True, False, True, False, True, True, False]
BASE = [False, False, True, False, False, False, True, True, False, False, False, False]


def test_mcnemar_against_the_binomial_and_statsmodels() -> None:
    from statsmodels.stats.contingency_tables import mcnemar

    b, c, p = ps.mcnemar_one_sided(ARM, BASE)
    both, arm_only, base_only, neither = ps.paired_counts(ARM, BASE)
    assert (both, arm_only, base_only, neither) == (2, 7, 1, 2) and (b, c) == (7, 1)
    # P(X >= 7), X ~ Binomial(8, 1/2), summed term by term, and as the survival function
    direct = sum(st.binom.pmf(k, b + c, 0.5) for k in range(b, b + c + 1))
    assert p == pytest.approx(direct, rel=1e-12) == pytest.approx(9 / 256, rel=1e-12)
    assert p == pytest.approx(st.binom.sf(b - 1, b + c, 0.5), rel=1e-12)
    # b > c: the two-sided exact test is twice the one-sided p
    table = [[both, arm_only], [base_only, neither]]
    assert 2 * p == pytest.approx(mcnemar(table, exact=True).pvalue, rel=1e-12)
    # the other direction, and no discordant pair at all
    assert ps.mcnemar_one_sided(BASE, ARM)[2] == pytest.approx(st.binom.sf(0, 8, 0.5))
    assert ps.mcnemar_one_sided([True, False], [True, False]) == (0, 0, 1.0)
    # two-sided: twice the smaller tail of Binomial(b + c, 1/2), capped at 1; either direction
    assert ps.mcnemar_two_sided(ARM, BASE) == pytest.approx(
        min(1.0, 2 * st.binom.cdf(min(b, c), b + c, 0.5)), rel=1e-12)
    assert ps.mcnemar_two_sided(BASE, ARM) == ps.mcnemar_two_sided(ARM, BASE)
    assert ps.mcnemar_two_sided([True, False], [True, False]) == 1.0
    with pytest.raises(ValueError, match="one per pair"):
        ps.mcnemar_one_sided([True], [True, False])


# Five strata (seeds) of two runs per arm: times, event flags; ties within and across arms
STRATA = [0, 0, 1, 1, 2, 2, 3, 3, 4, 4]
T_ARM = [10.0, 30.0, 20.0, 50.0, 40.0, 40.0, 60.0, 100.0, 15.0, 100.0]
E_ARM = [True, True, True, False, True, True, True, False, True, False]
T_BASE = [40.0, 100.0, 20.0, 80.0, 40.0, 90.0, 30.0, 100.0, 70.0, 100.0]
E_BASE = [True, False, True, True, True, False, True, False, True, False]


def _hand_logrank() -> tuple[float, float]:
    """Σ over strata of O − E of the arm and of its hypergeometric variance, by hand."""
    o_e = v = 0.0
    for s in sorted(set(STRATA)):
        runs = [(t, e, 1) for t, e, k in zip(T_ARM, E_ARM, STRATA, strict=True) if k == s]
        runs += [(t, e, 0) for t, e, k in zip(T_BASE, E_BASE, STRATA, strict=True) if k == s]
        for u in sorted({t for t, e, _g in runs if e}):
            n = sum(t >= u for t, _e, _g in runs)
            n1 = sum(t >= u for t, _e, g in runs if g)
            d = sum(t == u and e for t, e, _g in runs)
            d1 = sum(t == u and e for t, e, g in runs if g)
            if n < 2:
                continue
            o_e += d1 - d * n1 / n
            v += d * (n1 / n) * (1 - n1 / n) * (n - d) / (n - 1)
    return o_e, v


def test_stratified_logrank_against_a_hand_computation() -> None:
    o_e, v = _hand_logrank()
    assert o_e > 0  # the arm has its events sooner in these data
    lr = ps.stratified_logrank_sooner(T_ARM, E_ARM, T_BASE, E_BASE, STRATA)
    assert lr.o_minus_e == pytest.approx(o_e, rel=1e-12)
    assert lr.chi2 == pytest.approx(o_e**2 / v, rel=1e-9)
    assert lr.z == pytest.approx(o_e / np.sqrt(v), rel=1e-9)
    assert lr.p == pytest.approx(st.norm.sf(o_e / np.sqrt(v)), rel=1e-9) and not lr.why
    # the baseline as "arm": the same chi-square, the other sign, p = 1 - p
    rev = ps.stratified_logrank_sooner(T_BASE, E_BASE, T_ARM, E_ARM, STRATA)
    assert rev.chi2 == pytest.approx(lr.chi2) and rev.z == pytest.approx(-lr.z)
    assert rev.p == pytest.approx(1 - lr.p)
    # nothing happened: no test, and why
    none = ps.stratified_logrank_sooner([5.0, 5.0], [False] * 2, [5.0, 5.0], [False] * 2, [0, 1])
    assert np.isnan(none.p) and "no run" in none.why


def test_cox_hazard_ratio_direction_and_when_it_cannot_be_fitted() -> None:
    # six pairs: the arm has the event first in five, the baseline in one
    ta, ea = [10.0, 20.0, 30.0, 40.0, 50.0, 90.0], [True] * 6
    tb, eb = [60.0, 70.0, 80.0, 100.0, 100.0, 30.0], [True, True, True, False, False, True]
    hr, why = ps.cox_hazard_ratio(ta, ea, tb, eb, list(range(6)))
    assert hr is not None and not why
    # seed strata of two runs: the conditional likelihood is 5 "arm first" against 1
    assert hr.hr == pytest.approx(5.0, rel=1e-4) and hr.lo < 1 < hr.hr < hr.hi
    rev, _ = ps.cox_hazard_ratio(tb, eb, ta, ea, list(range(6)))
    assert rev is not None and rev.hr == pytest.approx(1 / hr.hr, rel=1e-4)
    # the arm first in every pair that tells: no finite estimate
    hr2, why2 = ps.cox_hazard_ratio(ta[:5], ea[:5], tb[:5], eb[:5], list(range(5)))
    assert hr2 is None and "no finite estimate" in why2
    hr3, why3 = ps.cox_hazard_ratio([5.0], [False], [5.0], [False], [0])
    assert hr3 is None and "no run" in why3


def _power_enumerated(n: int, p_base: float, p_arm: float, alpha: float) -> float:
    """Every (b, c) of n independent pairs with its multinomial probability."""
    p10, p01 = p_arm * (1 - p_base), (1 - p_arm) * p_base
    out = 0.0
    for b, c in itertools.product(range(n + 1), repeat=2):
        if b + c > n:
            continue
        p = st.binom.sf(b - 1, b + c, 0.5) if b + c else 1.0
        if p < alpha:
            out += st.multinomial.pmf([b, c, n - b - c], n, [p10, p01, 1 - p10 - p01])
    return out


@pytest.mark.parametrize(("p_base", "p_arm", "alpha"), [(0.2, 0.6, 0.05), (0.1, 0.5, 0.025)])
def test_power_against_enumeration_and_monte_carlo(p_base: float, p_arm: float,
                                                   alpha: float) -> None:
    n = 16
    power = ps.power_mcnemar(n, p_base, p_arm, alpha)
    assert power == pytest.approx(_power_enumerated(n, p_base, p_arm, alpha), abs=1e-9)
    rng = np.random.default_rng(0)
    arm = rng.random((20000, n)) < p_arm
    base = rng.random((20000, n)) < p_base
    b, c = (arm & ~base).sum(1), (~arm & base).sum(1)
    p = np.where(b + c > 0, st.binom.sf(b - 1, np.maximum(b + c, 1), 0.5), 1.0)
    assert abs(float(np.mean(p < alpha)) - power) < 0.02
    assert ps.power_mcnemar(n, p_base, p_base, alpha) < alpha  # no effect: at most alpha


def test_smallest_detectable_is_the_first_rate_with_the_power() -> None:
    p = ps.smallest_detectable(16, 0.2, 0.05)
    assert p is not None and 0.2 < p < 1
    assert ps.power_mcnemar(16, 0.2, p, 0.05) >= 0.8 > ps.power_mcnemar(16, 0.2, p - 0.001, 0.05)
    assert ps.smallest_detectable(2, 0.5, 0.05) is None  # 2 pairs can never give p < 0.05


# -- grid files ------------------------------------------------------------------------------
def _grid(tmp_path: Path, claim: str = PAIRED, top: str = 'first_seed = 100\npairing = "seed"',
          seeds: int = 8) -> Path:
    p = tmp_path / "g.toml"
    text = (MINI.read_text().replace(FASTER, claim).replace("episodes = 6", "episodes = 20")
            .replace("seeds = 2", f"seeds = {seeds}\n{top}"))
    p.write_text(text)
    return p


def test_first_seed_shifts_the_runs_and_default_keeps_them(tmp_path: Path) -> None:
    g = load_grid(str(_grid(tmp_path, FASTER, "first_seed = 100", seeds=2)), "quick")
    assert [r.seed for r in g.runs()] == [100, 101, 100, 101]
    assert all(f"-s{r.seed}-" in r.run_id and r.config["seed"] == r.seed for r in g.runs())
    mini = load_grid(str(MINI), "quick")
    assert g.plan_hash() != mini.plan_hash()
    # first_seed = 0, written or not, is the grid as it was: the same run ids and plan
    z = tmp_path / "zero.toml"
    z.write_text(MINI.read_text().replace("seeds = 2", "seeds = 2\nfirst_seed = 0"))
    zero = load_grid(str(z), "quick")
    assert [r.run_id for r in zero.runs()] == [r.run_id for r in mini.runs()]
    assert zero.plan_hash() == mini.plan_hash()
    # a preset may move the seeds
    p = tmp_path / "g.toml"
    p.write_text(MINI.read_text().replace("[preset.quick]", "[preset.quick]\nfirst_seed = 7"))
    assert [r.seed for r in load_grid(str(p), "quick").runs()][:2] == [7, 8]
    assert [r.seed for r in load_grid(str(p), "paper").runs()][:2] == [0, 1]
    for bad, msg in [("first_seed = -1", "first_seed must be >= 0"),
                     ('first_seed = "a"', "first_seed must be int")]:
        with pytest.raises(GridError, match=msg):
            load_grid(str(_grid(tmp_path, FASTER, bad, seeds=2)), "quick")


def test_paired_claim_needs_the_pairing_and_its_fields(tmp_path: Path) -> None:
    g = load_grid(str(_grid(tmp_path)), "quick")
    c = g.claims[0]
    assert (c.kind, c.endpoints, c.escape_m, g.pairing) == (
        "paired", ("escape", "converged"), 100.0, "seed")
    assert {"endpoints", "escape_m", "alpha", "correction"} <= set(c.plan())
    with pytest.raises(GridError, match=r'claim 1 is \'paired\'.*add pairing = "seed"') as e:
        load_grid(str(_grid(tmp_path, top="first_seed = 100")), "quick")
    assert "\n" not in str(e.value)
    for claim, top, msg in [
        (PAIRED.replace('"escape", "converged"', '"escape", "crash"'), None, "needs endpoints"),
        (PAIRED.replace('endpoints = ["escape", "converged"]\n', ""), None, "needs endpoints"),
        (PAIRED.replace("escape_m = 100.0", "escape_m = 0"), None, "needs escape_m"),
        (PAIRED.replace('"escape", "converged"', '"converged"'), None,
         "escape_m belongs to the 'escape' endpoint"),
        (PAIRED.replace('pairs = [["so-ddpg", "ddpg"]]\n', ""), None, "needs pairs"),
        (FASTER + "\nendpoints = [\"converged\"]", None, "belong to a 'paired' claim"),
        (PAIRED, 'pairing = "variant"', "pairing must be one of seed"),
    ]:
        with pytest.raises(GridError, match=msg):
            load_grid(str(_grid(tmp_path, claim, top or 'pairing = "seed"')), "quick")
    # pairing is the grid file's own: not a preset's
    p = tmp_path / "g.toml"
    p.write_text(MINI.read_text().replace("[preset.quick]", '[preset.quick]\npairing = "seed"'))
    with pytest.raises(GridError, match="unknown field 'pairing'"):
        load_grid(str(p), "quick")
    # the new fields stay out of every other claim's plan: committed grids keep their hash
    for kind in ("faster", "survival"):
        text = FASTER.replace('"faster"', f'"{kind}"')
        assert not {"endpoints", "escape_m"} & set(
            load_grid(str(_grid(tmp_path, text, seeds=2)), "quick").claims[0].plan())


# -- the report ------------------------------------------------------------------------------
def _write_run(d: Path, algo: str, seed: int, escape_at: int | None, conv_at: int | None,
               frozen_from: int | None = None, n: int = 20) -> None:
    """``n`` episodes, an evaluation every 2 that races 150 m from ``escape_at`` (50 m before)
    and passes (survives, return 40 = R*) from ``conv_at``; from ``frozen_from`` every
    evaluation repeats one trajectory."""
    d.mkdir(parents=True)
    (d / "config.toml").write_text(f'algo = "{algo}"\nseed = {seed}\n\n[ddpg]\n'
                                   f"noise_decay_steps = {DECAY}\n")
    rng = np.random.default_rng(seed)
    eps, evals = [], []
    for i in range(n):
        eps.append({"episode": i, "step": STEPS * (i + 1), "return": float(10 + i + rng.random()),
                    "length": STEPS, "terminated": True, "truncated": False,
                    "gate_activations": 1 if algo.startswith("so-") else 0})
        ep = i + 1
        if ep % 2:
            continue
        ok = conv_at is not None and ep >= conv_at
        same = frozen_from is not None and ep >= frozen_from
        evals.append({"eval": len(evals), "episode": ep, "step": STEPS * ep,
                      "eval_return": 40.0 if ok else (25.0 if same else 20.0 + ep / 100),
                      "eval_length": 40.0 if ok else 33.0, "eval_survived": float(ok),
                      "eval_distance": 150.0 if escape_at is not None and ep >= escape_at
                      else 50.0, "eval_digest": "f00d" if same else f"{algo}-{seed}-{ep}"})
    if algo == "ddpg" and seed == 106:
        # a simulator failure at a long distance never counts as an escape
        evals[-1] |= {"eval_distance": 500.0, "sim_failure": "timeout"}
    (d / "episodes.jsonl").write_text("".join(json.dumps(e) + "\n" for e in eps))
    (d / "evals.jsonl").write_text("".join(json.dumps(e) + "\n" for e in evals))
    (d / "summary.json").write_text(json.dumps({"episodes": n, "updates": 100 * n,
                                                "wall_s": 2.0 * n, "stop_reason": "budget"}))


# seeds 100-107: (escape, convergence) episodes of the arm and of the baseline
ARM_RUNS = {100: (4, 10), 101: (6, 14), 102: (8, None), 103: (2, None), 104: (10, None),
            105: (12, None), 106: (4, None), 107: (None, None)}
BASE_RUNS = {s: (8 if s == 103 else None, None) for s in ARM_RUNS}


def _results(tmp_path: Path, skip: frozenset[tuple[str, int]] = frozenset()) -> Path:
    g = load_grid(str(_grid(tmp_path)), "quick")
    res = tmp_path / "res"
    m = prepare_results(res, [g], "quick")
    assert m["grids"]["mini"]["first_seed"] == 100 and m["grids"]["mini"]["pairing"] == "seed"
    res.mkdir()
    write_manifest(res, m)
    for r in g.runs():
        if (r.variant, r.seed) in skip:
            continue
        so = r.variant == "so-ddpg"
        esc, conv = (ARM_RUNS if so else BASE_RUNS)[r.seed]
        _write_run(res / "runs" / r.run_id, "so-ddpg" if so else "ddpg", r.seed, esc, conv,
                   frozen_from=10 if (not so and r.seed == 101) else None)
    return res


def _row(text: str, start: str) -> list[str]:
    line = next(ln for ln in text.splitlines() if ln.startswith(start))
    return [c.strip() for c in line.strip().strip("|").split("|")]


def test_report_paired_claim(tmp_path: Path) -> None:
    res = _results(tmp_path)
    assert main(["report", str(res), "--reps", "200"]) == 0
    text = (res / "report.md").read_text()
    # escape: both 1 (seed 103), arm only 6, neither 1: b 6, c 0, p 1/64, Holm x2 = 0.03125;
    # converged: arm only 2: p 1/4 -> supported for escape only
    assert ("**Claim 1** (SO-DDPG converges faster than DDPG (InvertedPendulum); mini): "
            "**supported for so-ddpg vs ddpg (escape) only** — so-ddpg vs ddpg, escape: "
            "supported (McNemar b 6, c 0, p 0.0156, adjusted 0.0312); so-ddpg vs ddpg, "
            "converged: not supported (McNemar b 2, c 0, p 0.25, adjusted 0.25)") in text
    assert ("- Claim 1, so-ddpg vs ddpg, escape (an evaluation races ≥ 100 m by H = 20): 8 "
            "pairs: both 1, so-ddpg only 6, ddpg only 0, neither 1; exact McNemar b = 6, c = 0, "
            "one-sided p 0.0156, Holm-adjusted 0.0312: **supported** at alpha 0.05") in text
    assert ("- Claim 1, so-ddpg vs ddpg, converged (by H = 20): 8 pairs: both 0, so-ddpg only "
            "2, ddpg only 0, neither 6; exact McNemar b = 2, c = 0, one-sided p 0.25, "
            "Holm-adjusted 0.25: **not supported** at alpha 0.05") in text
    # secondary: 7 informative pairs, the arm first in each: O - E = 3.5, V = 7/4, chi2 = 7
    sec = next(ln for ln in text.splitlines() if ln.startswith(
        "- Claim 1, so-ddpg vs ddpg, escape (an evaluation races ≥ 100 m by H = 20), secondary"))
    assert "χ² 7, Z 2.65" in sec and "observed − expected +3.50" in sec
    assert "Cox hazard ratio so-ddpg / ddpg (seed strata) not estimable: no finite" in sec
    # the paired table: one row per seed, the arms side by side
    head = _row(text, "| seed | ddpg: escaped |")
    assert head == ["seed", "ddpg: escaped", "ddpg: converged", "ddpg: best eval return",
                    "ddpg: frozen", "ddpg: collapsed", "so-ddpg: escaped", "so-ddpg: converged",
                    "so-ddpg: best eval return", "so-ddpg: frozen", "so-ddpg: collapsed"]
    assert _row(text, "| 100 |") == ["100", "—", "—", "20.2", "—", "—", "4", "10", "40", "—",
                                     "—"]
    assert _row(text, "| 101 |") == ["101", "—", "—", "25", "10", "—", "6", "14", "40", "—",
                                     "—"]
    assert _row(text, "| 103 |")[1] == "8" and _row(text, "| 106 |")[1] == "—"  # sim failure
    assert _row(text, "| 107 |")[6] == "—"
    # the runs table names seeds from 100; the figures per endpoint
    assert re.search(r"\| mini:ddpg \| 100 \| done \|", text)
    for ep in ("escape", "converged"):
        p = res / "figures" / f"mini-km-claim1-{ep}.png"
        assert p.exists() and p.stat().st_size > 5000 and f"figures/{p.name}" in text
    assert not re.search(r"\bnan\b|\binf\b", text, re.IGNORECASE)


def test_paired_claim_waits_for_every_pair(tmp_path: Path) -> None:
    res = _results(tmp_path, skip=frozenset({("ddpg", 107)}))
    assert main(["report", str(res), "--reps", "200"]) == 0
    text = (res / "report.md").read_text()
    assert ("**inconclusive** — the grid is not complete (complete pairs: so-ddpg vs ddpg "
            "7/8); the verdict waits for every planned pair") in text
    line = next(ln for ln in text.splitlines() if ln.startswith("- Claim 1, so-ddpg vs ddpg, "
                                                              "escape (an"))
    assert "7 pairs" in line and line.endswith("interim look, no verdict")
    assert _row(text, "| 107 |")[1:5] == ["missing", "—", "—", "—"]
