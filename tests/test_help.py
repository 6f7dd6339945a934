"""Every command-line option says what it means, and the option help comes from the config's
field docstrings (so it cannot drift from the code)."""

from __future__ import annotations

import argparse
import contextlib
import io
import re

import pytest

from sorl.cli import reproduce as xcli
from sorl.cli import train as tcli


def _parser(run, argv: list[str]) -> argparse.ArgumentParser:
    """The parser a command builds: captured when it parses ``--help``."""
    seen: list[argparse.ArgumentParser] = []
    real = argparse.ArgumentParser.parse_args

    def spy(self, *a, **kw):  # type: ignore[no-untyped-def]
        seen.append(self)
        return real(self, *a, **kw)

    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stdout(io.StringIO()):
        mp.setattr(argparse.ArgumentParser, "parse_args", spy)
        with contextlib.suppress(SystemExit):
            run(argv)
    assert seen, "the command built no parser"
    return seen[0]


def _undescribed(p: argparse.ArgumentParser) -> list[str]:
    bad = []
    for a in p._actions:
        if isinstance(a, argparse._HelpAction):
            continue
        words = re.sub(r"\(default: [^)]*\)", "", a.help or "").strip()
        if len(words) < 8:  # more than a bare default or a word
            bad.append("/".join(a.option_strings) or a.dest)
    return bad


@pytest.mark.parametrize(
    ("name", "run"),
    [
        ("train", tcli.train_main),
        ("evaluate", tcli.evaluate_main),
        ("reproduce", xcli.reproduce_main),
        ("report", xcli.report_main),
    ],
)
def test_every_option_has_a_description(name, run):
    p = _parser(run, ["--help"])
    assert not _undescribed(p), f"sorl {name}: options without a description"


def test_train_help_comes_from_field_docs():
    from sorl.config import TrainConfig, field_docs

    p = _parser(tcli.train_main, ["--help"])
    helps = {a.dest: a.help for a in p._actions}
    assert helps["eval_every"].startswith(field_docs(TrainConfig)["eval_every"].replace("%", "%%"))
    assert "episodes" in helps["eval_every"]  # the unit
    assert "(default: 10)" in helps["eval_every"]


def test_reproduce_help_names_the_grids_and_presets():
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
        xcli.reproduce_main(["--help"])
    text = " ".join(out.getvalue().split())
    for word in ("fig5", "fig6", "gate", "avoid", "all", "quick", "small", "paper"):
        assert word in text, word


@pytest.mark.parametrize(("argv", "prog"), [
    (["train", "--bogus"], "sorl train"), (["evaluate", "RUN", "--bogus"], "sorl evaluate"),
    (["torcs", "drive", "--bogus"], "sorl torcs"),  # argparse: the top parser reports it
    (["reproduce", "mini", "--bogus"], "sorl reproduce"),
    (["report", "DIR", "--bogus"], "sorl report"),
])
def test_every_command_reports_bad_flags_in_one_line_naming_its_help(argv, prog, capsys):
    from sorl.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"{prog}: error: "), err
    assert "--bogus" in err[0] and err[0].endswith(f"(see {prog} --help)"), err
