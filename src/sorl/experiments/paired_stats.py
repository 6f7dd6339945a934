"""The name committed protocols cite (docs/results/*/PROTOCOL.md); the code is
:mod:`sorl.experiments.analysis.paired_stats`."""

from sorl.experiments.analysis.paired_stats import *  # noqa: F403
