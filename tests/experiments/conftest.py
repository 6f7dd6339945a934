"""Experiments tests: the InvertedPendulum mini-grid, the ``ray`` marker, and the TORCS
skip/require logic of ``tests/torcs`` (skip ``@pytest.mark.torcs`` when TORCS is missing,
unless ``SORL_REQUIRE_TORCS=1``)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

MINI = Path(__file__).parent / "grids" / "mini.toml"


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "ray: needs Ray (pip install 'sorl[ray]'); local instance")


def _torcs_problems() -> list[str]:
    from sorl.envs.torcs.launcher import problems

    return problems()


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    torcs_items = [i for i in items if i.get_closest_marker("torcs") is not None
                   and "experiments" in str(i.fspath)]
    if not torcs_items or os.environ.get("SORL_REQUIRE_TORCS") == "1":
        return
    missing = _torcs_problems()
    if missing:
        from sorl.envs.torcs.launcher import INSTALL_HINT

        skip = pytest.mark.skip(reason="TORCS not ready: " + "; ".join(missing)
                                + f" ({INSTALL_HINT})")
        for item in torcs_items:
            item.add_marker(skip)


def pausing_grid(tmp_path: Path) -> Path:
    """The mini grid's DDPG arm alone on ``PausingPendulum-v0`` (tests.experiments.pauseenv),
    with the env's own 40-step limit, written to ``tmp_path / "g.toml"``."""
    text = MINI.read_text().replace('env = "InvertedPendulum-v5"',
                                    'env = "tests.experiments.pauseenv:PausingPendulum-v0"')
    text = text.replace('[[variant]]\nname = "so-ddpg"\nalgo = "so-ddpg"\n', "")
    text = text.replace('[[claim]]\nid = 1\ntext = "SO-DDPG converges faster than DDPG '
                        '(InvertedPendulum)"\nkind = "faster"\npairs = [["so-ddpg", "ddpg"]]\n',
                        "")
    g = tmp_path / "g.toml"
    g.write_text(text.replace("max_episode_steps = 40\n", ""))
    return g


@pytest.fixture
def mini_grid() -> Path:
    return MINI
