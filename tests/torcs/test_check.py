"""``sorl torcs check`` reports what the launcher finds: it fails exactly where a launch would."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from sorl.cli.torcs import main
from sorl.envs.torcs import launcher


def _check(capsys: pytest.CaptureFixture[str]) -> tuple[int, list[str], list[str]]:
    """Exit status, OK lines and FAIL lines (without the fix) of ``sorl torcs check``."""
    rc = main(["check", "--seconds", "0.1"])
    lines = capsys.readouterr().out.splitlines()
    ok = [ln.removeprefix("OK   ") for ln in lines if ln.startswith("OK   ")]
    fail = [ln.removeprefix("FAIL ").split("  -> ")[0] for ln in lines if ln.startswith("FAIL ")]
    return rc, ok, fail


def test_check_fails_with_the_launchers_problems(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("SORL_TORCS_LIBDIR", str(tmp_path / "no-torcs"))
    monkeypatch.setenv("PATH", str(tmp_path))  # no torcs-bin on PATH either
    monkeypatch.setenv("SORL_TORCS_HOME", str(tmp_path / "no-overlay"))
    missing = launcher.problems()
    assert any("torcs-bin not found" in m for m in missing)
    assert any("overlay missing" in m for m in missing)
    rc, _, fail = _check(capsys)
    assert rc == 1 and fail == missing


def _real_lib_dir() -> Path:
    return launcher.find_install().lib_dir


@pytest.mark.torcs
def test_check_follows_sorl_torcs_libdir(tmp_path, monkeypatch, capsys):
    lib_dir = tmp_path / "torcs"
    lib_dir.mkdir()
    real = _real_lib_dir()
    (lib_dir / "torcs-bin").symlink_to(real / "torcs-bin")
    (lib_dir / "lib").symlink_to(real / "lib")
    monkeypatch.setenv("SORL_TORCS_LIBDIR", str(lib_dir))
    assert launcher.problems() == []
    rc, ok, fail = _check(capsys)
    assert (rc, fail) == (0, [])
    assert ok[0] == f"torcs-bin in {lib_dir}"
    assert ok[-1].startswith("handshake on port")


@pytest.mark.torcs
def test_check_finds_torcs_bin_on_path_like_the_launcher(tmp_path, monkeypatch, capsys):
    lib_dir, bin_dir = tmp_path / "torcs", tmp_path / "bin"
    lib_dir.mkdir()
    bin_dir.mkdir()
    real = _real_lib_dir()
    (bin_dir / "torcs-bin").symlink_to(real / "torcs-bin")  # not in SORL_TORCS_LIBDIR: on PATH
    (lib_dir / "lib").symlink_to(real / "lib")
    monkeypatch.setenv("SORL_TORCS_LIBDIR", str(lib_dir))
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    assert launcher.problems() == []
    assert launcher.find_install().binary == bin_dir / "torcs-bin"
    rc, ok, fail = _check(capsys)
    assert (rc, fail) == (0, [])
    assert ok[0] == f"torcs-bin in {bin_dir}"
    assert ok[-1].startswith("handshake on port")
