"""Algorithms and avoidances come from their registries: the names, config sections, options and
choices follow, and a new algorithm is one new module."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
from pathlib import Path

import sorl.algorithms as algorithms
from sorl.config import ALGOS, SurvivalConfig, TrainConfig, field_docs
from sorl.survival import avoid


def test_every_registered_algorithm_has_a_section_and_an_so_version() -> None:
    assert algorithms.ALGORITHMS == ("ddpg", "td3", "sac")
    assert (*algorithms.ALGORITHMS, *(f"so-{a}" for a in algorithms.ALGORITHMS)) == ALGOS
    names = [f.name for f in dataclasses.fields(TrainConfig)]
    for a in algorithms.ALGORITHMS:
        assert a in names and isinstance(getattr(TrainConfig(), a), algorithms.config_class(a))
    # a field redeclared to change its default keeps the shared docstring
    docs = field_docs(algorithms.config_class("ddpg"))
    assert docs["actor_lr"] == "Adam learning rate of the actor."


def test_the_avoidance_choices_are_the_registry() -> None:
    hint = SurvivalConfig.__annotations__["avoid"]
    assert "_AVOIDANCES" in hint  # evaluated from the registry, not written out
    for name in ("paper", "reflect", "negate", "brake", "min-danger"):
        assert name in avoid.REGISTRY and SurvivalConfig(avoid=name).avoid == name


NEW_ALGORITHM = '''
from dataclasses import dataclass

from sorl.algorithms.base import register
from sorl.algorithms.ddpg import DDPGConfig


@register("ddpg2")
@dataclass
class DDPG2Config(DDPGConfig):
    """DDPG under another name: what a new algorithm module looks like."""

    tau: float = 5e-3
'''


def test_a_new_algorithm_is_one_new_module(tmp_path: Path) -> None:
    src = Path(algorithms.__file__).parents[2]  # the directory that holds the sorl package
    shutil.copytree(src / "sorl", tmp_path / "sorl", ignore=shutil.ignore_patterns("__pycache__"))
    (tmp_path / "sorl" / "algorithms" / "ddpg2.py").write_text(NEW_ALGORITHM)
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    rd = tmp_path / "run"
    cmd = [sys.executable, "-m", "sorl.cli", "train", "--algo", "so-ddpg2", "--steps", "300",
           "--warmup-steps", "50", "--eval-every", "0", "--run-dir", str(rd), "--progress",
           "false", "--log-every-s", "0", "--tensorboard", "false", "--ddpg2.actor-hidden", "16",
           "16", "--ddpg2.critic-hidden", "16", "16", "--json"]  # fmt: skip
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "[ddpg2]" in (rd / "config.toml").read_text()
    assert (rd / "summary.json").exists()
    helped = subprocess.run([sys.executable, "-m", "sorl.cli", "train", "--help"], env=env,
                            capture_output=True, text=True, timeout=120)  # fmt: skip
    assert "--ddpg2.tau" in helped.stdout and "so-ddpg2" in helped.stdout
