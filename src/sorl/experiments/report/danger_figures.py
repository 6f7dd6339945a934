"""How well the survival layer's danger D predicts crashes (PNG): its reliability against the
fraction of steps that end early within 50 steps, and how far ahead its alarm warned of each
crash (sorl.survival.scoring)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sorl.experiments.report.figures import _COLOURS, _plt, _save
from sorl.survival import scoring

#: The horizon of the reliability panel: a crash within 1 s at 50 steps/s.
REL_K = 50


def fig_danger(name: str, arms: dict[str, list[scoring.EpisodeSignal]],
               out_dir: Path) -> Path | None:  # fmt: skip
    """Two panels per figure, one line per arm: mean D per bin of D against the fraction of
    those steps that end early within ``REL_K`` steps (diagonal: a calibrated D), and the lead
    times in steps of the warned crashes (line at 100 steps = 2 s). ``out_dir/NAME-danger.png``;
    None when no arm has a D."""
    blind = [a for a, eps in arms.items() if not any(e.rated for e in eps)]
    arms = {a: eps for a, eps in arms.items() if a not in blind}
    if not arms:
        return None
    plt = _plt()
    fig, (rel, hist) = plt.subplots(1, 2, figsize=(11.0, 4.4), dpi=110)
    rel.plot([0, 1], [0, 1], color="k", ls="--", lw=0.8, label="calibrated")
    bins = np.arange(0, scoring.FAR_STEPS + 5, 5)
    for i, (arm, eps) in enumerate(arms.items()):
        c = _COLOURS[i % len(_COLOURS)]
        d = np.concatenate([np.asarray(e.danger, np.float64) for e in eps])
        y = np.concatenate([scoring.targets(e.n, e.early, REL_K) for e in eps])
        rows = [b for b in scoring.reliability(d, y) if b["n"]]
        s = scoring.score(eps, ks=(REL_K,))
        auc = s[f"auroc_k{REL_K}"]
        rel.plot([b["mean_d"] for b in rows], [b["frac_pos"] for b in rows], color=c,
                 marker="o", ms=4, lw=1.4,
                 label=f"{arm} (AUROC {auc:.3f})" if auc is not None else arm)  # fmt: skip
        for b in rows:  # the steps behind each point: sparse bins wander
            rel.annotate(f"{b['n']}", (b["mean_d"], b["frac_pos"]), fontsize=6, color=c,
                         xytext=(3, -9), textcoords="offset points")
        ls = scoring.leads(eps)
        warned = np.asarray([x["lead_steps"] for x in ls if not x["missed"]], np.float64)
        missed = len(ls) - warned.size
        hist.hist(warned, bins=bins, histtype="step", color=c, lw=1.4,
                  label=f"{arm}: {warned.size} warned, {missed} missed")
    rel.set_xlim(0, 1)
    rel.set_ylim(0, 1)
    rel.set_xlabel("mean D in bin")
    rel.set_ylabel(f"fraction of steps ending early within {REL_K}")
    rel.set_title(f"{name}: reliability of D (10 bins; censored tails left out)", fontsize=9)
    rel.grid(alpha=0.3)
    rel.legend(fontsize=8, loc="upper left")
    hist.axvline(scoring.WARN_AHEAD, color="k", ls=":", lw=0.9, label="100 steps = 2 s")
    hist.set_xlim(0, scoring.FAR_STEPS)
    hist.set_xlabel(f"lead: steps from the alarm's onset to the crash (last {scoring.FAR_STEPS})")
    hist.set_ylabel("crashes")
    hist.set_title(f"{name}: warning lead time of the early ends", fontsize=9)
    hist.grid(alpha=0.3)
    hist.legend(fontsize=8, loc="upper right")
    if blind:
        fig.suptitle(f"no D (left out): {', '.join(blind)}", fontsize=8)
    return _save(fig, Path(out_dir) / f"{name}-danger.png")
