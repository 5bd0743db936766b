"""Scripted exploration experts (privileged state). Being written: see issue 3."""
from __future__ import annotations

EXPERTS: dict = {}
