"""The twelve measured materials of Jensen et al. 2001 (Fig. 5), read from the package's CSV.

Units: mm^-1.  No numpy here, so that the command line can list the names
without importing the physics (``layerlux --help``).
"""

from __future__ import annotations

import csv
from functools import lru_cache
from importlib import resources
from typing import Any

__all__ = ["preset_table", "preset_names"]


@lru_cache(maxsize=1)
def preset_table() -> dict[str, dict[str, Any]]:
    """name -> {"sigma_s_prime": [r, g, b], "sigma_a": [r, g, b], "eta": float}."""
    text = resources.files("layerlux.profiles").joinpath("data/jensen2001_materials.csv").read_text(encoding="utf-8")
    rows = [line for line in text.splitlines() if line.strip() and not line.startswith("#")]
    out: dict[str, dict[str, Any]] = {}
    for row in csv.DictReader(rows):
        out[row["name"]] = {
            "sigma_s_prime": [float(row[f"sigma_s_prime_{c}"]) for c in "rgb"],
            "sigma_a": [float(row[f"sigma_a_{c}"]) for c in "rgb"],
            "eta": float(row["eta"]),
        }
    return out


def preset_names() -> list[str]:
    """Names of the twelve measured materials of Jensen et al. 2001 (Fig. 5)."""
    return sorted(preset_table())
