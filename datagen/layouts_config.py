"""Typed config of the `layouts` stage (singulated layouts: the scorer's M ceiling).

Its own module, so that loading a config does not import the simulator.
"""

from __future__ import annotations

from dataclasses import dataclass

from common.config_fields import documented, require_within


@dataclass(frozen=True)
class LayoutsConfig:
    """Heaps' worth of objects laid out apart on the table: what eval-maskrg scores as the M
    ceiling (no push can make a heap easier to segment than its objects lying alone)."""

    count: int = documented(
        20, "heaps whose objects are laid out apart (each over as many layouts as it needs)"
    )
    gap_m: float = documented(
        0.02, "least free space between the bounding circles of neighbouring objects"
    )
    max_attempts: int = documented(
        8, "attempts (fresh derived seeds) per layout before it is an error"
    )

    def __post_init__(self) -> None:
        if self.count < 1 or self.max_attempts < 1:
            raise ValueError("layouts.count and layouts.max_attempts must be >= 1")
        require_within(self, "gap_m", 0.0, 0.2)
