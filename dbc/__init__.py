"""The project's CAN database (``v2c2v.dbc``) and signal maps for foreign DBCs.

The DBC implements ``shared/contracts/can-signals.md``: names, units, ranges,
resolutions, rolling counters and cycle times.  Code finds the files through
:data:`DBC_PATH` and :data:`MAPS_DIR` so that an installed package and a source
checkout behave the same.
"""
from __future__ import annotations

from pathlib import Path

DBC_DIR = Path(__file__).resolve().parent
DBC_PATH = DBC_DIR / "v2c2v.dbc"
MAPS_DIR = DBC_DIR / "maps"

__all__ = ["DBC_DIR", "DBC_PATH", "MAPS_DIR"]
