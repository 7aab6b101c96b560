"""Operator requests and latched conditions between ticks, as one immutable value.

Requests arrive between ticks (``request_hold`` from the dashboard, ``link_lost`` from the
pipeline); the safety rules read and replace them once per tick (``safety.judge``), so a
request is acted on at a defined point of a tick and never half-applied.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Requests:
    """Operator requests and latched conditions, as they stand between ticks."""

    hold: str | None = None
    resume: bool = False
    land: str | None = None
    link_lost: str | None = None
    deferred_land: str | None = None  # a land/low-battery reason waiting for the push's outcome
    deferred_hold: str | None = None  # a hold waiting for the push's outcome
