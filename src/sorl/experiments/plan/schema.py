"""The grid file's schema: the fields a grid file, a preset, a recipe, a variant and a claim
may hold, with their types, and the checks that name a bad one (:class:`GridError`)."""

from __future__ import annotations

from typing import Any

from sorl.errors import SorlError


class GridError(SorlError, ValueError):
    """A grid file is missing, malformed, or has an unknown field or a bad value."""


# Top-level keys a grid file (and a preset, except name/variant/claim/preset) may hold.
TOP = {
    "name": str,
    "title": str,
    "include": str,
    "in_all": bool,
    "env": str,
    "env_kwargs": dict,
    "seeds": int,
    "first_seed": int,
    "pairing": str,
    "code": str,
    "episodes": int,
    "eval_every": int,
    "eval_episodes": int,
    "confirm_evals": int,
    "trace_every": int,
    "checkpoint_every": int,
    "generalise": list,
    "target": (dict, float, int),
    "target_at": dict,
    "settings": dict,
    "variant": list,
    "claim": list,
    "preset": dict,
}
# ``pairing`` belongs with the claims that use it: the grid file's own, not a preset's or a
# recipe's.
PRESET_KEYS = set(TOP) - {"name", "variant", "claim", "preset", "title", "include", "in_all",
                            "pairing"}
# What a recipe (an included file) may hold: the shared setting, not what names a grid.
RECIPE_KEYS = set(TOP) - {"name", "title", "variant", "claim", "in_all", "pairing", "code"}
VARIANT_KEYS = {"name", "algo", "reward", "settings", "label", "include"}
CLAIM_KEYS = {"id", "text", "kind", "pairs", "variants", "baseline", "alpha", "correction",
               "endpoints", "escape_m"}
CLAIM_KINDS = ("faster", "insensitive", "survival", "paired")
CORRECTIONS = ("holm", "none")
#: How the arms of a grid are paired (``pairing``): "seed", the runs of one seed (their random
#: streams are shared, docs/survival.md) form a pair.
PAIRINGS = ("seed",)
#: The endpoints a ``paired`` claim may test (docs/metrics.md, "Paired design").
PAIRED_ENDPOINTS = ("escape", "converged")
# Claim kinds whose verdict rule (alpha, correction) is fixed in the grid file.
RULED = ("survival", "paired")
# Settings the grid structure owns: giving them in [settings] would silently fight the grid.
OWNED = {
    "algo", "env", "env_kwargs", "seed", "episodes", "steps", "run_dir", "eval_every",
    "eval_episodes", "stop_after_evals", "stop_return", "trace_every", "checkpoint_every",
    "progress", "tensorboard", "log_every_s", "stop_at_unix",
}  # fmt: skip


def check_type(where: str, key: str, value: Any, tp: Any) -> None:
    tps = tp if isinstance(tp, tuple) else (tp,)
    ok = isinstance(value, tps) and not (isinstance(value, bool) and bool not in tps)
    if not ok:
        names = " or ".join(t.__name__ for t in tps)
        raise GridError(f"{where}: {key} must be {names}, got {value!r}")


def check_keys(where: str, data: dict[str, Any], known: set[str]) -> None:
    for k in data:
        if k not in known:
            raise GridError(f"{where}: unknown field {k!r}; known: {', '.join(sorted(known))}")
