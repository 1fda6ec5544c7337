"""jaxho's own errors: one base, :class:`JaxhoError`, whose message names the problem.

Each also derives from the built-in error it refines (a bad task is a ``ValueError``, a missing
store entry a ``RuntimeError``), so callers that caught those before still do. The command line
catches :class:`JaxhoError` once and prints its message as one line (exit status 2); a solver that
fails is a result (status, iterations), never an exception.

This module imports nothing, so the command line can catch these without loading JAX.
"""

from __future__ import annotations


class JaxhoError(Exception):
    """Base of every error jaxho raises for bad input: configs, tasks, stores, checkpoints, models."""


class ConfigError(JaxhoError, ValueError):
    """A config file or value that cannot be used: missing file, unknown key, value out of range."""


class TaskError(JaxhoError, ValueError):
    """A task (or task file) of the wrong shape, with non-finite entries or outside its state box."""


class StoreError(JaxhoError, RuntimeError):
    """A store that is missing, damaged, or made with another config or seed (:mod:`jaxho.data.store`)."""


class OutputError(JaxhoError, NotADirectoryError):
    """A place to write results that cannot be used: a file where a directory is needed (:mod:`jaxho.paths`)."""
