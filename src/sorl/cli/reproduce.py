"""``sorl reproduce`` and ``sorl report``: argument parsing and one-line errors."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sorl import interrupt
from sorl.cli.common import Parser, fail
from sorl.errors import SorlError

if TYPE_CHECKING:
    from argparse import Namespace

    from sorl.experiments.run.runner import GridResult


def reproduce_main(argv: list[str]) -> int:
    """``sorl reproduce GRID|all|GRID.toml [--preset P] [--seeds N] [--results DIR]
    [--workers N] [--ray ADDRESS|auto|local]``; the grid names are the files of experiments/."""
    p = _reproduce_parser()
    ns = p.parse_args(argv)
    if ns.workers is not None and ns.workers < 1:
        p.error("--workers must be >= 1")
    from sorl.experiments.run import budget as bud

    try:
        stop_at = _stop_at(ns)
    except bud.BudgetError as e:
        return fail("sorl reproduce", e)
    from sorl.experiments.plan.grid import load_grids
    from sorl.experiments.run.runner import run_grids

    try:
        grids = load_grids(ns.grid, ns.preset, ns.seeds)
        # kill -INT stops a grid started in the background (cmd &) too: its workers are
        # stopped by the driver, so a stop never leaves one training
        interrupt.sigterm_as_interrupt(sigint_even_if_ignored=True)
        res = run_grids(grids, Path(ns.results), ns.preset, **_run_options(ns, argv, stop_at))
    except SorlError as e:
        return fail("sorl reproduce", e)
    except KeyboardInterrupt:
        print(f"sorl reproduce: {interrupt.how()}; run the same command again to resume",
              file=sys.stderr)
        return interrupt.exit_status()
    _print_summary(res, stop_at)
    if not ns.no_report:
        failed = _write_report(Path(ns.results))
        if failed is not None:
            return failed
    if ns.commit or ns.commit_checkpoints:
        _commit_results(Path(ns.results))
    # 3: the budget left runs to do, none failed; 1 (failures) takes precedence
    return 1 if res.failed else 3 if res.undone else 0


def _reproduce_parser() -> Parser:
    """``sorl reproduce``'s arguments; its help lists the named grids and their titles."""
    from sorl.experiments.plan.grid import grid_names, grid_titles, grids_in_all

    names, in_all = grid_names(), grids_in_all()
    listed = "; ".join(f"{n} ({t})" for n, t in grid_titles().items())
    p = Parser(prog="sorl reproduce",
                description="Run an experiment grid of the paper (see docs/reproduce.md).",
                epilog=f"grids (experiments/*.toml): {listed}; all: {' + '.join(in_all)} (the "
                       "grid files with in_all = true, the paper's figures). presets: quick "
                       "(CI-sized, minutes), small (2 seeds, 150 episodes per run), paper (the "
                       "grid's full scale: days on 2 cores).")
    p.add_argument("grid", help=f"{', '.join(names)}, all ({' + '.join(in_all)}), or a path "
                                "to a grid .toml file")
    p.add_argument("--preset", default="paper",
                   help="a preset of the grid file: quick, small or paper (default: paper)")
    p.add_argument("--seeds", type=int, default=None, help="seeds per variant (default: grid's)")
    p.add_argument("--results", default="results", help="results directory (default results/)")
    p.add_argument("--workers", type=int, default=None,
                   help="runs at a time (default: the number of cores; with --ray, the "
                        "cluster's CPUs)")
    p.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="run as Ray tasks on the cluster at ADDRESS (HOST:PORT, auto), or on a "
                        "private local instance (local)")
    p.add_argument("--no-progress", action="store_true", help="no live progress view")
    p.add_argument("--no-report", action="store_true", help="do not write the report at the end")
    p.add_argument("--reuse", action="append", default=[], metavar="DIR",
                   help="copy complete runs with the same run id from results directory DIR "
                        "instead of training them (repeatable)")
    p.add_argument("--no-pin", action="store_true",
                   help="do not give each local worker its own cores")
    p.add_argument("--commit", action="store_true",
                   help="git-commit each run's results (logs, summary, traces) as it ends, and "
                        "the report at the end; --results must be inside the repository")
    p.add_argument("--commit-checkpoints", action="store_true",
                   help="with a time budget: also commit the checkpoint of each run stopped at "
                        "it (runs/ID/carry/, 25-36 MB a TORCS run, kept in git's history) so "
                        "that the next piece resumes it on a fresh clone; implies --commit")
    when = p.add_mutually_exclusive_group()
    when.add_argument("--time-budget", metavar="DURATION", default=None,
                      help="run in a piece of this long (90m, 2h, 1h30m, 3600s, or seconds): "
                           "start a run only when its pessimistic predicted duration fits, stop "
                           "runs in flight with a checkpoint before the end, exit 3 when runs "
                           "are left (run the same command again to go on)")
    when.add_argument("--until", metavar="TIME", default=None,
                      help="as --time-budget, up to TIME: HH:MM (local, its next occurrence) "
                           "or an ISO datetime (2026-12-20T21:30)")
    p.add_argument("--rates-from", metavar="DIR", action="append", default=[],
                   help="with --time-budget/--until: while the grid has no complete run of its "
                        "own, predict from those of results directory DIR (another grid on "
                        "the same env) (repeatable)")
    return p


