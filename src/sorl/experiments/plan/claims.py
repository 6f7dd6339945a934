"""A grid's claims: the paper's statements its runs test (``[[claim]]``), each checked strictly
against the grid's variants and pairing; a bad field is a :class:`GridError` naming it."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from sorl.experiments.plan.schema import (
    CLAIM_KEYS,
    CLAIM_KINDS,
    CORRECTIONS,
    PAIRED_ENDPOINTS,
    PAIRINGS,
    RULED,
    GridError,
    check_keys,
)


@dataclass(frozen=True)
class Claim:
    """A claim of the paper and the comparison that tests it."""

    id: int
    text: str
    kind: str  # "faster": every (so, base) pair; "insensitive": variants vs each other
    pairs: tuple[tuple[str, str], ...] = ()
    variants: tuple[str, ...] = ()
    baseline: str = ""
    # "survival" and "paired": the verdict rule, fixed in the grid file (docs/metrics.md)
    alpha: float = 0.05
    correction: str = "holm"
    # "paired": what each (arm, baseline) pair is tested on, and the distance an evaluation
    # must race for the "escape" endpoint (m)
    endpoints: tuple[str, ...] = ()
    escape_m: float | None = None

    def plan(self) -> dict[str, Any]:
        """What the plan hash sees: the rule fields only where they mean something, so that
        grids written before them keep their hash."""
        d = dataclasses.asdict(self)
        if self.kind not in RULED:
            d.pop("alpha")
            d.pop("correction")
        if self.kind != "paired":
            d.pop("endpoints")
            d.pop("escape_m")
        return d


def parse_claim(where: str, i: int, c: Any, names: set[str]) -> Claim:
    """``[[claim]]`` number ``i`` of grid file ``where`` as a :class:`Claim`, its variants
    among ``names``."""
    w = f"{where}: claim[{i}]"
    if not isinstance(c, dict):
        raise GridError(f"{w} must be a table ([[claim]])")
    check_keys(w, c, CLAIM_KEYS)
    for req in ("id", "text", "kind"):
        if req not in c:
            raise GridError(f"{w}: missing field {req!r}")
    if c["kind"] not in CLAIM_KINDS:
        raise GridError(f"{w}: kind must be one of {', '.join(CLAIM_KINDS)}, got {c['kind']!r}")
    pairs = tuple(tuple(p) for p in c.get("pairs", []))
    variants = tuple(c.get("variants", []))
    baseline = str(c.get("baseline", ""))
    used = [x for p in pairs for x in p] + list(variants) + ([baseline] if baseline else [])
    for p in pairs:
        if len(p) != 2:
            raise GridError(f"{w}: pairs must be [improved, baseline] pairs, got {list(p)}")
    for n in used:
        if n not in names:
            raise GridError(f"{w}: unknown variant {n!r}")
    if c["kind"] == "faster" and not pairs:
        raise GridError(f"{w}: a 'faster' claim needs pairs = [[improved, baseline], ...]")
    if c["kind"] == "insensitive" and (len(variants) < 2 or not baseline):
        raise GridError(f"{w}: an 'insensitive' claim needs variants (>= 2) and a baseline")
    if c["kind"] in RULED and not pairs:
        raise GridError(f"{w}: a {c['kind']!r} claim needs pairs = [[arm, baseline], ...]")
    if c["kind"] not in RULED and ("alpha" in c or "correction" in c):
        raise GridError(f"{w}: alpha and correction belong to a 'survival' claim or a "
                        "'paired' one; remove them")
    endpoints, escape_m = _paired_fields(w, c)
    alpha = c.get("alpha", 0.05)
    if isinstance(alpha, bool) or not isinstance(alpha, (int, float)) or not 0 < alpha < 1:
        raise GridError(f"{w}: alpha must be a number between 0 and 1, got {alpha!r}")
    correction = c.get("correction", "holm")
    if correction not in CORRECTIONS:
        raise GridError(f"{w}: correction must be one of {', '.join(CORRECTIONS)}, got "
                        f"{correction!r}")
    return Claim(int(c["id"]), str(c["text"]), str(c["kind"]), pairs, variants, baseline,  # type: ignore[arg-type]
                 float(alpha), str(correction), endpoints, escape_m)


def _paired_fields(w: str, c: dict[str, Any]) -> tuple[tuple[str, ...], float | None]:
    """A claim's ``endpoints`` and ``escape_m``: given for a ``paired`` claim only, the
    endpoints a non-empty list from :data:`PAIRED_ENDPOINTS`, ``escape_m`` (m) a positive
    number exactly when "escape" is one of them."""
    if c["kind"] != "paired":
        if "endpoints" in c or "escape_m" in c:
            raise GridError(f"{w}: endpoints and escape_m belong to a 'paired' claim; remove "
                            "them")
        return (), None
    eps = c.get("endpoints")
    if (not isinstance(eps, list) or not eps or any(e not in PAIRED_ENDPOINTS for e in eps)
            or len(set(eps)) != len(eps)):
        raise GridError(f"{w}: a 'paired' claim needs endpoints, a list of distinct names from "
                        f"{', '.join(PAIRED_ENDPOINTS)}, got {eps!r}")
    esc = c.get("escape_m")
    if "escape" in eps:
        if (isinstance(esc, bool) or not isinstance(esc, (int, float)) or not math.isfinite(esc)
                or esc <= 0):
            raise GridError(f"{w}: the 'escape' endpoint needs escape_m, the distance (m) an "
                            f"evaluation must race, a number > 0; got {esc!r}")
        return tuple(eps), float(esc)
    if esc is not None:
        raise GridError(f"{w}: escape_m belongs to the 'escape' endpoint; add it to endpoints "
                        "or remove escape_m")
    return tuple(eps), None


def grid_pairing(where: str, data: dict[str, Any], claims: list[Claim]) -> str | None:
    """The grid's ``pairing`` (None: none), checked: a ``paired`` claim needs ``"seed"``."""
    pairing = data.get("pairing")
    if pairing is not None and pairing not in PAIRINGS:
        raise GridError(f"{where}: pairing must be one of {', '.join(PAIRINGS)}, got "
                        f"{pairing!r}")
    for c in claims:
        if c.kind == "paired" and pairing != "seed":
            raise GridError(f"{where}: claim {c.id} is 'paired' but the grid pairs no runs; add "
                            "pairing = \"seed\" at the top of the file (arms of one seed share "
                            "their random streams)")
    return pairing
