"""A run directory's files, by name, and the trainer's counters that its checkpoints carry.

Every module that reads or writes a run directory takes the names from here::

    RUN/config.toml             the run's config (no session deadline)
    RUN/episodes.jsonl          one record per training episode (and per episode cut by a stop)
    RUN/evals.jsonl             one record per evaluation
    RUN/progress.csv            one row per episode, for spreadsheets
    RUN/checkpoints/latest.pkl  agent, replay, RNGs and Progress: an exact resume
    RUN/checkpoints/first-pass.pkl  the agent at its first passing evaluation
    RUN/traces/*.npz            per-step traces (episode-NNNNNN.npz, eval-best.npz)
    RUN/tb/                     TensorBoard scalars, when asked for
    RUN/summary.json            written last: the run is complete
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from sorl.runlog import read_jsonl

CONFIG = Path("config.toml")
EPISODES = Path("episodes.jsonl")
EVALS = Path("evals.jsonl")
PROGRESS_CSV = Path("progress.csv")
SUMMARY = Path("summary.json")
TENSORBOARD = Path("tb")
CHECKPOINTS = Path("checkpoints")
CKPT = CHECKPOINTS / "latest.pkl"
#: The agent at its first passing evaluation (the metric's convergence point), kept apart from
#: CKPT because a run that passes once and then fails trains on: its policy that converged is
#: this one, and the generalisation evaluation needs it.
FIRST_PASS = CHECKPOINTS / "first-pass.pkl"
TRACES = Path("traces")
#: The trace of the run's best evaluation so far (``"policy"`` mode), kept when the run traces
#: episodes.
BEST_EVAL_TRACE = TRACES / "eval-best.npz"


def episode_trace(episode: int) -> Path:
    """The trace file of training episode ``episode``."""
    return TRACES / f"episode-{episode:06d}.npz"


#: stop_reason of a run stopped at ``stop_at_unix``: checkpointed, no summary.json, resumable.
DEADLINE = "deadline"


@dataclasses.dataclass
class Progress:
    """Trainer counters saved with every checkpoint."""

    episode: int = 0
    step: int = 0
    evals: int = 0
    good_evals: int = 0
    eval_lines: int = 0
    wall_s: float = 0.0
    done: bool = False
    stop_reason: str = ""
    # The last evaluation (without per-episode returns): a resumed run's summary keeps it.
    last_eval: dict[str, Any] | None = None
    # Training episodes before the first evaluation that counted toward stop_after_evals.
    first_pass_episode: int | None = None
    # The agent's totals over the run's logged episodes (its layer's ``tally``), for the summary
    # and the status lines.
    totals: dict[str, float] = dataclasses.field(default_factory=dict)
    # The best evaluation return so far, in "policy" mode (its trace is BEST_EVAL_TRACE).
    best_eval: float | None = None
    # Training episode since which the evaluations repeat one trajectory after exploration
    # ended (sorl.diagnostics.frozen_since), or None.
    frozen_episode: int | None = None
    # Training episode since which the evaluations repeat one saturated trajectory, whatever
    # the exploration noise (sorl.diagnostics.collapsed_since), or None.
    collapsed_episode: int | None = None
    # A stop (Ctrl-C, SIGTERM) came during the evaluation due after episode ``episode``: a
    # resumed run does that evaluation first, as a run never stopped did.
    eval_pending: bool = False
    # Records in episodes.jsonl: one per episode, plus one per episode cut by a stop (``cut``),
    # whose index the resumed run plays again. -1: a checkpoint written before cut episodes
    # were logged, where it is ``episode``.
    episode_lines: int = -1


def progress_from(saved: dict[str, Any]) -> Progress:
    """A checkpoint's :class:`Progress`, from today's format or an older one: checkpoints
    written before the agent kept its own totals (2026-12-24) held them as fields of their own,
    which become keys of ``totals`` (nonzero ones: a base agent's were all 0)."""
    known = {f.name for f in dataclasses.fields(Progress)}
    prog = Progress(**{k: v for k, v in saved.items() if k in known})
    if "totals" not in saved:
        prog.totals = {k: v for k, v in saved.items() if k not in known and v}
    return prog


def last_eval_from_log(path: Path) -> dict[str, Any] | None:
    """The last evaluation of a run whose checkpoint predates ``Progress.last_eval``."""
    rows = read_jsonl(path)
    if not rows:
        return None
    r = rows[-1]
    out = {"return": r.get("eval_return"), "length": r.get("eval_length"),
           "survived": r.get("eval_survived")}
    # another evaluation mode's return (eval_return_<mode>); such old logs do not say which of
    # their counts belongs to which mode, so the counts are not carried
    for k, v in r.items():
        if k.startswith("eval_return_") and k != "eval_return_at":
            out[k.removeprefix("eval_")] = v
    return out
