import json
import math
from pathlib import Path

import numpy as np
import pytest

from sorl.experiments.analysis import danger_scores
from sorl.experiments.report.danger_figures import fig_danger
from sorl.survival import scoring
from sorl.survival.scoring import EpisodeSignal

RUNS = Path(__file__).resolve().parents[1] / "docs" / "results" / "mechanism" / "runs"
NAN = math.nan


def _crash() -> EpisodeSignal:
    # 5 steps, ended early; steps to the end 5 4 3 2 1
    return EpisodeSignal(danger=np.array([NAN, 0.1, 0.4, 0.8, 0.9]),
                         fired=np.array([0, 0, 0, 1, 1], bool), early=True,
                         raced=np.array([0.0, 10.0, 20.0, 30.0, 40.0]),
                         speed=np.array([50.0, 60.0, 70.0, 80.0, 90.0]))


def _time_limit() -> EpisodeSignal:
    # 4 steps, reached the time limit; its last two steps are censored at k = 2, and their high
    # D would lower the AUROC were they counted as negatives
    return EpisodeSignal(danger=np.array([NAN, 0.8, 0.95, 0.99]),
                         fired=np.zeros(4, bool), early=False)


def test_targets_and_censoring():
    np.testing.assert_array_equal(scoring.targets(5, True, 2), [0, 0, 0, 1, 1])
    np.testing.assert_array_equal(scoring.targets(4, False, 2), [0, 0, NAN, NAN])
    np.testing.assert_array_equal(scoring.targets(3, True, 10), [1, 1, 1])
    assert np.isnan(scoring.targets(3, False, 10)).all()


def test_hand_made_auroc_brier_lead():
    s = scoring.score([_crash(), _time_limit()], ks=(2,))
    # rated pairs at k = 2: crash (0.1,0) (0.4,0) (0.8,1) (0.9,1); time limit (0.8,0) only
    # positives {0.8, 0.9}, negatives {0.1, 0.4, 0.8}: 0.9 beats 3, 0.8 beats 2 and ties 1
    assert s["auroc_k2"] == pytest.approx(5.5 / 6)
    # (0.01 + 0.16 + 0.04 + 0.01 + 0.64) / 5
    assert s["brier_k2"] == pytest.approx(0.172)
    assert s["positives_k2"] == 2
    assert (s["steps"], s["rated_steps"], s["episodes"], s["early_episodes"]) == (9, 7, 2, 1)
    # first alarm at t = 3 of 5: 2 steps, 40 - 30 = 10 m, at 80 km/h
    assert (s["warned"], s["missed"], s["warned_100"]) == (1, 0, 0)
    assert s["lead_steps_median"] == 2 and s["lead_steps_q25"] == 2
    assert s["lead_m_median"] == pytest.approx(10.0)
    assert s["lead_speed_median"] == pytest.approx(80.0)
    assert s["false_alarm_rate"] == 0.0 and s["far_steps"] == scoring.FAR_STEPS
    json.dumps(s, allow_nan=False)
    c = _crash()
    d = scoring.lead(c.fired, c.n, c.raced, c.speed)
    assert d == {"lead_steps": 2, "lead_m": 10.0, "speed": 80.0, "onset": 3, "missed": False}
    d = scoring.lead(c.fired, c.n, c.raced, c.speed, horizon=1)  # only the last step counts
    assert d is not None and (d["lead_steps"], d["lead_m"], d["onset"]) == (1, 0.0, 4)
    d = scoring.lead(c.fired, c.n)
    assert d is not None and math.isnan(d["lead_m"]) and math.isnan(d["speed"])


