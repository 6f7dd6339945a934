"""Every random stream of a run, derived from its seed here and nowhere else.

A run's streams are numbered: ``BASE`` (the base algorithm: its network init and JAX key, its
noise and replay sampling), ``LAYER`` (a layer on top of it, e.g. the survival layer's D: its
init, minibatches and candidates). Each stream has a JAX key and a NumPy generator of its own,
so that a layer never shifts the base's draws (common random numbers: an SO run whose gate
never fires is the base run, step for step). Episode resets draw from ``episode_seed``, one
stream for training episodes and one for evaluations.

The formulas are those sorl has always used (a run of today repeats one of before): stream 0
is ``PRNGKey(seed)`` and ``PCG64(seed)``, stream k > 0 ``fold_in(PRNGKey(seed), k)`` and
``PCG64(SeedSequence([seed, k]))``.
"""

from __future__ import annotations

import jax
import numpy as np

BASE = 0
LAYER = 1

TRAIN_EPISODES = 0
EVAL_EPISODES = 1


def key(seed: int, stream: int = BASE) -> jax.Array:
    """The JAX key of ``stream``."""
    k = jax.random.PRNGKey(seed)
    return k if stream == BASE else jax.random.fold_in(k, stream)


def rng(seed: int, stream: int = BASE) -> np.random.Generator:
    """The NumPy generator of ``stream``."""
    src = seed if stream == BASE else np.random.SeedSequence([seed, stream])
    return np.random.Generator(np.random.PCG64(src))


def episode_seed(seed: int, episode: int, stream: int = TRAIN_EPISODES) -> int:
    """Reset seed of an episode: a function of (seed, episode), so a resumed run sees the same."""
    return int(np.random.SeedSequence([seed, stream, episode]).generate_state(1)[0])
