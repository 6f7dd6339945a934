"""``sorl report RESULTS_DIR``: the report (``report.md``) and its figures from a results dir.

Everything shown is computed from the run directories (:mod:`~sorl.experiments.analysis.loading`)
with :mod:`~sorl.experiments.analysis.metrics` and :mod:`~sorl.experiments.analysis.stats`; the
manifest says which runs belong to which grid and variant. Only complete runs (``summary.json``)
enter the statistics; failed and unfinished runs are listed as such. The verdicts:
:mod:`~sorl.experiments.analysis.claims`; the figures and tables: :mod:`.figures`, :mod:`.tables`.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path
from typing import Any

from sorl.errors import SorlError
from sorl.experiments.analysis import stats
from sorl.experiments.analysis.claims import claim_verdicts
from sorl.experiments.analysis.loading import FROZEN_K, VariantData, load_results
from sorl.experiments.report.clips import clip_lines, write_gifs
from sorl.experiments.report.figures import (
    CORNER_RADIUS_M,
    fig_convergence,
    fig_curves,
    fig_end_distance,
    fig_episodes,
    fig_eval_returns,
    fig_speed_distance,
    fig_track_map,
    track_geometry,
)
from sorl.experiments.report.safety_tables import safety_lines
from sorl.experiments.report.shapes import shape_lines
from sorl.experiments.report.tables import (
    final_return_note,
    fmt,
    generalisation_rows,
    marks_table,
    paired_figures,
    paired_table,
    runs_table,
    secondary_table,
    speed_rows,
    survival_lines,
    variant_table,
)
from sorl.experiments.run.facts import commits_of, git_commit, machine
from sorl.experiments.run.manifest import NO_END_RECORD, ResultsError

#: A results directory's plain-words reading of its report, shown under the claims when present.
FINDINGS = "FINDINGS.md"

#: A claim's verdict as the report shows it: (grid, claim, verdict, details).
_Verdict = tuple[str, dict[str, Any], stats.Verdict, list[str]]


def grid_track(results: Path, g: dict[str, Any]) -> str | None:
    """The TORCS track a grid's runs drive (``env_kwargs.track`` of its first run's
    ``config.toml`` found), or None."""
    for rid in next(iter(g["variants"].values()))["runs"]:
        cfg = results / "runs" / rid / "config.toml"
        if cfg.exists():
            from sorl.config import load_toml

            return load_toml(cfg).get("env_kwargs", {}).get("track")
    return None


def explain_lines(gname: str, vs: dict[str, VariantData], track: str | None,
                  figs: Path) -> list[str]:
    """What explains the grid's runs: every evaluation's return, where training episodes end
    and the speed of each variant's best evaluation along the track, each figure with a line
    saying what it shows; a figure without data (runs logged before its fields) is left out."""
    lines: list[str] = []
    p = fig_eval_returns(gname, vs, figs)
    if p is not None:
        lines += ["Return of every evaluation, per seed (not the running max). A run is "
                  f"*frozen* (runs table) when its last {FROZEN_K} or more evaluations after "
                  "exploration "
                  "ended drove the same trajectory (the same executed actions; for runs logged "
                  "before the actions' digest, the same return and length).", "",
                  f"![{p.stem}](figures/{p.name})", ""]
    p = fig_episodes(gname, vs, figs)
    if p is not None:
        lines += ["Per training episode (rolling means): how often episodes ended in a crash "
                  "and, for the survival variants, how often the gate fired and the mean D over "
                  "the episode.", "", f"![{p.stem}](figures/{p.name})", ""]
    p = fig_end_distance(gname, vs, track, figs)
    if p is not None:
        lines += ["Where the training episodes ended along the track (TORCS's distFromStart "
                  "at the last step, every episode: crashes and time-limit ends), before the "
                  "start line negative.", "", f"![{p.stem}](figures/{p.name})", ""]
    p, note = fig_speed_distance(gname, vs, track, figs)
    if p is not None:
        lines += ["Speed along the track in the best evaluation of each variant (the run with "
                  "the largest best evaluation return that logged its trace), before the start "
                  "line negative.", "", f"![{p.stem}](figures/{p.name})", ""]
        length, corners, _why = track_geometry(track)
        if corners:
            cs = ", ".join(f"{c[3]} r {c[2]:.0f} m at {c[0]:.0f}-{c[1]:.0f} m" for c in corners)
            lines += [f"Corners of `{track}` of radius ≤ {CORNER_RADIUS_M:.0f} m (shaded; "
                      f"length {length:.0f} m): {cs}.", ""]
        if note:
            lines += [note, ""]
    return lines


def _gifs(gname: str, vs: dict[str, VariantData], track: str | None, figs: Path,
          paired: bool) -> None:  # fmt: skip
    """:func:`.clips.write_gifs`, its failures as one ResultsError naming the fix."""
    from sorl.envs.torcs.render import RenderError

    try:
        write_gifs(gname, vs, track, figs, paired)
    except (RenderError, SorlError, ImportError) as e:
        raise ResultsError(f"--gifs drives TORCS in a window: {e}") from None


def _finished(inv: dict[str, Any], last: bool) -> str:
    """An invocation's end: yes, interrupted, or no end record (killed; the last one may still
    be running)."""
    if inv.get("finished"):
        return "yes"
    if "wall_s" in inv:
        return "no (interrupted)"
    return "no end record (running, or killed)" if last else f"no ({NO_END_RECORD})"


def protocol_lines(results: Path) -> list[str]:
    """The commits of the results directory's ``PROTOCOL.md``, which the protocol says precede
    its data; nothing without one."""
    p = results / "PROTOCOL.md"
    if not p.exists():
        return []
    cs = commits_of(p)
    if not cs:
        return [f"Protocol: `{p.name}` (not in a git checkout: its commits are unknown).", ""]
    return [f"Protocol `{p.name}`, its commits (oldest first): "
            + "; ".join(f"`{h}` {d} ({s})" for h, d, s in cs) + ".", ""]


def write_report(results: Path, reps: int | None = None, gifs: bool = False) -> Path:
    """Write ``RESULTS/report.md`` and ``RESULTS/figures/*.png`` (with ``RESULTS/FINDINGS.md``,
    when there is one, under the claims); returns the report's path. ``gifs``: drive each
    variant's best evaluation again in a TORCS window for the GIFs (:mod:`.clips`; needs
    TORCS and scripts/install-render.sh); without it, GIFs made before are embedded while they
    still show the best evaluations."""
    m, grids = load_results(results)
    reps = reps or (2000 if m.get("preset") == "quick" else stats.REPS)
    figs = results / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    invs = m.get("invocations", [])
    lines = [f"# sorl reproduce — {', '.join(grids)} (preset {m.get('preset')})", ""]
    lines += _provenance_lines(invs)
    lines += ["", *protocol_lines(results)]
    verdicts = _verdicts(m, grids, reps)
    # claims first: what users come for
    lines += _claims_lines(verdicts)
    lines += _findings_lines(results)
    for gname, vs in grids.items():
        lines += _grid_lines(results, gname, m["grids"][gname], vs, verdicts, figs, reps, gifs)
    lines += _track_map_lines(results, m, grids, figs)
    lines += _speed_lines(invs, grids)
    lines += _generalisation_lines(grids)
    lines += _unfinished_lines(grids)
    lines += ["", "## Runs", "", "What each run directory (`runs/<run id>`) is:", "",
              *runs_table(grids), ""]
    out = results / "report.md"
    out.write_text("\n".join(lines))
    return out


def _provenance_lines(invs: list[dict[str, Any]]) -> list[str]:
    """Where and when the results were made: the machine of the last invocation (this one
    without any), the wall time of all, this report's time and commit, and a row per
    invocation (``sorl reproduce`` command)."""
    mach = invs[-1]["machine"] if invs else machine()
    total = sum(float(i.get("wall_s") or 0.0) for i in invs)
    lines = [
        "## Provenance", "",
        f"- machine: {mach.get('nproc')} cores, {mach.get('cpu')} (host {mach.get('host')}, "
        f"Python {mach.get('python')})",
        f"- wall time: {total:.0f} s over {len(invs)} invocation(s)",
        f"- report written {dt.datetime.now(dt.UTC).isoformat(timespec='seconds')} at commit "
        f"`{git_commit()}`",
        "",
        "| command | started (UTC) | commit | backend | workers | wall s | finished | runs done "
        "/ skipped / failed |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for i in invs:
        failed = i.get("runs_failed") or []
        lines.append(f"| `{i.get('command')}` | {i.get('started')} | `{i.get('commit')}` | "
                     f"{i.get('backend')} | {i.get('workers')} | {fmt(i.get('wall_s'), 0)} | "
                     f"{_finished(i, i is invs[-1])} | "
                     f"{i.get('runs_done', 0)} / {i.get('runs_skipped', 0)} / {len(failed)} |")
    return lines


def _verdicts(m: dict[str, Any], grids: dict[str, dict[str, VariantData]],
              reps: int) -> list[_Verdict]:
    """The verdict of every claim of every grid, grid by grid in the manifest's order."""
    verdicts: list[_Verdict] = []
    for gname, vs in grids.items():
        for c, v, det in claim_verdicts(m["grids"][gname].get("claims", []), vs, reps):
            verdicts.append((gname, c, v, det))
    return verdicts


def _claims_lines(verdicts: list[_Verdict]) -> list[str]:
    """The "Claims" section: the rules, then each claim's verdict and reason, by claim id."""
    lines = ["## Claims", "",
             "Verdicts by the rules in `docs/metrics.md`: 95% bootstrap intervals; survival "
             "claims: the one-sided log-rank test at the grid file's alpha and correction; "
             "paired claims: the one-sided exact McNemar test at the grid file's alpha and "
             "correction.",
             ""]
    if not verdicts:
        lines.append("No claim is attached to these grids.")
    for gname, c, v, _det in sorted(verdicts, key=lambda t: t[1]["id"]):
        lines.append(f"- **Claim {c['id']}** ({c['text']}; {gname}): **{v.verdict}** — "
                     f"{v.reason}")
    lines.append("")
    return lines


def _findings_lines(results: Path) -> list[str]:
    """The results directory's :data:`FINDINGS` as a section; nothing without one."""
    findings = results / FINDINGS
    if not findings.exists():
        return []
    # the reading of the numbers in words, written by a person after the runs
    return ["## What it shows and does not", "", findings.read_text().strip(), ""]


def _grid_lines(results: Path, gname: str, g: dict[str, Any], vs: dict[str, VariantData],
                verdicts: list[_Verdict], figs: Path, reps: int, gifs: bool) -> list[str]:
    """The section of grid ``gname`` (``g``: its manifest entry): its file, the variants'
    table, its claims' details, tables and figures, what explains its runs and their clips;
    ``gifs``: the clips made again first (:func:`_gifs`)."""
    lines = _grid_head_lines(gname, g, vs)
    lines += variant_table(vs, reps)
    lines += ["", *final_return_note(vs), ""]
    det = list(dict.fromkeys(d for gn, _c, _v, ds in verdicts if gn == gname for d in ds))
    if det:
        lines += [f"- {d}" for d in det] + [""]
    lines += _claim_figure_lines(gname, g, vs, figs, reps)
    if g.get("pairing") == "seed":
        lines += paired_table(vs, g.get("claims", []))
    lines += ["Secondary endpoints, described (no verdict): an evaluation at R* with or "
              "without surviving (on TORCS: past the corner), and the best evaluation "
              "returns.", "", *secondary_table(vs), "", *marks_table(vs)]
    track = grid_track(results, g)
    lines += safety_lines(gname, g, vs, figs, reps, track)
    for fig in (fig_curves(gname, vs, figs), fig_convergence(gname, vs, figs)):
        if fig is not None:
            lines += [f"![{fig.stem}](figures/{fig.name})", ""]
    lines += explain_lines(gname, vs, track, figs)
    if gifs:
        _gifs(gname, vs, track, figs, g.get("pairing") == "seed")
    lines += clip_lines(gname, vs, figs)
    return lines


def _grid_head_lines(gname: str, g: dict[str, Any], vs: dict[str, VariantData]) -> list[str]:
    """A grid section's heading and what it ran: the grid file (its hash, its recipes', the
    plan hash), the env, the budget, R* per variant, and the file's first commit."""
    inc = "".join(f", including `{f}` (sha256 {sha[:12]})"
                  for f, sha in (g.get("includes") or {}).items())
    lines = [f"## {g.get('title', gname)}", "",
             f"Grid file `{g['file']}` (sha256 {g['file_sha256'][:12]}{inc}, plan "
             f"{g['plan_hash']}); env {g['env']}, max_episode_steps "
             f"{g.get('max_episode_steps')}, budget {g['episodes']} episodes per run. "
             "R* per variant: " + ", ".join(f"{v.name} {v.target:.6g}"
                                            for v in vs.values()) + ".", ""]
    first = commits_of(Path(g["file"]))[:1] if Path(g["file"]).exists() else []
    if first:
        lines += [f"The grid file was first committed in `{first[0][0]}` ({first[0][1]}).", ""]
    return lines


def _claim_figure_lines(gname: str, g: dict[str, Any], vs: dict[str, VariantData], figs: Path,
                        reps: int) -> list[str]:
    """Per claim of the grid, its kind's table and figures: a survival claim's Kaplan-Meier
    table, a paired claim's curves per endpoint, a paired grid's insensitive claim's shapes."""
    lines: list[str] = []
    for c in g.get("claims", []):
        if c["kind"] == "survival":
            lines += survival_lines(gname, c, vs, figs, reps)
        elif c["kind"] == "paired":
            lines += paired_figures(gname, c, vs, figs)
        elif c["kind"] == "insensitive" and g.get("pairing") == "seed":
            lines += shape_lines(gname, c, vs, g.get("claims", []), figs)
    return lines


def _track_map_lines(results: Path, m: dict[str, Any], grids: dict[str, dict[str, VariantData]],
                     figs: Path) -> list[str]:
    """The "Track map" section: :func:`.figures.fig_track_map` on the first grid's track that
    is known, or the note saying why there is none."""
    track = None
    for g in m["grids"].values():
        if track := grid_track(results, g):
            break
    p, note = fig_track_map(grids, track, figs)
    lines = ["## Track map", ""]
    if p is not None:
        lines += ["Driven line of the SO-DDPG run whose gate fired most, on the track outline "
                  "(TORCS's track data), "
                  "coloured by the predicted danger D, red crosses where the gate fired; the "
                  "circle is where the episode ended. Left: earliest traced training episode; "
                  "right: latest.", "", f"![track map](figures/{p.name})", ""]
    if note:
        lines += [note, ""]
    return lines


def _speed_lines(invs: list[dict[str, Any]],
                 grids: dict[str, dict[str, VariantData]]) -> list[str]:
    """The "Speed" section: each grid's wall time against its lower bound, every variant
    counted once (in the first grid that has it)."""
    # The best rate any invocation measured: a rate measured on a busy machine is too low and
    # would flatter every ratio below.
    rates = [float(i["matmul_flops"]) for i in invs if i.get("matmul_flops")]
    rate = max(rates) if rates else float("nan")
    concurrent = int(invs[-1].get("workers") or 1) if invs else 1
    lines = ["## Speed", "",
             "Lower bound of a run = its updates × FLOPs per update (XLA cost analysis) ÷ (the "
             "float32 1024×1024 matmul rate × the share of the machine the run had: 1 / the "
             "runs training at once, or its pinned cores / all cores). Rates measured at the "
             f"start of each invocation: {', '.join(fmt(x / 1e9, 1) for x in rates) or 'none'} "
             "GFLOP/s; runs that did not record theirs use the highest. The bound ignores "
             "acting, the simulator and evaluations, and the update's own batch-32 products "
             "run well below the 1024×1024 rate (`benchmarks/train_throughput.py` prints "
             "both), so wall / bound cannot come near 1.",
             ""]
    seen: set[str] = set()
    for gname, vs in grids.items():
        uniq = {k: v for k, v in vs.items() if k not in seen}
        seen |= set(vs)
        rows, ratios = speed_rows(uniq, rate, concurrent)
        if ratios:
            lines += [f"{gname}:", "", *rows, ""]
            if any(x < 1.0 for x in ratios):
                lines += ["**A wall / bound below 1 is impossible**: the matmul rate was "
                          "measured while the machine was busy (too low). Treat these ratios "
                          "as unknown.", ""]
    return lines


def _generalisation_lines(grids: dict[str, dict[str, VariantData]]) -> list[str]:
    """The "Generalisation" section (:func:`.tables.generalisation_rows`); nothing when no run
    was evaluated on unseen tracks."""
    gen = generalisation_rows(grids)
    if not gen:
        return []
    return ["## Generalisation", "",
            "Each run that converged, with its policy of the first passing evaluation, "
            "evaluated once on tracks it never saw, noise-free "
            "and gate-free (and through its gate): the fraction of tracks survived, and "
            "per track its return / the reference controller's (80 km/h) on that track, "
            "`s` where it survived (`sorl.experiments.generalise`).", "", *gen, ""]


def _unfinished_lines(grids: dict[str, dict[str, VariantData]]) -> list[str]:
    """The "Runs not in the statistics" section: every run not done, once, with its state and
    its last error."""
    bad = {r.run_id: r for vs in grids.values() for v in vs.values() for r in v.runs
           if r.state != "done"}
    lines = ["## Runs not in the statistics", ""]
    if not bad:
        lines.append("None: every planned run is complete.")
    for r in bad.values():
        why = f": {r.errors[-1]}" if r.errors else ""
        lines.append(f"- `{r.run_id}` ({r.label}, seed {r.seed}): {r.state}{why}")
    return lines
