"""The ``sorl`` command line: train, evaluate, collect, torcs, reproduce, report.

Every ``train`` option is a field of :class:`sorl.config.TrainConfig`; nested ones are spelled
``--section.field`` (``--ddpg.actor-lr 1e-4``, ``--survival.gate threshold``). ``--config FILE``
reads a TOML file first; options on the command line win. Errors are one line, exit status 2.
"""

from __future__ import annotations

import sys

from sorl.errors import SorlError


def _train(argv: list[str]) -> int:
    from sorl.cli.train import train_main

    return train_main(argv)


def _evaluate(argv: list[str]) -> int:
    from sorl.cli.train import evaluate_main

    return evaluate_main(argv)


def _torcs(argv: list[str]) -> int:
    from sorl.cli.torcs import main as torcs_main

    return torcs_main(argv)


def _collect(argv: list[str]) -> int:
    from sorl.cli.collect import collect_main

    return collect_main(argv)


def _reproduce(argv: list[str]) -> int:
    from sorl.cli.reproduce import reproduce_main

    return reproduce_main(argv)


def _report(argv: list[str]) -> int:
    from sorl.cli.reproduce import report_main

    return report_main(argv)


#: Each command's module is imported when it runs: ``sorl --help`` loads none of them.
COMMANDS = {"train": _train, "evaluate": _evaluate, "collect": _collect, "torcs": _torcs,
            "reproduce": _reproduce, "report": _report}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: sorl {" + ",".join(COMMANDS) + "} ...\n\n" + (__doc__ or ""))
        return 0 if argv else 2
    if argv[0] in ("-V", "--version"):
        from sorl import __version__

        print(f"sorl {__version__}")
        return 0
    cmd = COMMANDS.get(argv[0])
    if cmd is None:
        print(
            f"sorl: error: unknown command {argv[0]!r}; choose one of {', '.join(COMMANDS)}",
            file=sys.stderr,
        )
        return 2
    try:
        return cmd(argv[1:])
    except SystemExit as e:  # argparse: --help (0) or a usage error (2)
        return e.code if isinstance(e.code, int) else 2
    except SorlError as e:
        print(f"sorl {argv[0]}: error: {e}", file=sys.stderr)
        return 2
