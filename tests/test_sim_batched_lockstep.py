"""The lock-step engine (companion/sim/batched_lockstep.py: offline.ClosedLoop per run, the
airframes stepped together by the compiled rigid_kernel) against the scalar engine, with
``plant.delays`` on (mocap latency and rate, telemetry delay and rate, set-point delay, gyro and
attitude-estimate noise), the mocap measurement path, each run its own delay factors and seed:
the records are offline.simulate's, bit for bit, for both inner loops, ``proposed`` and
``quad``, the designed profile's options (reference preview, drag feed-forward) and the robust
profile; run_montecarlo takes it by default for these configs and gives the scalar pool's
results and supervisor verdicts."""

from __future__ import annotations

import numpy as np
import pytest

from companion.config import load_config
from companion.model.sensing import Normals
from companion.sim.scenarios import with_scenario

DELAYS = [
    "plant.delays.mocap_latency_s=0.012",
    "plant.delays.mocap_rate_hz=120",
    "plant.delays.attitude_delay_s=0.004",
    "plant.delays.attitude_rate_hz=50",
    "plant.delays.setpoint_delay_s=0.004",
    "plant.delays.gyro_noise=[0.14,0.07,0.03]",
    "plant.delays.attitude_noise_deg=1.5",
    "plant.delays.attitude_noise_tau_s=0.05",
]


def _cfg(inner: str, controller: str = "proposed", profile: str | None = None, dur: float = 2.0):  # noqa: ANN202
    deployment, preset = (
        ("px4_mocap", "px4-sih") if inner == "px4" else ("ardupilot_mocap", "ardupilot-quad")
    )
    over = [*DELAYS, f"controller.type={controller}", "sim.measurement=mocap"]
    if profile == "robust":
        deployment, over = "robust", ["plant.model=rigid-body", *over]
    if controller == "proposed" and profile != "robust":
        # the designed profile's options (docs/preview.md)
        over += ["controller.reference_preview_s=0.2", "controller.drag_ff=1.0"]
    cfg = load_config(deployment, over, vehicle_preset=preset).config
    return with_scenario(cfg, "circle", [f"scenario.duration={dur}", "scenario.steady_after=0.5"])


def test_normals_take_is_three_calls() -> None:
    a, b = Normals("gyro:3"), Normals("gyro:3")
    a.three(), b.three()
    for n in (5, 1024, 3000):
        assert (a.take(n) == np.array([b.three() for _ in range(n)])).all()
    assert a.three() == b.three()


@pytest.mark.parametrize(
    ("inner", "controller", "profile"),
    [
        ("px4", "proposed", None),
        ("px4", "quad", None),
        ("ardupilot", "proposed", None),
        ("ardupilot", "quad", None),
        ("px4", "proposed", "robust"),
    ],
)
def test_lockstep_equals_scalar_per_run(inner: str, controller: str, profile: str | None) -> None:
    """Three draws (plant errors, delay and noise factors, seeds): every record equals
    offline.simulate's exactly, and the runs differ from each other."""
    pytest.importorskip("numba")
    from companion.sim.batched_lockstep import simulate_lockstep, unsupported_lockstep
    from companion.sim.montecarlo import apply_sample, draw_samples
    from companion.sim.offline import simulate

    cfg = _cfg(inner, controller, profile)
    assert cfg.sim.measurement == "mocap" and unsupported_lockstep(cfg) == []
    ss = draw_samples(3, 11, 0.3)
    cfgs = [apply_sample(cfg, s) for s in ss]
    assert len({c.plant.delays.mocap_latency_s for c in cfgs}) == 3
    res = simulate_lockstep(cfgs, [s.seed for s in ss])
    rmse = []
    for s, c, b in zip(ss, cfgs, res):
        a = simulate(c, seed=s.seed)
        assert b is not None and not isinstance(b, BaseException)
        assert a.diverged == b.diverged and a.min_tension_n == b.min_tension_n
        for k in ("p_L", "v_L", "q_sp", "thrust", "tension", "dist_F_true", "q"):
            x, y = getattr(a.record, k), getattr(b.record, k)
            assert x.shape == y.shape and np.array_equal(x, y, equal_nan=True), k
        d = a.record.p_L - b.record.p_L
        assert np.sqrt(np.mean(np.sum(d * d, axis=1))) <= 1e-9
        rmse.append(np.sqrt(np.mean(np.sum((a.record.p_L - a.record.p_d) ** 2, axis=1))))
    assert np.ptp(rmse) > 1e-4


def test_lockstep_without_noise_and_slack_and_errors() -> None:
    """Delays without IMU noise (no normals drawn) equal the scalar engine; a run whose scalar
    code raises comes back as that exception, the others are unaffected."""
    pytest.importorskip("numba")
    from companion.sim.batched_lockstep import simulate_lockstep
    from companion.sim.offline import simulate

    cfg = _cfg("px4", dur=1.0)
    cfg.plant.delays.gyro_noise = (0.0, 0.0, 0.0)
    cfg.plant.delays.attitude_noise_deg = 0.0
    bad = cfg.model_copy(deep=True)
    bad.plant.ardupilot.ATC_ANGLE_BOOST = 1
    bad.mavlink.autopilot = "ardupilot"
    bad.thrust_model.angle_boost = "refuse"
    with pytest.raises(ValueError, match="ATC_ANGLE_BOOST"):
        simulate_lockstep([cfg, bad], [1, 2])
    res = simulate_lockstep([cfg, cfg], [1, 2])
    for sd, b in zip((1, 2), res):
        a = simulate(cfg, seed=sd)
        assert np.array_equal(a.record.p_L, b.record.p_L)


def test_montecarlo_takes_lockstep_and_equals_the_scalar_pool() -> None:
    """run_montecarlo on a delayed, noisy, mocap config: the lock-step engine by default, the
    scalar pool's per-run results (RMSE, failures, supervisor verdicts) with ``--engine
    scalar``; a tight tracking bound makes the supervisor hand some runs back."""
    pytest.importorskip("numba")
    from companion.sim.montecarlo import choose_engine, run_montecarlo

    cfg = _cfg("px4", dur=2.0)
    cfg.supervisor.track_err_max_m = 0.05
    assert choose_engine(cfg, "batched") == ("lockstep", [])
    st: dict = {}
    rb = run_montecarlo(cfg, 4, seed=5, progress=False, engine="batched", stats=st)
    rs = run_montecarlo(cfg, 4, seed=5, progress=False, engine="scalar")
    assert st["engine"] == "lockstep" and st["scalar_reruns"] == 0
    for a, b in zip(rb, rs):
        assert {k: v for k, v in a.items() if k != "wall_time_s"} == {
            k: v for k, v in b.items() if k != "wall_time_s"
        }
    assert any(a["would_abort"] for a in rb)
