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


@pytest.fixture
def mini_grid() -> Path:
    return MINI