def test_nan_steps_left_out():
    s = np.array([NAN, 0.2, 0.7, NAN, 0.6])
    y = np.array([1.0, 0.0, 1.0, 0.0, 0.0])
    # kept: (0.2,0) (0.7,1) (0.6,0): the positive beats both
    assert scoring.auroc(s, y) == 1.0
    assert scoring.brier(s, y) == pytest.approx((0.04 + 0.09 + 0.36) / 3)
    # the one positive has D NaN: no positive left
    assert math.isnan(scoring.auroc(s, np.array([0.0, 0.0, NAN, 1.0, 0.0])))
    assert math.isnan(scoring.brier([NAN], [1.0]))


def test_auroc_ties_and_empty_class():
    assert scoring.auroc([0.5, 0.5, 0.5], [1, 0, 0]) == 0.5
    assert scoring.auroc([1.0, 1.0, 0.0, 0.0], [1, 0, 1, 0]) == 0.5
    # 0.3 vs {0.3 tie, 0.1 win}, 0.2 vs {0.3 loss, 0.1 win}: (1.5 + 1) / 4
    assert scoring.auroc([0.3, 0.2, 0.3, 0.1], [1, 1, 0, 0]) == pytest.approx(0.625)
    assert math.isnan(scoring.auroc([0.1, 0.2], [1, 1]))
    assert math.isnan(scoring.auroc([], []))
    rng = np.random.default_rng(0)
    sc = rng.integers(0, 5, 300) / 4.0
    lab = rng.integers(0, 2, 300)
    p, n = sc[lab == 1], sc[lab == 0]
    pairs = (p[:, None] > n[None, :]).sum() + 0.5 * (p[:, None] == n[None, :]).sum()
    assert scoring.auroc(sc, lab) == pytest.approx(pairs / (p.size * n.size))


def test_reliability_bins():
    rows = scoring.reliability([0.05, 0.15, 0.95, 1.0, NAN], [0, 1, 1, 0, 1], bins=2)
    assert [(r["lo"], r["hi"], r["n"]) for r in rows] == [(0.0, 0.5, 2), (0.5, 1.0, 2)]
    assert rows[0]["mean_d"] == pytest.approx(0.1) and rows[0]["frac_pos"] == 0.5
    assert rows[1]["mean_d"] == pytest.approx(0.975) and rows[1]["frac_pos"] == 0.5
    assert math.isnan(scoring.reliability([0.1], [1], bins=2)[1]["mean_d"])


def test_missed_crash_and_false_alarm_rate():
    # 200 steps, one alarm at t = 10 (190 steps before the end): no warning, a false alarm
    f = np.zeros(200, bool)
    f[10] = True
    d = scoring.lead(f, 200, np.arange(200.0), np.full(200, 90.0))
    assert d is not None and d["missed"] and d["lead_steps"] == 0 and d["onset"] is None
    assert math.isnan(d["lead_m"]) and math.isnan(d["speed"])
    # crash of 160 steps: alarms at t = 0 (D NaN: left out), 5 and 9 (155, 151 steps before the
    # end: false) and 10, 100 (150 steps and fewer: warnings)
    dc = np.full(160, 0.5)
    dc[0] = NAN
    fc = np.zeros(160, bool)
    fc[[0, 5, 9, 10, 100]] = True
    crash = EpisodeSignal(danger=dc, fired=fc, early=True)
    # time limit of 4 steps, alarm on its (censored) last step: still a false alarm
    tl = EpisodeSignal(danger=np.array([NAN, 0.1, 0.2, 0.3]),
                       fired=np.array([0, 0, 0, 1], bool), early=False)
    missed = EpisodeSignal(danger=np.full(200, 0.5), fired=f, early=True)
    assert scoring.false_alarms(crash) == (2, 9)
    assert scoring.false_alarms(tl) == (1, 3)
    assert scoring.false_alarms(missed) == (1, 50)
    s = scoring.score([crash, tl, missed])
    assert s["false_alarm_rate"] == pytest.approx((2 + 1 + 1) / (9 + 3 + 50))
    assert (s["warned"], s["missed"], s["warned_100"]) == (1, 1, 1)
    assert s["lead_steps_median"] == 150  # over the warned crash only
    ls = scoring.leads([crash, tl, missed])
    assert [(x["index"], x["lead_steps"], x["missed"]) for x in ls] == [(0, 150, False),
                                                                         (2, 0, True)]


