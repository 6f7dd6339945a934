"""Figures a person would rather look at than read: learning curves of a run directory."""

from __future__ import annotations

from pathlib import Path

from sorl.runlog import read_jsonl


def learning_curve(run_dir: str | Path) -> Path:
    """Episode returns (and evaluation returns) against environment steps, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rd = Path(run_dir)
    eps = read_jsonl(rd / "episodes.jsonl")
    evs = read_jsonl(rd / "evals.jsonl")
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    if eps:
        ax.plot(
            [e["step"] for e in eps],
            [e["return"] for e in eps],
            lw=0.8,
            alpha=0.6,
            label="training episode return",
        )
    if evs:
        ax.plot(
            [e["step"] for e in evs],
            [e["eval_return"] for e in evs],
            "o-",
            ms=3,
            label="evaluation (no noise, no gate)",
        )
        if "eval_return_gated" in evs[0]:
            ax.plot(
                [e["step"] for e in evs],
                [e["eval_return_gated"] for e in evs],
                "s--",
                ms=3,
                label="evaluation through the gate",
            )
    ax.set_xlabel("environment steps")
    ax.set_ylabel("return")
    ax.set_title(rd.name)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    out = rd / "learning_curve.png"
    tmp = rd / ".learning_curve.png.tmp"
    fig.savefig(tmp, format="png")
    plt.close(fig)
    tmp.replace(out)
    return out
