"""Errors raised by the pipeline runner.

Every expected failure (a bad config, a missing input, a stage busy in another process) is a
`PipelineError`; the CLI prints its message without a traceback. Anything else is a bug and
keeps its traceback.
"""

from __future__ import annotations


class PipelineError(Exception):
    """Base class of the runner's expected errors."""


class ConfigError(PipelineError):
    """A config file, preset or override is invalid (unknown key, wrong type, bad value)."""


class StageError(PipelineError):
    """A stage is unknown, busy in another process, or its inputs are missing."""