def _stop_at(ns: Namespace) -> float:
    """When the piece must end (Unix time), from ``--time-budget`` or ``--until``; 0.0: no
    budget. Raises :class:`~sorl.experiments.run.budget.BudgetError` on a bad value."""
    import time

    from sorl.experiments.run import budget as bud

    if ns.time_budget:
        return time.time() + bud.parse_duration(ns.time_budget)
    return bud.parse_until(ns.until) if ns.until else 0.0


def _run_options(ns: Namespace, argv: list[str], stop_at: float) -> dict[str, Any]:
    """The keyword arguments of :func:`~sorl.experiments.run.runner.run_grids` that the
    command line sets (``argv``, parsed: ``ns``; the piece's end: ``stop_at``)."""
    from sorl.experiments.run import budget as bud
    from sorl.experiments.run.runner import command_line

    def rate() -> float:
        from sorl.experiments.run.speed import matmul_rate

        return matmul_rate()

    return {
        "workers": ns.workers,
        "ray_address": ns.ray,
        "command": command_line(["reproduce", *argv]),
        "progress": not ns.no_progress,
        "rate_fn": rate,
        "commit": ns.commit or ns.commit_checkpoints,
        "carry": ns.commit_checkpoints,
        "reuse": tuple(Path(d) for d in ns.reuse),
        "pin": not ns.no_pin,
        "budget": bud.TimeBudget(stop_at=stop_at,
                                 rates_from=tuple(Path(d) for d in ns.rates_from)),
    }


def _print_summary(res: GridResult, stop_at: float) -> None:
    """What the grids' runs came to, on stderr; with a time budget, what is left of them."""
    from sorl.experiments.run import budget as bud

    print(f"sorl reproduce: {res.done} run(s) trained, {res.skipped} already complete, "
          f"{len(res.failed)} failed, {res.wall_s:.0f} s", file=sys.stderr)
    if stop_at:
        complete = res.done + res.skipped
        print(f"sorl reproduce: time budget: {complete} run(s) complete, {len(res.stopped)} "
              f"in flight with a checkpoint (resumable), {len(res.not_started)} not started"
              + (f", {len(res.failed)} failed" if res.failed else "")
              + (f"; the rest needs up to {bud.clock(res.left_s)} at {res.workers} at a time "
                 "(pessimistic): run the same command again to go on" if res.undone else ""),
              file=sys.stderr)


def _write_report(results: Path) -> int | None:
    """The report of ``results`` (:func:`~sorl.experiments.report.build.write_report`), its
    path on stderr; the exit status where it cannot be written, else None."""
    from sorl.experiments.report.build import write_report

    try:
        path = write_report(results)
    except SorlError as e:
        return fail("sorl reproduce", e)
    print(f"sorl reproduce: report in {path}", file=sys.stderr)
    return None


def _commit_results(results: Path) -> None:
    """Git-commit the results directory's files to keep (the manifest, the report and its
    figures, the runs' results); a failure is said on stderr, not fatal: they are on disk."""
    from sorl.experiments.run.commits import commit_paths, result_paths

    err = commit_paths(result_paths(results), f"results: {results.name}")
    if err:
        print(f"sorl reproduce: results not committed: {err}", file=sys.stderr)


def report_main(argv: list[str]) -> int:
    """``sorl report RESULTS_DIR``: report.md and PNG figures from a results directory."""
    p = Parser(prog="sorl report",
                description="Write RESULTS_DIR/report.md and figures (docs/metrics.md).")
    p.add_argument("results", help="a results directory written by sorl reproduce")
    p.add_argument("--reps", type=int, default=None, help="bootstrap replications")
    p.add_argument("--gifs", action="store_true",
                   help="also drive each variant's best evaluation again in a TORCS window "
                        "(Xvfb) for a GIF of the decisive part of the track (a minute or two "
                        "per variant)")  # fmt: skip
    ns = p.parse_args(argv)
    from sorl.experiments.report.build import write_report

    try:
        path = write_report(Path(ns.results), reps=ns.reps, gifs=ns.gifs)
    except SorlError as e:
        return fail("sorl report", e)
    print(path)
    return 0
