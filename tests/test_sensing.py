"""plant.delays (issue 16 item 1): the delay line, the noise processes, and the offline simulator
flying them (companion/model/sensing.py, companion/sim/offline.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.config import load_config
from companion.config.core import LoopDelays
from companion.model.sensing import AttitudeError, DelayLine, GyroNoise, ImuSensing, Normals, scaled
from companion.sim.metrics import compute_metrics
from companion.sim.offline import simulate
from companion.sim.scenarios import with_scenario


# -- the delay line --------------------------------------------------------------------------
def _step_through(latency: float, rate: float | None, t_step: float, dt: float = 0.001):
    """Offer a unit step at ``t_step`` every ``dt``; return (first time get() sees it, captures)."""
    line: DelayLine[float] = DelayLine(latency, rate)
    seen = None
    captures = []
    for k in range(1000):
        t = k * dt
        if line.offer(t, 1.0 if t >= t_step - 1e-12 else 0.0):
            captures.append(t)
        v = line.get(t)
        if seen is None and v == 1.0:
            seen = t
    return seen, captures


def test_delay_line_step_appears_latency_after_its_capture_at_the_rate():
    # 100 Hz samples on the 1 kHz offers: captures at 0, 10, 20 ms ...; the step at 103 ms is
    # first captured at 110 ms and must appear exactly 20 ms later, not one offer earlier.
    seen, caps = _step_through(0.020, 100.0, 0.103)
    assert np.allclose(np.diff(caps), 0.010)
    assert seen == pytest.approx(0.130, abs=1e-9)
    # Without a rate every offer is a sample: the step appears exactly the latency later.
    seen, caps = _step_through(0.040, None, 0.1)
    assert len(caps) == 1000
    assert seen == pytest.approx(0.140, abs=1e-9)
    # Zero latency, no rate: what was offered now.
    seen, _ = _step_through(0.0, None, 0.1)
    assert seen == pytest.approx(0.1, abs=1e-9)


def test_delay_line_holds_between_samples_and_reports_nothing_too_young():
    line: DelayLine[float] = DelayLine(0.005, 50.0)
    line.offer(0.0, 1.0)
    assert line.get(0.004) is None and line.oldest() == 1.0
    assert line.get(0.005) == 1.0
    assert not line.offer(0.01, 2.0)  # between grid points: not captured
    assert line.offer(0.02, 3.0)
    assert line.get(0.0249) == 1.0  # held
    assert line.get(0.025) == 3.0
    # A caller that paused does not get a burst: the grid moves past the pause.
    assert line.offer(0.5, 4.0) and not line.offer(0.51, 5.0) and line.offer(0.52, 6.0)
    arr = DelayLine(0.01, None)
    for k in range(5):
        arr.offer(k * 0.01, k)
    assert [v for _, v in arr.arrivals(0.03)] == [0, 1, 2] and arr.arrivals(0.03) == []


def test_delay_line_rejects_bad_parameters():
    with pytest.raises(ValueError, match="latency_s"):
        DelayLine(-0.01)
    with pytest.raises(ValueError, match="rate_hz"):
        DelayLine(0.01, 0.0)
    with pytest.raises(ValueError, match="latency_s"):
        DelayLine(math.nan)


# -- the noise processes ---------------------------------------------------------------------
def test_attitude_error_is_gauss_markov_with_the_configured_rms_and_correlation():
    dt, tau = 0.002, 0.2
    e = AttitudeError(1.5, tau, Normals(3))
    xs = np.empty((100_000, 3))
    for k in range(xs.shape[0]):
        e.step(dt)
        xs[k] = e.x
    rms = np.degrees(np.sqrt(np.mean(xs**2, axis=0)))
    assert np.allclose(rms, 1.5, rtol=0.1), rms
    lag = int(tau / dt)
    x = xs[:, 0]
    rho = np.mean(x[:-lag] * x[lag:]) / np.mean(x * x)
    assert rho == pytest.approx(math.exp(-1.0), abs=0.08)
    # The rotation it applies is that small angle.
    q = e.apply((1.0, 0.0, 0.0, 0.0))
    assert 2.0 * math.acos(min(1.0, q[0])) == pytest.approx(np.linalg.norm(xs[-1]), rel=1e-3)
    # Seeded: the same seed, the same sequence; another seed, another.
    a, b, c = (AttitudeError(1.0, tau, Normals(s)) for s in (5, 5, 6))
    for _ in range(10):
        a.step(dt), b.step(dt), c.step(dt)
    assert a.x == b.x and a.x != c.x


def test_gyro_noise_white_and_low_passed():
    sig = (0.14, 0.07, 0.03)
    g = GyroNoise(sig, None, Normals(1))
    w = np.array([g.sample(0.001) for _ in range(40_000)])
    assert np.allclose(w.std(axis=0), sig, rtol=0.03)
    # First-order low-pass of white noise: rms sigma sqrt(alpha / (2 - alpha)).
    f = GyroNoise(sig, 20.0, Normals(1))
    y = np.array([f.sample(0.001) for _ in range(40_000)])
    alpha = 0.001 / (1.0 / (2.0 * math.pi * 20.0) + 0.001)
    assert np.allclose(y.std(axis=0), np.array(sig) * math.sqrt(alpha / (2 - alpha)), rtol=0.06)
    assert GyroNoise((0.0, 0.0, 0.0), 20.0, Normals(1)).sample(0.001) == (0.0, 0.0, 0.0)


def test_imu_sensing_streams_are_seeded_and_scaled_delays():
    d = LoopDelays(gyro_noise=(0.1, 0.1, 0.1), attitude_noise_deg=1.0)
    a, b = ImuSensing(d, 7), ImuSensing(d, 7)
    q = (1.0, 0.0, 0.0, 0.0)
    assert a.body(q, (0.0, 0.0, 0.0), 0.001) == b.body(q, (0.0, 0.0, 0.0), 0.001)
    assert ImuSensing(d, 8).body(q, (0.0, 0.0, 0.0), 0.001) != b.body(q, (0.0, 0.0, 0.0), 0.001)
    s = scaled(
        LoopDelays(mocap_latency_s=0.01, gyro_noise=(0.1, 0.2, 0.3)),
        mocap_latency=2.0,
        gyro_noise=0.5,
    )
    assert s.mocap_latency_s == pytest.approx(0.02) and s.gyro_noise == pytest.approx(
        (0.05, 0.1, 0.15)
    )
    with pytest.raises(ValueError, match="unknown delay factor"):
        scaled(LoopDelays(), latency=1.0)


# -- the offline simulator ---------------------------------------------------------------------
def _run(config: str, preset: str | None, scenario: str, sets: list[str], duration: float = 10.0):
    loaded = load_config(config, sets, vehicle_preset=preset)
    cfg = with_scenario(loaded.config, scenario, sets)
    cfg.scenario.duration = duration
    res = simulate(cfg)
    return res, compute_metrics(res, steady_after=min(cfg.scenario.steady_after, duration / 2))


def _same_record(a, b) -> bool:
    ra, rb = a.record, b.record
    return all(
        np.array_equal(getattr(ra, k), getattr(rb, k), equal_nan=True)
        for k in ra.__dataclass_fields__
    )


ZERO = [
    "plant.delays.mocap_latency_s=0",
    "plant.delays.attitude_delay_s=0",
    "plant.delays.setpoint_delay_s=0",
    "plant.delays.gyro_noise=[0,0,0]",
    "plant.delays.attitude_noise_deg=0",
    "plant.delays.mocap_rate_hz=null",
    "plant.delays.attitude_rate_hz=null",
]


# sha256 (first 20 hex) of these fields of a 4 s run, computed with the code before plant.delays
# had any effect (main at 1fbebce): zero delays must keep today's numbers bit for bit.
PINNED_FIELDS = (
    "t",
    "p_L",
    "v_L",
    "p_Q",
    "F",
    "thrust",
    "tilt_deg",
    "tension",
    "q",
    "q_d",
    "saturated",
)
PINNED = [
    ("paper_sim", None, "circle-noise", "3c7eb5a52c19a6d5fae4"),
    ("px4_mocap", "px4-sih", "circle", "3c46134f1ebe6ccdcfca"),
    ("ardupilot_mocap", "ardupilot-quad", "hover", "2201821253115702ca50"),
]


@pytest.mark.parametrize("config,preset,scenario,digest", PINNED)
def test_zero_delays_fly_the_ideal_loop_bit_for_bit(config, preset, scenario, digest):
    """All of plant.delays at zero is the ideal loop of earlier releases, bit for bit; an
    almost-zero latency (below the clock's resolution) is the same loop through the delay lines,
    to within the estimator's rounding."""
    import hashlib

    ideal, m0 = _run(config, preset, scenario, ZERO, 4.0)
    h = hashlib.sha256()
    for k in PINNED_FIELDS:
        h.update(getattr(ideal.record, k).tobytes())
    assert h.hexdigest()[:20] == digest
    if preset is None:  # the paper's configs carry no delays: their defaults are the ideal loop
        again, _ = _run(config, preset, scenario, [], 4.0)
        assert _same_record(ideal, again)
    _, m1 = _run(config, preset, scenario, [*ZERO, "plant.delays.mocap_latency_s=1e-12"], 4.0)
    assert m1["rmse_steady_m"] == pytest.approx(m0["rmse_steady_m"], rel=0.02, abs=1e-3)


def test_mocap_latency_40ms_is_measurably_worse_and_truth_is_delayed_too():
    _, m0 = _run("px4_mocap", "px4-sih", "circle", ZERO)
    _, m4 = _run("px4_mocap", "px4-sih", "circle", [*ZERO, "plant.delays.mocap_latency_s=0.04"])
    assert not m4["diverged"]
    assert m4["rmse_steady_m"] > 1.5 * m0["rmse_steady_m"], (
        m0["rmse_steady_m"],
        m4["rmse_steady_m"],
    )
    # sim.measurement truth: the controller's state is the delayed truth.
    tr = [*ZERO, "sim.measurement=truth"]
    _, t0 = _run("px4_mocap", "px4-sih", "circle", tr)
    _, t4 = _run("px4_mocap", "px4-sih", "circle", [*tr, "plant.delays.mocap_latency_s=0.04"])
    assert t4["rmse_steady_m"] > 1.5 * t0["rmse_steady_m"], (
        t0["rmse_steady_m"],
        t4["rmse_steady_m"],
    )


def test_telemetry_setpoint_delay_and_imu_noise_reach_the_loop():
    base, m0 = _run("px4_mocap", "px4-sih", "hover", ZERO, 8.0)
    for extra in (
        "plant.delays.attitude_delay_s=0.03",
        "plant.delays.setpoint_delay_s=0.03",
        "plant.delays.gyro_noise=[0.14,0.07,0.03]",
        "plant.delays.attitude_noise_deg=2.0",
    ):
        res, m = _run("px4_mocap", "px4-sih", "hover", [*ZERO, extra], 8.0)
        assert not m["diverged"], extra
        assert not _same_record(base, res), extra
    # The IMU noise shows in what the controller sends: chatter above 2 Hz grows.
    _, mn = _run(
        "px4_mocap", "px4-sih", "hover", [*ZERO, "plant.delays.attitude_noise_deg=2.0"], 8.0
    )
    assert mn["chatter_deg"] > m0["chatter_deg"] + 0.5, (m0["chatter_deg"], mn["chatter_deg"])
    # Seeded: the same run twice is the same.
    a, _ = _run(
        "px4_mocap", "px4-sih", "hover", [*ZERO, "plant.delays.attitude_noise_deg=2.0"], 3.0
    )
    b, _ = _run(
        "px4_mocap", "px4-sih", "hover", [*ZERO, "plant.delays.attitude_noise_deg=2.0"], 3.0
    )
    assert _same_record(a, b)


def test_setpoint_delay_on_the_paper_plant():
    _, m0 = _run("paper_sim", None, "circle", ZERO, 10.0)
    # The paper's gains have little delay margin: 20 ms already costs a factor of 5 (0.066 ->
    # 0.39 m measured).
    _, m1 = _run("paper_sim", None, "circle", [*ZERO, "plant.delays.setpoint_delay_s=0.02"], 10.0)
    assert m1["rmse_steady_m"] > m0["rmse_steady_m"] * 2.0, (
        m0["rmse_steady_m"],
        m1["rmse_steady_m"],
    )


# -- the Monte Carlo's draws -----------------------------------------------------------------
def test_montecarlo_draws_delays_reproducibly_and_keeps_the_model_error_draws():
    from companion.sim.montecarlo import FACTORS, apply_sample, draw_samples

    a, b = draw_samples(40, 3), draw_samples(40, 3)
    assert a == b
    lat = np.array([[s.mocap_latency, s.attitude_delay, s.setpoint_delay] for s in a])
    noise = np.array([[s.gyro_noise, s.attitude_noise] for s in a])
    assert lat.min() >= 0.0 and lat.max() <= 2.0 and lat.std() > 0.4
    assert noise.min() >= 0.7 and noise.max() <= 1.3 and noise.std() > 0.1
    assert draw_samples(40, 4)[0].mocap_latency != a[0].mocap_latency
    # The model-error factors and seeds of a run do not depend on the latency range drawn after
    # them from the run's own (seed, index) stream.
    narrow = draw_samples(40, 3, latency_range=(1.0, 1.0))
    for x, y in zip(a, narrow):
        assert (x.seed, x.load_mass, x.thrust_scale) == (y.seed, y.load_mass, y.thrust_scale)
        assert min(x.load_mass, x.thrust_scale) >= 0.7 and max(x.load_mass, x.thrust_scale) <= 1.3
    assert len({s.seed for s in a}) == 40 and len(FACTORS) == 4
    assert all(s.mocap_latency == 1.0 for s in narrow)
    with pytest.raises(ValueError, match="latency_range"):
        draw_samples(2, 0, latency_range=(1.0, 0.5))
    # Applied to the preset's nominal delays.
    cfg = load_config("px4_mocap", [], vehicle_preset="px4-sih").config
    s = a[0]
    d = apply_sample(cfg, s).plant.delays
    nom = cfg.plant.delays
    assert d.mocap_latency_s == pytest.approx(nom.mocap_latency_s * s.mocap_latency)
    assert d.setpoint_delay_s == pytest.approx(nom.setpoint_delay_s * s.setpoint_delay)
    assert d.gyro_noise[0] == pytest.approx(nom.gyro_noise[0] * s.gyro_noise)
    assert d.accel_noise[1] == pytest.approx(nom.accel_noise[1] * s.gyro_noise)
    assert d.attitude_noise_deg == pytest.approx(nom.attitude_noise_deg * s.attitude_noise)


def test_montecarlo_with_delays_runs_scalar_and_varies_per_run():
    from companion.sim.montecarlo import choose_engine, run_montecarlo

    sets = ["plant.delays.setpoint_delay_s=0.01", "plant.delays.mocap_latency_s=0.01"]
    loaded = load_config("paper_sim", sets)
    cfg = with_scenario(loaded.config, "circle", sets)
    cfg.scenario.duration = 4.0
    cfg.scenario.steady_after = 2.0
    used, why = choose_engine(cfg, "batched")
    assert used == "scalar" and any("plant.delays" in w for w in why)
    r1 = run_montecarlo(cfg, 3, seed=5, spread=0.0, progress=False)
    r2 = run_montecarlo(cfg, 3, seed=5, spread=0.0, progress=False)
    e1 = [r["rmse_steady_m"] for r in r1]
    assert e1 == [r["rmse_steady_m"] for r in r2]
    assert len(set(e1)) == 3  # spread 0: only the latency draws differ between the runs
    # Without delays the batched engine still runs, with the same per-run results as scalar.
    base = with_scenario(load_config("paper_sim", []).config, "circle", [])
    base.scenario.duration = 4.0
    base.scenario.steady_after = 2.0
    assert choose_engine(base, "batched") == ("batched", [])
    rb = run_montecarlo(base, 2, seed=5, progress=False, engine="batched")
    rs = run_montecarlo(base, 2, seed=5, progress=False, engine="scalar")
    for x, y in zip(rb, rs):
        assert x["rmse_steady_m"] == pytest.approx(y["rmse_steady_m"], abs=1e-12)
