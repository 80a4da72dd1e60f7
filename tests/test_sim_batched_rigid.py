"""The batched rigid-body + PX4 engine (companion/sim/rigid_kernel.py, batched_rigid.py) against
the scalar engine: the kernel run as Python equals Airframe.step bit for bit; compiled by numba
over a batch, every run's closed-loop result equals offline.simulate's for its own config
(px4_mocap on px4-sih, ``proposed`` and ``quad``, several seeds and plant errors)."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.config import load_config
from companion.config.core import LoopDelays
from companion.geometry import attitude_from_b3
from companion.model.airframe import Airframe
from companion.model.inner_loop.base import AttitudeTarget
from companion.sim import rigid_kernel as rk
from companion.sim.scenarios import with_scenario

SEEDS = [1, 2, 7]
FACTORS = {
    "load_mass": np.array([1.0, 1.25, 0.75]),
    "cable_length": np.array([1.0, 0.8, 1.2]),
    "quad_mass": np.array([1.0, 1.15, 0.85]),
    "thrust_scale": np.array([1.0, 0.8, 1.2]),
}


def _px4_cfg(  # noqa: ANN202
    controller: str, scenario: str = "circle-noise", duration: float = 3.0, inner: str = "px4"
):
    """px4_mocap on px4-sih (``inner`` ardupilot: ardupilot_mocap on ardupilot-quad) with the
    truth measurement and the ideal loop (no plant.delays)."""
    deployment, preset = (
        ("px4_mocap", "px4-sih") if inner == "px4" else ("ardupilot_mocap", "ardupilot-quad")
    )
    cfg = load_config(
        deployment,
        overrides=["sim.measurement=truth", f"controller.type={controller}"],
        vehicle_preset=preset,
    ).config
    cfg = with_scenario(
        cfg, scenario, [f"scenario.duration={duration}", "scenario.steady_after=1.0"]
    )
    cfg.plant.delays = LoopDelays()
    return cfg


@pytest.mark.parametrize("noise", [False, True])
@pytest.mark.parametrize("inner", ["px4", "ardupilot"])
def test_kernel_as_python_equals_the_scalar_airframe(inner: str, noise: bool) -> None:
    """Open loop, a moving set point, four runs with different load mass and thrust scale: the
    kernel's state after every 10 ms step is Airframe's, exactly (both inner loops; with
    ``noise`` through plant.delays' IMU noise, each run its own seed and noise levels)."""
    base = _px4_cfg("proposed", inner=inner)
    afs, twins, rows = [], [], []
    for i in range(4):
        c = base.model_copy(deep=True)
        c.plant.load_mass *= 1.0 + 0.1 * i
        c.plant.thrust_scale *= 1.0 - 0.05 * i
        if noise:
            c.plant.delays.gyro_noise = (0.1 + 0.02 * i, 0.05, 0.03 * (i % 2))
            c.plant.delays.attitude_noise_deg = 1.5 * (i != 2)
        af = Airframe(c, personality=inner, disturbances=False, seed=i)
        af.reset((0.0, 0.0, -2.0))
        afs.append(af)
        # The kernel's run: its own airframe (the same seed) for the rows and the noise draws.
        twin = Airframe(c, personality=inner, disturbances=False, seed=i)
        twin.reset((0.0, 0.0, -2.0))
        twins.append(twin)
        rows.append(rk.pack_run(twin))
    S = np.array([r[0] for r in rows])
    P = np.array([r[1] for r in rows])
    step = rk.kernel(compiled=False)
    TQ, DQ = np.zeros((4, 10, 5)), np.zeros((4, 10, 3))
    NZ, REC = np.zeros((4, 10, 6)), np.zeros((4, 10, rk.R_SIZE))
    moved = 0.0
    for k in range(100):
        t = k * 0.01
        for i, af in enumerate(afs):
            tilt = 0.2 * math.sin(2.0 * t + i)
            q = attitude_from_b3((math.sin(tilt), -0.5 * math.sin(tilt), math.cos(tilt)), 0.1 * i)
            thr = 0.45 + 0.1 * math.sin(3.0 * t)
            NZ[i] = rk.noise_normals(twins[i], 10)
            af.step(AttitudeTarget(q, thr), 0.01)
            TQ[i, :, :4], TQ[i, :, 4] = q, thr
        step(S, P, TQ, DQ, 0.01, 10, NZ, REC)
        for i, af in enumerate(afs):
            assert list(REC[i, -1, rk.R_X : rk.R_X + 15]) == list(af.plant.x)
            if af.sensing is not None:
                assert tuple(S[i, rk.S_AERR : rk.S_AERR + 3]) == af.sensing.att_err.x
            assert list(S[i, rk.S_X : rk.S_X + 15]) == list(af.plant.x)
            assert tuple(S[i, rk.S_ATT : rk.S_ATT + 4]) == af.plant.att
            assert tuple(S[i, rk.S_RATES : rk.S_RATES + 3]) == af.plant.rates
            if inner == "px4":
                assert tuple(S[i, rk.S_OUT : rk.S_OUT + 4]) == af.inner.out
            else:
                assert tuple(S[i, rk.A_OUT : rk.A_OUT + 4]) == af.inner._out
                assert S[i, rk.M_HOVER] == af.inner.motors.throttle_hover
        moved = max(moved, abs(afs[0].plant.x[0]))
    assert moved > 0.05  # the set point really moved the vehicle


def test_pack_run_refuses_other_inner_loops() -> None:
    cfg = _px4_cfg("proposed")
    cfg.plant.inner_loop = "identified"
    af = Airframe(cfg, personality="px4")
    af.reset((0.0, 0.0, -2.0))
    with pytest.raises(ValueError, match="PX4"):
        rk.pack_run(af)


@pytest.mark.parametrize(
    ("controller", "inner"),
    [("proposed", "px4"), ("quad", "px4"), ("proposed", "ardupilot"), ("quad", "ardupilot")],
)
def test_batched_rigid_equals_scalar_per_run(controller: str, inner: str) -> None:
    """circle-noise (measurement noise, disturbances, turbulence), three seeds with +-25 % plant
    errors: steady RMSE, tilt, minimum tension and the load's trajectory equal the scalar
    engine's per run to <= 1e-9 (PX4 and ArduPilot inner loops)."""
    pytest.importorskip("numba")
    from companion.sim.batched import simulate_batch, unsupported
    from companion.sim.metrics import compute_metrics
    from companion.sim.montecarlo import Sample, apply_sample
    from companion.sim.offline import simulate

    cfg = _px4_cfg(controller, inner=inner)
    assert unsupported(cfg) == []
    b = simulate_batch(cfg, SEEDS, FACTORS, record=True)
    assert not b.needs_scalar.any() and not b.diverged.any()
    for i, sd in enumerate(SEEDS):
        s = Sample(index=i, seed=sd, **{k: float(v[i]) for k, v in FACTORS.items()})
        res = simulate(apply_sample(cfg, s), seed=sd)
        m = compute_metrics(res, steady_after=cfg.scenario.steady_after)
        assert abs(m["rmse_steady_m"] - b.rmse_steady_m[i]) <= 1e-9
        assert abs(m["max_tilt_deg"] - b.max_tilt_deg[i]) <= 1e-9
        assert abs(m["min_tension_n"] - b.min_tension_n[i]) <= 1e-9
        assert b.steps[i] == len(res.record.t)
        assert np.abs(res.record.p_L - b.p_L[:, i, :]).max() <= 1e-9
    # the runs differ from each other (the per-run errors and seeds are flown)
    assert np.ptp(b.rmse_steady_m) > 1e-3


def test_montecarlo_runs_rigid_px4_on_the_batched_engine() -> None:
    """run_montecarlo picks the batched engine for this config and gets the scalar pool's
    results; with plant.delays on it takes the lock-step engine; the identified inner loop
    runs on neither and it says why; the ArduPilot inner loop runs batched."""
    pytest.importorskip("numba")
    from companion.sim.montecarlo import choose_engine, run_montecarlo

    cfg = _px4_cfg("proposed", duration=2.0)
    st: dict = {}
    rb = run_montecarlo(cfg, 3, seed=4, progress=False, engine="batched", stats=st)
    rs = run_montecarlo(cfg, 3, seed=4, progress=False, engine="scalar")
    # Runs the supervisor screen flags are re-flown on the scalar engine (its verdict); the
    # others come from the batched engine.
    assert st["engine"] == "batched" and st["scalar_reruns"] < 3
    for a, b in zip(rb, rs):
        assert (a["seed"], a["failed"]) == (b["seed"], b["failed"])
        assert a.get("would_abort") == b.get("would_abort")
        assert abs(a["rmse_steady_m"] - b["rmse_steady_m"]) <= 1e-9
    delayed = load_config(
        "px4_mocap", overrides=["sim.measurement=truth"], vehicle_preset="px4-sih"
    )
    assert choose_engine(delayed.config, "batched") == ("lockstep", [])
    ident = _px4_cfg("proposed")
    ident.plant.inner_loop = "identified"
    used, why = choose_engine(ident, "batched")
    assert used == "scalar" and any("inner_loop" in w for w in why)
    assert choose_engine(_px4_cfg("proposed", inner="ardupilot"), "batched")[0] == "batched"


def test_compiled_pow2_equals_python_power() -> None:
    """The rigid engine's ``a ** 2`` (numba through libm pow) is Python's ``**`` bit for bit,
    also where ``a * a`` differs by an ulp (the values below include such cases)."""
    pytest.importorskip("numba")
    p2 = rk.pow2()
    assert p2 is not None
    rng = np.random.default_rng(3)
    a = np.concatenate([rng.normal(0.0, 1.0, 20000), rng.normal(0.0, 1e-3, 20000)])
    ref = np.array([v**2 for v in a.tolist()])
    assert (ref != a * a).any()  # the case the compiled pow must keep
    assert np.array_equal(p2(a), ref)


@pytest.mark.parametrize("profile", ["px4_mocap", "robust"])
def test_supervisor_verdicts_come_from_the_batch_and_equal_the_scalar_engine(
    profile: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """+-30 % draws on circle-noise: many runs exceed the tracking-error bound. Their
    verdicts (check, time, reason) come from the batch's own steps, none is re-flown on the
    scalar engine, and each equals the scalar engine's; the replay that skips ``assess`` before
    the screen's first flag gives the step-by-step feed's verdicts."""
    pytest.importorskip("numba")
    from companion.runtime.supervisor import Supervisor
    from companion.sim.batched_rigid import simulate_batch_rigid
    from companion.sim.montecarlo import FACTORS, draw_samples, run_montecarlo

    if profile == "robust":  # its prefilter: loop 1's position is the filtered one
        cfg = load_config(
            "robust", ["plant.model=rigid-body", "sim.measurement=truth"], vehicle_preset="px4-sih"
        ).config
        cfg = with_scenario(cfg, "circle-noise", ["scenario.duration=4.0"])
        cfg.plant.delays = LoopDelays()
        n = 6
    else:
        cfg = _px4_cfg("proposed", duration=4.0)
        cfg.supervisor.track_err_max_m = 0.35  # about half the runs handed back (all flagged)
        n = 10
    st: dict = {}
    rb = run_montecarlo(cfg, n, seed=5, progress=False, engine="batched", stats=st)
    rs = run_montecarlo(cfg, n, seed=5, progress=False, engine="scalar")
    assert st["engine"] == "batched" and st["scalar_reruns"] == 0
    vb = [r["would_abort"] for r in rb]
    assert vb == [r["would_abort"] for r in rs]
    if profile == "robust":  # on px4-sih every draw is handed back (floor margin, saturation)
        assert all(v is not None for v in vb)
    else:
        assert 0 < sum(v is not None for v in vb) < n
    ss = draw_samples(n, 5, 0.3)
    fac = {k: np.array([getattr(s, k) for s in ss]) for k in FACTORS}
    seeds = [s.seed for s in ss]
    calls = [0]
    assess = Supervisor.assess

    def counted(self, *a, **k):  # noqa: ANN001, ANN002, ANN003, ANN202
        calls[0] += 1
        return assess(self, *a, **k)

    monkeypatch.setattr(Supervisor, "assess", counted)
    quiet = simulate_batch_rigid(cfg, seeds, fac, quiet=True)
    n_quiet, calls[0] = calls[0], 0
    full = simulate_batch_rigid(cfg, seeds, fac, quiet=False)
    assert quiet.verdicts == full.verdicts == vb
    assert n_quiet < calls[0]  # the quiet steps were skipped


_CACHE_PROBE = """
import numpy as np
from companion.sim import rigid_kernel as rk
f = rk._compiled_pow()
f(np.ones(3), 2.0)
print(sum(f.stats.cache_hits.values()), sum(f.stats.cache_misses.values()))
"""


def test_numba_cache_is_dropped_when_a_compiled_in_source_changes(tmp_path: Path) -> None:
    """numba keys its cache on rigid_kernel.py alone; ardupilot.py's and geometry.py's functions
    are compiled in too, so a changed stamp of theirs must force a recompile, not a stale load."""
    pytest.importorskip("numba")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    root = Path(rk.__file__).resolve().parents[2]
    env["PYTHONPATH"] = f"{root}{os.pathsep}{env.get('PYTHONPATH', '')}"

    def probe() -> tuple[int, int]:
        out = subprocess.run(
            [sys.executable, "-c", _CACHE_PROBE],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
            check=True,
        ).stdout.split()
        return int(out[-2]), int(out[-1])

    assert probe() == (0, 1)  # compiled, written to the cache
    assert probe() == (1, 0)  # loaded from it
    (stamp,) = tmp_path.rglob("rigid_kernel.pow_batch.deps")
    assert stamp.read_text() == rk._dependency_stamp()
    stamp.write_text("an older ardupilot.py")
    assert probe() == (0, 1)  # recompiled, not the stale machine code
    assert stamp.read_text() == rk._dependency_stamp()
    assert probe() == (1, 0)
