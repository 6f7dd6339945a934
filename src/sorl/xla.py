"""How sorl compiles the calls that consume their inputs.

A donated argument lets XLA write the call's result into the argument's buffers. XLA's default
copy insertion on the CPU still copies a donated parameter that several kernels read before the
one that overwrites it: a training update copied four of its online weight matrices (2.2 MB) on
every call, about 5% of the call (docs/speed.md). Its region analysis sees that the reads come
first and drops the copies. The results are the same bits (``tests/test_xla.py``); only the
buffers they pass through differ.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax

#: compile options of every donating call (an XLA CPU debug option; other backends ignore it)
IN_PLACE: dict[str, Any] = {"xla_cpu_copy_insertion_use_region_analysis": True}


def donating_jit(fn: Callable[..., Any], donate_argnums: int | Sequence[int]) -> Any:
    """``jax.jit(fn, donate_argnums=...)``, compiled without copies of the donated buffers."""
    return jax.jit(fn, donate_argnums=donate_argnums, compiler_options=IN_PLACE)
