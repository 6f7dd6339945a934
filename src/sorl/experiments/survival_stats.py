"""The name committed protocols cite (docs/results/*/PROTOCOL.md); the code is
:mod:`sorl.experiments.analysis.survival_stats`."""

from sorl.experiments.analysis.survival_stats import *  # noqa: F403
