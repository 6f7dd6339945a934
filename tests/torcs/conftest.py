"""Real-TORCS tests (``@pytest.mark.torcs``) are skipped when TORCS or the sorlbridge robot is
missing, unless ``SORL_REQUIRE_TORCS=1``, which turns a missing install into a failure."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from sorl.envs.torcs.launcher import INSTALL_HINT, problems


def _required() -> bool:
    return os.environ.get("SORL_REQUIRE_TORCS") == "1"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    missing = problems()
    if not missing or _required():
        return  # with SORL_REQUIRE_TORCS=1 the fixture below fails each test instead
    skip = pytest.mark.skip(reason="TORCS not ready: " + "; ".join(missing) + f" ({INSTALL_HINT})")
    for item in items:
        if item.get_closest_marker("torcs") is not None:
            item.add_marker(skip)


@pytest.fixture(autouse=True)
def _require_torcs(request: pytest.FixtureRequest) -> None:
    if request.node.get_closest_marker("torcs") is not None and (missing := problems()):
        pytest.fail("SORL_REQUIRE_TORCS=1 but " + "; ".join(missing) + f" ({INSTALL_HINT})")


@pytest.fixture(scope="session")
def render_tools() -> None:
    """Xvfb, xdotool and Mesa's software GL for the windowed tests: when they are missing,
    ``scripts/install-render.sh`` runs once (root or sudo, Debian); if that fails the test is
    skipped, or fails with ``SORL_REQUIRE_TORCS=1``."""
    from sorl.envs.torcs import render

    if not render.render_problems():
        return
    script = Path(__file__).resolve().parents[2] / "scripts" / "install-render.sh"
    r = subprocess.run([str(script)], capture_output=True, text=True, check=False)
    if missing := render.render_problems():
        msg = f"render tools missing: {'; '.join(missing)} ({r.stderr.strip()})"
        if _required():
            pytest.fail(msg)
        pytest.skip(msg)
