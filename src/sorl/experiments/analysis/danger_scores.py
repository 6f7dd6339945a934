"""D scored from a run directory's traces: each traced training episode paired with its record in
``episodes.jsonl`` (:mod:`sorl.survival.scoring` scores them)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sorl.runlog import read_jsonl
from sorl.survival.scoring import KS, EpisodeSignal, score
from sorl.training import records


def _trace_index(p: Path) -> int | None:
    try:
        return int(p.stem.split("-", 1)[1])
    except (IndexError, ValueError):
        return None


def signals_from_run(run_dir: Path) -> list[EpisodeSignal]:
    """The run's traced training episodes (``traces/episode-NNNNNN.npz``, not ``eval-best``),
    each paired with its record in ``episodes.jsonl``; early = terminated without a
    ``sim_failure`` or ``cut``. Records cut by a stop are not paired; one cut by the step budget
    is an episode that did not end early. In episode order."""
    run_dir = Path(run_dir)
    recs: dict[int, dict[str, Any]] = {}
    for r in read_jsonl(run_dir / records.EPISODES):
        # An episode cut by a stop (cut "stop", or true) is played again under its index by the
        # resumed run, whose record is the one its trace belongs to; one cut by the step budget
        # ("budget") happened once and is censored. Of several records of one index the last
        # is the one the run kept.
        cut = r.get("cut")
        if (cut and cut != "budget") or "episode" not in r:
            continue
        recs[int(r["episode"])] = r
    out = []
    for p in sorted((run_dir / records.TRACES).glob("episode-*.npz")):
        i = _trace_index(p)
        rec = recs.get(i) if i is not None else None
        if rec is None:
            continue  # no record to say how the episode ended
        with np.load(p) as z:
            t = {k: np.asarray(z[k]) for k in ("danger", "fired", "raced", "speed")
                 if k in z.files}  # fmt: skip
        if "danger" not in t or "fired" not in t:
            continue
        n = len(t["danger"])
        # A length that differs from the record's means the trace is not of the recorded run
        # of that episode (e.g. one left from an attempt a resume cut back and re-ran): its
        # steps to the end would be wrong, so the pair is not trusted.
        if n != int(rec.get("length", -1)):
            continue
        early = bool(rec.get("terminated")) and not rec.get("sim_failure") and not rec.get("cut")
        at = rec.get("end_from_start")
        out.append(EpisodeSignal(
            danger=t["danger"].astype(np.float64), fired=t["fired"].astype(np.float64) > 0.5,
            early=early, raced=t.get("raced"), speed=t.get("speed"),
            end_at=None if at is None else float(at), cause=rec.get("termination")))  # fmt: skip
    return out


def score_run(run_dir: Path, ks: Sequence[int] = KS) -> dict[str, Any]:
    """:func:`score` of :func:`signals_from_run`."""
    return score(signals_from_run(run_dir), ks)
