"""The results directory's ``manifest.json``: which grids and preset a results directory belongs
to, the planned runs per variant, and every invocation; refusing a foreign directory.

Layout of a results directory::

    RESULTS/manifest.json          grids, preset, hashes, the planned runs, every invocation
    RESULTS/runs/<run_id>/         a trainer run directory (+ speed.json, status.json)
"""

from __future__ import annotations

import json
import uuid
from pathlib import Path
from typing import Any

from sorl.checkpoint import write_bytes_atomic
from sorl.errors import SorlError
from sorl.experiments.plan.grid import Claim, Grid

MANIFEST = "manifest.json"
MANIFEST_VERSION = 1


class ResultsError(SorlError):
    """The results directory belongs to another grid or preset, or is not a results dir."""


def read_manifest(results: Path) -> dict[str, Any] | None:
    p = results / MANIFEST
    if not p.exists():
        return None
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError:
        raise ResultsError(
            f"{p} is not valid JSON; restore it or choose another --results"
        ) from None


def write_manifest(results: Path, m: dict[str, Any]) -> None:
    write_bytes_atomic(results / MANIFEST, (json.dumps(m, indent=2) + "\n").encode())


def _grid_entry(g: Grid) -> dict[str, Any]:
    runs = g.runs()
    entry: dict[str, Any] = {
        "title": g.title,
        "file": _rel(g.path),
        "file_sha256": g.file_sha256,
    }
    if g.includes:  # the recipe files the grid file includes, each with its own hash
        entry["includes"] = {_rel(p): sha for p, sha in g.includes}
    entry.update({
        "plan_hash": g.plan_hash(),
        "episodes": g.episodes,
        "max_episode_steps": g.max_steps(),
        "env": g.env,
        "variants": {
            v.name: {
                "algo": v.algo,
                "reward": v.reward,
                "label": v.label,
                "target": g.target_for(v),
                "runs": [r.run_id for r in runs if r.variant == v.name],
            }
            for v in g.variants
        },
        "claims": [_claim_entry(c) for c in g.claims],
    })
    # the seeds' start and the pairing only when the grid sets them: manifests of grids
    # written before them keep their contents
    if g.first_seed:
        entry["first_seed"] = g.first_seed
    if g.pairing is not None:
        entry["pairing"] = g.pairing
    for v in g.variants:
        if g.target_at_for(v):
            entry["variants"][v.name]["target_at"] = {
                str(k): r for k, r in sorted(g.target_at_for(v).items())}
    return entry


def _claim_entry(c: Claim) -> dict[str, Any]:
    """A claim as the report reads it: its comparison and, where it has one, its rule."""
    d: dict[str, Any] = {"id": c.id, "text": c.text, "kind": c.kind,
                         "pairs": [list(p) for p in c.pairs], "variants": list(c.variants),
                         "baseline": c.baseline}
    if c.kind in ("survival", "paired"):
        d.update(alpha=c.alpha, correction=c.correction)
    if c.kind == "paired":
        d.update(endpoints=list(c.endpoints), escape_m=c.escape_m)
    return d


def _rel(p: Path) -> str:
    """``p`` relative to the working directory when under it (portable in a report)."""
    try:
        return str(p.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def prepare_results(results: Path, grids: list[Grid], preset: str) -> dict[str, Any]:
    """Create or check ``results``'s manifest for these grids; refuses a foreign results dir.

    Raises :class:`ResultsError` (nothing written) when the directory holds another preset,
    another grid, another definition of the same grid, or is a non-empty non-results dir (one
    that holds only Markdown files, such as a protocol committed before the first run, is not).
    """
    m = read_manifest(results)
    if m is None:
        # Markdown files alone are a protocol written before the first run (PROTOCOL.md)
        if results.exists() and any(not (p.is_file() and p.suffix == ".md")
                                    for p in results.iterdir()):
            raise ResultsError(f"{results} is not empty and has no {MANIFEST}: not a sorl "
                               "results directory; choose a new or empty --results")
        m = {"version": MANIFEST_VERSION, "token": uuid.uuid4().hex, "preset": preset,
             "grids": {}, "invocations": []}
        for g in grids:
            m["grids"][g.name] = _grid_entry(g)
        return m
    if m.get("preset") != preset:
        raise ResultsError(f"{results} holds preset {m.get('preset')!r} results, not {preset!r}; "
                           "use that preset or another --results")
    for g in grids:
        old = m["grids"].get(g.name)
        if old is None:
            raise ResultsError(f"{results} holds grid(s) {', '.join(m['grids'])}, not "
                               f"{g.name}; use another --results")
        if old["plan_hash"] != g.plan_hash():
            raise ResultsError(f"{results} holds another definition of grid {g.name} (plan "
                               f"{old['plan_hash']}, file now gives {g.plan_hash()}); use "
                               "another --results")
    for g in grids:  # more seeds than before: add their runs
        new = _grid_entry(g)
        for vname, v in new["variants"].items():
            have = m["grids"][g.name]["variants"][vname]["runs"]
            have.extend(r for r in v["runs"] if r not in have)
    return m


#: The end record given at the next invocation to one that wrote none (killed, or the machine
#: went away): the report then says so instead of leaving its row blank.
NO_END_RECORD = "ended without a record"


def close_unended(m: dict[str, Any]) -> None:
    """Give every earlier invocation without an end record (no ``wall_s``) one: ``ended``."""
    for inv in m.get("invocations", []):
        if "wall_s" not in inv and "ended" not in inv:
            inv["ended"] = NO_END_RECORD


def run_variants(m: dict[str, Any]) -> dict[str, list[str]]:
    """Each planned run's names in the manifest, ``grid:variant`` (a run shared by grids has
    several): what a reader needs beside the run id, which names only algorithm, reward, label
    and seed (docs/reproduce.md, "Run ids and variant names")."""
    out: dict[str, list[str]] = {}
    for gname, g in m["grids"].items():
        for vname, v in g["variants"].items():
            for rid in v["runs"]:
                out.setdefault(rid, []).append(f"{gname}:{vname}")
    return out
