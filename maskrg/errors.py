"""Errors of the maskrg package: every expected failure is a `MaskRGError` whose message names
the problem and how to fix it."""

from __future__ import annotations


class MaskRGError(Exception):
    """Base class of maskrg's expected errors."""


class DataError(MaskRGError):
    """A dataset folder, split or image is missing or malformed."""


class CheckpointError(MaskRGError):
    """A checkpoint file is missing, corrupt or of another format."""


class TrainingError(MaskRGError):
    """Training cannot go on (a non-finite loss, an unusable configuration)."""
