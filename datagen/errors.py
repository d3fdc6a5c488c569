"""Errors of the datagen package: every expected failure is a `DatagenError` whose message
names the problem and how to fix it."""

from __future__ import annotations


class DatagenError(Exception):
    """Base class of datagen's expected errors."""


class MeshError(DatagenError):
    """A mesh file cannot be used as an object (empty, non-finite, zero volume, not closable)."""


class ObjectSetError(DatagenError):
    """An object set is unknown, empty, or its manifest is invalid."""


class SimulationError(DatagenError):
    """A scene could not be simulated to a stable rest within the configured limits."""


class RenderError(DatagenError):
    """No headless OpenGL backend works."""


class DatasetError(DatagenError):
    """A dataset folder is missing, incomplete or invalid."""
