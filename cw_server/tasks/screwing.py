"""screwing tasks. Being written: see issue 3."""
from __future__ import annotations

FACTORIES: dict = {}
