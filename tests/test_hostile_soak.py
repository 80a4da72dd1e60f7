"""Opt-in soak (``pytest -m slow`` or ``SOAK=1``): one minute of the simulated vehicle and
``companion run`` at 250 Hz as real processes over loopback (tools/soak.py; the 10-minute run is
``python tools/soak.py``). Memory must stay flat; late cycles are reported, not asserted (they
depend on what else the machine runs)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_soak_one_minute_flat_memory(request: pytest.FixtureRequest, tmp_path: Path) -> None:
    markexpr = request.config.getoption("markexpr") or ""
    if "slow" not in markexpr or "not slow" in markexpr:
        if not os.environ.get("SOAK"):
            pytest.skip("soak: opt in with -m slow or SOAK=1")
    sys.path.insert(0, str(ROOT / "tools"))
    import soak

    res = soak.run_soak(1.0, 250.0, 5.0, tmp_path, settle_s=20.0)
    v = res.verdict
    print(f"\nsoak 1 min: {v}")
    assert res.summary is not None and res.summary["aborts"] == 0, res.summary
    assert v["engaged_to_the_end"], v
    assert v["rows"] > 0.9 * 250 * 55
    for name in ("vehicle", "runtime"):
        assert abs(v[f"rss_{name}_slope_mb_per_min"]) < 2.0, v
