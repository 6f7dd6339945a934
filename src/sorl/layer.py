"""What a layer adds to a base algorithm, and the empty layer (:class:`Layer`) of the base
agents.

An :class:`sorl.agent.Agent` is a base algorithm composed with one layer. The layer's device
part (:class:`sorl.step.LayerCore`) rides in the agent's compiled calls; its host part, a
subclass of :class:`Layer`, decides from a step's output what is executed, learns from the
episodes, and names what the loop and the records show of it: its evaluation modes, its
columns, its totals. The loop iterates over those names and knows no layer by name.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any, NamedTuple, Protocol

import numpy as np

from sorl.step import NO_LAYER, Carry, LayerCore, Step, StepOut


class Act(NamedTuple):
    """One exploring step, as the agent chose it: everything the step decided travels here,
    from :meth:`Agent.explore` to :meth:`Agent.observe` and the loop's records."""

    action: np.ndarray  # executed, normalised
    proposed: np.ndarray  # the base policy's (noise included), in the box
    raw: np.ndarray  # the proposal before its clip to the box
    facts: Mapping[str, Any]  # the layer's per-step facts (the gate's: fired, danger)


class Host(Protocol):
    """What a layer may use of the agent that carries it (:class:`sorl.agent.Agent`)."""

    carry: Carry
    step: Step

    def to_env(self, a: np.ndarray) -> np.ndarray: ...
    def to_norm(self, a: np.ndarray) -> np.ndarray: ...


class Policy(Protocol):
    """A policy as an evaluation runs it (:class:`sorl.agent.EvalPolicy`)."""

    def reset(self) -> None: ...
    def act(self, obs: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]: ...
    def reward(self, r: float) -> None: ...
    def stats(self) -> dict[str, float]: ...


class Layer:
    """The empty layer: the base algorithm alone. Subclasses override what they add."""

    #: key of the layer's part of a checkpoint's agent state ("" : none)
    name = ""
    #: the layer's device part
    core: LayerCore = NO_LAYER
    #: evaluation modes the layer adds beside ``"policy"`` (:meth:`eval_policy`)
    eval_modes: tuple[str, ...] = ()
    #: keys of the layer's per-episode record that ``progress.csv`` shows, before the losses
    episode_columns: tuple[str, ...] = ()
    #: the layer's loss in the episode record and ``progress.csv`` (after the base's losses)
    loss_columns: tuple[str, ...] = ()
    #: per-step trace columns from :attr:`Act.facts`, with the value of a step without one
    step_columns: Mapping[str, float] = MappingProxyType({})
    #: the layer's updates per environment step
    updates_per_step = 0

    def init(self, seed: int) -> tuple[Any, Any]:
        """(the layer's device state, its key) for a run of ``seed``."""
        return None, None

    def start(self, host: Host, env: Any) -> None:
        """A new run begins on ``env`` (not a resumed one): what comes before the first step."""

    def inputs(self) -> Any:
        """The layer's host inputs of the next exploring step."""
        return ()

    def decide(self, out: StepOut, obs: np.ndarray) -> Act:
        """The step's executed action from the compiled step's output."""
        return Act(out.action, out.action, out.raw, {})

    def stored(self, act: Act) -> np.ndarray | None:
        """The action the replay stores for ``act`` when the layer overrides the base's rule
        (None: the base's rule on :meth:`pair`)."""
        return None

    def pair(self, act: Act) -> np.ndarray:
        """The action the step's transition is learnt under."""
        return act.action

    def observe(self, obs: np.ndarray, act: Act, reward: float, next_obs: np.ndarray,
                terminated: bool) -> None:  # fmt: skip
        """A step was taken."""

    def batch(self) -> Any:
        """The layer's next minibatch for its update, or None while it has nothing to learn."""
        return None

    def probe_batch(self) -> Any:
        """A minibatch of :meth:`batch`'s shapes, drawing nothing (XLA's cost analysis)."""
        return None

    def begin_episode(self) -> None:
        pass

    def end_episode(self, terminated: bool, truncated: bool,
                    info: dict[str, Any]) -> dict[str, Any]:  # fmt: skip
        """Close the episode; what its record adds."""
        return {}

    def learned(self, loss: Any) -> None:
        """The loss of the layer's last update (a device scalar)."""

    def losses(self) -> dict[str, float]:
        return {}

    # -- what the loop, the monitor and the records show --------------------------------------
    def tally(self, totals: dict[str, float], rec: Mapping[str, Any]) -> None:
        """Add episode record ``rec`` to the run's ``totals`` (checkpointed with the progress)."""

    def run_stats(self, totals: Mapping[str, float]) -> dict[str, Any]:
        """What a run's summary adds, from its totals."""
        return {}

    def status(self, rec: Mapping[str, Any], totals: Mapping[str, float], short: bool) -> list[str]:
        """Parts of a status line after episode ``rec``; ``short``: beside a progress bar."""
        return []

    def since_eval(self) -> dict[str, Any]:
        """What an evaluation's record adds from the training episodes since the last one."""
        return {}

    def eval_policy(self, agent: Host, mode: str) -> Policy:
        raise KeyError(mode)

    # -- persistence ---------------------------------------------------------------------------
    def state_dict(self, state: Any, key: Any) -> dict[str, Any]:
        return {}

    def load_state_dict(self, d: Mapping[str, Any], like: Any) -> tuple[Any, Any]:
        """(device state, key) restored from ``d``; ``like``: the state of the same shapes."""
        return None, None
