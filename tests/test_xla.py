"""Donating calls compile without copies of the buffers they consume, and compute the same bits as
the default compilation."""

from __future__ import annotations

import re

import jax
import numpy as np
import pytest

import sorl.xla
from sorl.config import TrainConfig, from_dict, validate
from tests.test_fused_step import _run


def _entry_copies(hlo: str) -> list[str]:
    """The operands of the copies in a compiled module's entry computation."""
    entry = hlo[hlo.index("\nENTRY"):]
    return re.findall(r"= \S+ copy\((%[^)]+)\)", entry)


def test_an_update_copies_none_of_the_state_it_consumes() -> None:
    # The lineage critic of the confirmatory grid, TORCS's shapes, nets cut down for speed.
    cfg = validate(from_dict(TrainConfig, {
        "algo": "ddpg", "ddpg": {"critic": "lineage", "actor_hidden": [64, 128],
                                 "critic_hidden": [64, 128], "batch_size": 8}}))
    al = cfg.algo_config.build(29, 3)
    st = al.init(jax.random.PRNGKey(0))
    rng = np.random.default_rng(0)
    batch = {"obs": rng.standard_normal((8, 29)).astype(np.float32),
             "act": rng.uniform(-1, 1, (8, 3)).astype(np.float32),
             "rew": rng.standard_normal(8).astype(np.float32),
             "next_obs": rng.standard_normal((8, 29)).astype(np.float32),
             "done": np.zeros(8, np.float32)}
    hlo = sorl.xla.donating_jit(al.update, (0,)).lower(st, batch, jax.random.PRNGKey(1))
    copied = [c for c in _entry_copies(hlo.compile().as_text()) if "state" in c]
    assert copied == [], f"the update copies donated state: {copied}"


def _trained(algo: str, in_place: bool, monkeypatch: pytest.MonkeyPatch) -> list[np.ndarray]:
    """Every action and numeric state leaf of a short run, compiled with or without the option."""
    monkeypatch.setattr(sorl.xla, "IN_PLACE", sorl.xla.IN_PLACE if in_place else {})
    actions, agent, _ = _run(algo, fused=True, steps=300)
    leaves = [np.asarray(x) for x in jax.tree.leaves(agent.state_dict())]
    return [np.stack(actions), *(x for x in leaves if x.dtype != object)]


@pytest.mark.parametrize("algo", ["ddpg", "so-ddpg", "so-sac"])
def test_in_place_compilation_computes_the_same_bits(
        algo: str, monkeypatch: pytest.MonkeyPatch) -> None:
    got = _trained(algo, True, monkeypatch)
    want = _trained(algo, False, monkeypatch)
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert g.dtype == w.dtype and g.shape == w.shape
        assert g.tobytes() == w.tobytes()
