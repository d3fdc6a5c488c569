"""Errors of the pushdqn package: every expected failure is a `PushDQNError` whose message names
the problem and how to fix it.

`pushdqn.heaps.HeapError` (a missing or mismatched heap file) predates this module and stays a
`ValueError` in pushdqn.heaps.
"""

from __future__ import annotations


class PushDQNError(Exception):
    """Base class of pushdqn's expected errors."""


class BenchmarkError(PushDQNError):
    """A benchmark that cannot run as configured (missing heaps, unknown policy, a folder of
    another benchmark, ...)."""


class CheckpointError(PushDQNError):
    """A Q-network checkpoint is missing, truncated, of another format or of an older version."""
