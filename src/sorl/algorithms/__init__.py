"""Base algorithms (DDPG, TD3, SAC) as pure functional JAX, each in a module of its own that
registers its config class (:func:`sorl.algorithms.base.register`).

Adding an algorithm is one new module here: a config class derived from
:class:`~sorl.algorithms.base.OffPolicyConfig`, decorated with ``@register("name")``, whose
``build`` returns the :class:`~sorl.algorithms.base.Algorithm`; the ``--name.`` options, the
config's ``[name]`` section and ``so-name`` follow from the registry (docs/design.md).
"""

from __future__ import annotations

import importlib
import pkgutil

from sorl.algorithms.base import REGISTRY, Algorithm, OffPolicyConfig, register

#: The modules that register the built-in algorithms, in the order the options list them; any
#: other module of this package registers after them (alphabetically).
_BUILT_IN = ("ddpg", "td3", "sac")

for _name in (*_BUILT_IN, *sorted(m.name for m in pkgutil.iter_modules(__path__)
                                   if m.name not in (*_BUILT_IN, "base"))):  # fmt: skip
    importlib.import_module(f"{__name__}.{_name}")

#: The registered base algorithms' names.
ALGORITHMS: tuple[str, ...] = tuple(REGISTRY)


def config_class(name: str) -> type[OffPolicyConfig]:
    """The config class of base algorithm ``name`` (KeyError if none is registered)."""
    return REGISTRY[name]


__all__ = ["ALGORITHMS", "Algorithm", "OffPolicyConfig", "config_class", "register"]
