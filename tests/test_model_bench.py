"""models/bench.py honours the bench contract (structure only; no timing is asserted)."""
from __future__ import annotations

import json
import math

import pytest

from models import bench


@pytest.mark.slow
def test_bench_tables_follow_the_contract():
    tables = bench.run(quick=True)
    assert isinstance(tables, list) and tables
    for t in tables:
        assert set(t) == {"title", "columns", "rows", "notes"}
        assert isinstance(t["title"], str) and t["title"] and isinstance(t["notes"], str)
        assert t["rows"] and all(len(r) == len(t["columns"]) for r in t["rows"])
        for r in t["rows"]:
            med, best = r[1], r[2]
            assert math.isfinite(med) and 0 < best <= med
        json.dumps(t)  # cli's --json must be able to save it
    labels = " ".join(r[0] for r in tables[0]["rows"])
    for what in ("build", "pose space", "alpha space", "forward kinematics", "mass matrix"):
        assert what in labels
