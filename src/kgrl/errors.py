"""Errors that kgrl raises for bad input. Each message names the thing that was wrong and the fix."""

from __future__ import annotations


class KgrlError(Exception):
    """Base class: the CLI prints these as one line, without a traceback."""


class KnowledgeNotFoundError(KgrlError, KeyError):
    """A knowledge name that is neither registered nor an importable ``module:attribute``."""

    def __str__(self) -> str:  # KeyError would otherwise quote the message
        return str(self.args[0]) if self.args else ""


class KnowledgeOutputError(KgrlError, ValueError):
    """A knowledge function returned something of the wrong shape, dtype or range."""


class KnowledgeSpaceError(KgrlError, ValueError):
    """A knowledge speaks for an action space other than the environment's."""


class EnvNotFoundError(KgrlError, ValueError):
    """An environment id that Gymnasium does not know."""


class RunDirError(KgrlError, FileNotFoundError):
    """A run directory (or the model inside it) that is missing or corrupt."""


class RunDirInUseError(RunDirError):
    """A run directory another process is writing (it holds the directory's lock)."""


class ConfigError(KgrlError, ValueError):
    """A preset or config file with an unknown key or a bad value."""


class ObservationSpaceError(KgrlError, ValueError):
    """A model asked to act in an environment whose observations it cannot read."""


class CheckpointError(KgrlError, OSError):
    """A checkpoint that cannot be written (a full disk) or read (missing, corrupt, incompatible)."""


class CheckpointIncompatibleError(CheckpointError):
    """A checkpoint that is whole but cannot be read with the packages installed here (a class it pickled
    moved or went): it is left in place, to be read once the packages are the ones that wrote it."""


class KnowledgeError(KgrlError, RuntimeError):
    """A knowledge function that raised while the policy called it."""


class TrainingStopped(KgrlError, RuntimeError):
    """Training stopped by a failure it cannot go on from (a knowledge function); its checkpoints stay."""


class TrainingInterrupted(KgrlError):
    """Training stopped on request (Ctrl-C or SIGTERM) after writing a checkpoint."""


class RegulationNotFoundError(KgrlError, KeyError):
    """A regulation name that is neither registered nor an importable ``module:attribute``."""

    def __str__(self) -> str:  # KeyError would otherwise quote the message
        return str(self.args[0]) if self.args else ""


class RegulationError(KgrlError, ValueError):
    """A regulation that returned a bad mask, or regulations that together allow no action in a state."""
