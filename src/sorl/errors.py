"""Typed exceptions. The CLI turns each into a one-line message and exit status 2."""

from __future__ import annotations


class SorlError(Exception):
    """Base class of every error sorl raises on purpose; the message names the fix."""


class ConfigError(SorlError, ValueError):
    """A configuration value is invalid (unknown name, negative size, bad type)."""


class EnvError(SorlError, ValueError):
    """The environment cannot be used (unknown id, discrete actions, NaN observation)."""


class ResumeError(SorlError):
    """A run directory cannot be resumed with the given configuration."""


class NonFiniteLossError(SorlError, FloatingPointError):
    """A loss became NaN or infinite; the last good checkpoint is kept on disk."""


class CheckpointError(SorlError, OSError):
    """A checkpoint could not be written or read (disk full, corrupt file)."""


class SimulatorError(SorlError, RuntimeError):
    """A simulator could not be (re)started after bounded retries (TORCS died at every reset)."""
