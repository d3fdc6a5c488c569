"""Helpers of the typed stage configs: a field with its documentation, range checks, and
parameter records filled from a config section.

Each field's `help` metadata is its documentation (printed by `pipelines config STAGE`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import field, fields
from typing import Any, TypeVar

T = TypeVar("T")


def documented(default: Any, text: str) -> Any:
    """A dataclass field with a default and its `help` text."""
    return field(default=default, metadata={"help": text})


def documented_factory(factory: Callable[[], Any], text: str) -> Any:
    """A dataclass field whose default is made by `factory` (a mutable or nested default)."""
    return field(default_factory=factory, metadata={"help": text})


def require_within(cfg: object, name: str, low: float, high: float) -> None:
    """Raise a ValueError naming the field when cfg.<name> is outside [low, high]."""
    value = getattr(cfg, name)
    if not low <= value <= high:
        raise ValueError(f"{name} must be in [{low}, {high}], got {value}")


def params_from_config(cls: type[T], cfg: object, renamed: Mapping[str, str]) -> T:
    """The dataclass `cls` (a stage's parameter record) filled from a config section: each field
    from the config field of the same name, or of the name `renamed` maps it to."""
    return cls(**{f.name: getattr(cfg, renamed.get(f.name, f.name)) for f in fields(cls)})