def _write_run(tmp: Path, recs: list[dict], traces: dict[int, int]) -> Path:
    (tmp / "traces").mkdir(parents=True)
    (tmp / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    for ep, n in traces.items():
        d = np.linspace(0.0, 1.0, n)
        d[0] = NAN
        np.savez(tmp / "traces" / f"episode-{ep:06d}.npz", danger=d, fired=np.zeros(n),
                 raced=np.arange(n, dtype=float), speed=np.full(n, 100.0), reward=np.ones(n))
    np.savez(tmp / "traces" / "eval-best.npz", danger=np.zeros(3), fired=np.zeros(3))
    return tmp


def test_signals_from_run_pairing(tmp_path):
    recs = [{"episode": 0, "length": 5, "terminated": True, "truncated": False,
             "termination": "off_track", "end_from_start": 960.5},
            {"episode": 1, "length": 6, "terminated": True, "truncated": False,
             "sim_failure": "no_reply"},
            {"episode": 2, "length": 7, "terminated": False, "truncated": True},
            {"episode": 3, "length": 9, "terminated": True, "truncated": False},
            {"episode": 4, "length": 4, "terminated": True, "truncated": False, "cut": True},
            {"episode": 6, "length": 2, "terminated": False, "truncated": False, "cut": "stop"},
            {"episode": 6, "length": 9, "terminated": True, "truncated": False},
            {"episode": 7, "length": 3, "terminated": False, "truncated": False, "cut": "budget"}]
    # 3: length differs from its record; 4: only a cut record; 5: no record; 6: cut by a stop,
    # then played again to a crash; 7: ended by the step budget (censored, not early)
    run = _write_run(tmp_path, recs, {0: 5, 1: 6, 2: 7, 3: 8, 4: 4, 5: 3, 6: 9, 7: 3})
    sig = danger_scores.signals_from_run(run)
    assert [(e.n, e.early) for e in sig] == [(5, True), (6, False), (7, False), (9, True),
                                             (3, False)]
    assert sig[0].raced is not None and sig[0].fired.dtype == bool
    assert (sig[0].end_at, sig[0].cause) == (960.5, "off_track")
    assert (sig[1].end_at, sig[1].cause) == (None, None)


CORNERS = [(931.0, 1026.0, 60.0, "left"), (1076.0, 1222.0, 60.0, "left")]


def test_a_crash_belongs_to_the_corner_it_ended_in_or_just_after():
    from sorl.experiments.report.safety_tables import corner_of

    assert [corner_of(x, CORNERS) for x in (931.0, 1000.0, 1026.0, 1060.0, 1076.0, 1100.0,
                                            1272.5, 900.0, None, NAN)] == [
        0, 0, 0, 0, 1, 1, None, None, None, None]  # 1076: in the second, not past the first
    last = [(1874.0, 2058.0, 70.0, "left")]  # ends on the start line of a 2058 m track
    assert [corner_of(x, last, 2058.0) for x in (2000.0, 10.0, 60.0)] == [0, 0, None]
    assert corner_of(10.0, last) is None  # without the length no exit runs across the line


def test_the_corner_table_counts_warnings_per_cause_and_corner():
    from sorl.experiments.report.safety_tables import corner_lead_table

    def crash(at: float, cause: str, on_from: int | None) -> EpisodeSignal:
        fired = np.zeros(200, bool)
        if on_from is not None:
            fired[on_from:] = True
        return EpisodeSignal(danger=np.full(200, 0.5), fired=fired, early=True,
                             raced=np.arange(200.0), end_at=at, cause=cause)

    sigs = [crash(990.0, "off_track", 80), crash(1040.0, "off_track", 180),
            crash(1010.0, "off_track", None), crash(1957.0, "stuck", None),
            EpisodeSignal(danger=np.full(5, 0.9), fired=np.ones(5, bool), early=False)]
    rows = corner_lead_table({"arm": scoring.leads(sigs)}, CORNERS)
    body = [r for r in rows if r.startswith("| arm")]
    # warned 120 steps (119 m) and 20 steps (19 m) ahead; one missed; the stuck one elsewhere
    assert body == ["| arm | off_track | L60 at 931-1026 m | 3 | 2 | 1 | 70 | 69 |",
                    "| arm | stuck | elsewhere or unknown | 1 | 0 | 0 | — | — |"]


def test_real_runs():
    so = sorted(RUNS.glob("so-ddpg-paper-a-gaussian-s1*"))
    dd = sorted(RUNS.glob("ddpg-paper-a-s1*"))
    if not so or not dd:
        pytest.skip("committed mechanism runs not present")
    s = danger_scores.score_run(so[0])
    json.dumps(s, allow_nan=False)
    assert s["steps"] > 0 and s["early_episodes"] > 0
    for k in scoring.KS:
        assert 0.0 <= s[f"auroc_k{k}"] <= 1.0
        assert math.isfinite(s[f"brier_k{k}"]) and s[f"positives_k{k}"] > 0
    assert 0.0 <= s["false_alarm_rate"] <= 1.0
    assert s["warned"] + s["missed"] <= s["early_episodes"]
    b = danger_scores.score_run(dd[0])
    assert b["steps"] > 0 and b["rated_steps"] == 0
    for key in ("auroc_k50", "brier_k50", "warned", "lead_steps_median", "false_alarm_rate"):
        assert b[key] is None


def test_fig_danger(tmp_path):
    crash, tl = _crash(), _time_limit()
    none = EpisodeSignal(danger=np.full(5, NAN), fired=np.zeros(5, bool), early=True)
    p = fig_danger("hand", {"so": [crash, tl], "base": [none]}, tmp_path)
    assert p == tmp_path / "hand-danger.png" and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert fig_danger("none", {"base": [none]}, tmp_path) is None


def test_operating_points_read_the_alarm_off_d_at_each_threshold():
    # a 300-step crash whose D rises linearly from 0 (step 0) to 1 (its last step), beside a
    # survived 300-step episode at D = 0.3 throughout: D > 0.2 warns 240 steps ahead but only
    # within the last 150 counts (lead 150) and alarms on every far step of the survivor
    ramp = np.linspace(0.0, 1.0, 300)
    ramp[0] = NAN
    eps = [EpisodeSignal(danger=ramp, fired=np.zeros(300, bool), early=True),
           EpisodeSignal(danger=np.full(300, 0.3), fired=np.zeros(300, bool), early=False)]
    pts = {p["tau"]: p for p in scoring.operating_points(eps, (0.2, 0.5, 0.9))}
    assert pts[0.2]["warned"] == 1 and pts[0.2]["lead_steps_median"] == 150
    assert pts[0.2]["warned_100"] == 1
    # far steps: the survivor's 300 (all alarms at 0.2) and the crash's first 150 rated steps
    # (steps 1-149 rated; D = t / 299 > 0.2 from step 60: 90 of them)
    assert pts[0.2]["false_alarm_rate"] == pytest.approx((300 + 90) / (300 + 149))
    t = int(np.flatnonzero(ramp > 0.5)[0])
    assert pts[0.5]["lead_steps_median"] == 300 - t and pts[0.5]["warned_100"] == 1
    assert pts[0.5]["false_alarm_rate"] == 0.0
    assert pts[0.9]["lead_steps_median"] == 300 - int(np.flatnonzero(ramp > 0.9)[0]) < 100
    assert pts[0.9]["warned_100"] == 0
    assert eps[0].fired.sum() == 0  # the recorded alarm is left as it was
