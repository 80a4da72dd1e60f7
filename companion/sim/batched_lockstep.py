"""Lock-step batched engine (issue 17): N runs of companion.sim.offline.simulate on the rigid
body behind the PX4 or ArduPilot inner loop, each run's 100 Hz part (measurement, the mocap
path's runtime estimator, ``plant.delays``' delay lines, the controller with every option, the
set-point converter, the supervisor's monitor) the scalar code itself (offline.ClosedLoop, one
object per run), and the 1 kHz part (inner loop + rigid body + the autopilot's IMU noise, ~70 %
of a scalar run with delays and noise) stepped for all N runs at once by the compiled kernel of
companion/sim/rigid_kernel.py.

Where companion/sim/batched_rigid.py (the array controllers) cannot run a config, this one can:
``plant.delays`` (mocap latency and rate, attitude telemetry delay and rate, set-point transport
delay, attitude-estimate and gyro noise, each run with its own values and noise seed),
``sim.measurement: mocap`` (the runtime estimator on the delayed mocap frames), every
controller and its options (observer thrust gain, reference jerk feed-forward, reference
preview, drag feed-forward). The same operations in the same order as the scalar engine: per
run the records are the scalar ones, bit for bit (tests/test_sim_batched_lockstep.py).

How a period is stepped: each run's :meth:`ClosedLoop.control` gives its command and
:meth:`ClosedLoop.targets` the command flown in each truth step (the set-point delay line);
the kernel flies all runs' truth steps, keeping the state after each; then each run's delay
lines capture what they would have captured at those truth steps (the scalar plant and
estimate error set to the kept state first) and the scalar plant takes the kernel's state for
the next :meth:`ClosedLoop.control`. The IMU noise's normals come from each run's own streams
(sensing.Normals.take: the draws the scalar run makes).

Not covered (:func:`unsupported_lockstep`; the caller uses the scalar engine): inner loops
other than px4 / ardupilot, PX4 without its SIH sample clock, the set point's body-rate
feed-forward (``controller.rate_ff_hz``), ``plant.thrust_sag``, ``plant.payload_change``; a run
whose cable goes slack is returned as None (the caller re-flies it on the scalar engine).
Pure: no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from companion.config import Config
from companion.model.sensing import EPS_T

from . import rigid_kernel as rk
from .offline import ClosedLoop, SimResult

# Control periods of IMU normals drawn at once per run (bounds memory: N x W x n_sub x 6 floats).
NOISE_WINDOW = 100


def unsupported_lockstep(cfg: Config) -> list[str]:
    """Why ``cfg`` cannot run on the lock-step engine (empty: it can)."""
    why = []
    pc = cfg.plant
    if pc.model != "rigid-body":
        why.append(f"plant.model {pc.model} (only rigid-body)")
    why += rk.unsupported_kernel(cfg)
    if pc.thrust_sag.fraction > 0.0:
        why.append("plant.thrust_sag")
    if pc.payload_change.time is not None:
        why.append("plant.payload_change")
    if cfg.controller.rate_ff_hz > 0.0:
        why.append("controller.rate_ff_hz > 0 (set-point body rates)")
    return why


def _sync(plant, row: np.ndarray) -> None:  # noqa: ANN001 - RigidBodyPlant
    """The scalar plant's state from a kernel state row: what ClosedLoop.control and check read
    of it (the state rows, attitude, thrust, tension, the accelerations; the minimum tension is
    taken at the end, :func:`_sync_end`)."""
    r = row.tolist()
    x = rk.S_X
    plant.x = r[x : x + 15]
    a = rk.S_ATT
    plant.att = (r[a], r[a + 1], r[a + 2], r[a + 3])
    plant.tension = r[rk.S_TL]
    plant.thrust = r[rk.S_THRUST]
    c = rk.S_ACC
    plant._acc = ((r[c], r[c + 1], r[c + 2]), (r[c + 3], r[c + 4], r[c + 5]))


def _sync_end(plant, row: np.ndarray) -> None:  # noqa: ANN001 - RigidBodyPlant
    """The rest of the scalar plant's state, once at the end of the run."""
    _sync(plant, row)
    r = row.tolist()
    w = rk.S_RATES
    plant.rates = (r[w], r[w + 1], r[w + 2])
    plant.motor_speed = r[rk.S_N : rk.S_N + 4]
    plant.t = r[rk.S_T]
    plant.min_tension = r[rk.S_MINTL]
    f = rk.S_FEXT
    plant._f_ext = (r[f], r[f + 1], r[f + 2])


def _next_due(r: ClosedLoop) -> float:
    """The earliest time at which a delay line with a rate of its own is due (DelayLine.due:
    ``t >= next_t - EPS_T``); inf without one."""
    thr = math.inf
    for line in (r.mocap_line, r.tel_line):
        if line is not None and line.period is not None:
            thr = min(thr, line.next_t - EPS_T)
    return thr


def simulate_lockstep(
    cfgs: Sequence[Config],
    seeds: Sequence[int],
    monitors: Sequence[Callable | None] | None = None,
    compiled: bool = True,
) -> list[SimResult | BaseException | None]:
    """``offline.simulate(cfgs[i], seed=seeds[i], monitor=monitors[i])`` for every run, the
    airframes stepped together. A run whose cable went slack is None, a run whose scalar
    code raised is the exception (``simulate`` would have raised it). The runs must share the
    control rate, truth rate and duration. ``compiled`` False runs the kernel as Python (the
    same body; slow, for checks)."""
    n = len(cfgs)
    if len(seeds) != n:
        raise ValueError("simulate_lockstep: one seed per config")
    mons = list(monitors) if monitors is not None else [None] * n
    for c in cfgs:
        why = [w for w in unsupported_lockstep(c) if compiled or not w.startswith("numba")]
        if why:
            raise ValueError("lock-step engine cannot run this config: " + "; ".join(why))
    out: list[SimResult | BaseException | None] = [None] * n
    runs: list[ClosedLoop | None] = []
    for i in range(n):
        try:
            runs.append(ClosedLoop(cfgs[i], seed=int(seeds[i]), monitor=mons[i]))
        except Exception as exc:  # noqa: BLE001 - as simulate would raise it
            out[i] = exc
            runs.append(None)
    live = [r for r in runs if r is not None]
    if not live:
        return out
    r0 = live[0]
    h, n_steps = r0.h, r0.n_steps
    af0 = r0.airframe
    assert af0 is not None
    n_sub = max(1, int(round(h / af0.dt)))
    for r in live:
        af = r.airframe
        assert af is not None
        if r.h != h or r.n_steps != n_steps or max(1, int(round(r.h / af.dt))) != n_sub:
            raise ValueError(
                "simulate_lockstep: the runs differ in control rate, truth rate or duration"
            )
        if r.chunked and r.n_sub != n_sub:
            raise ValueError("simulate_lockstep: delay chunks differ from the truth steps")
    S = np.zeros((n, rk.S_SIZE))
    P = np.zeros((n, rk.P_SIZE))
    alive = np.zeros(n, dtype=bool)
    for i, r in enumerate(runs):
        if r is None:
            continue
        S[i], P[i] = rk.pack_run(r.airframe)
        alive[i] = True
    S[~alive, rk.S_SLACK] = 2.0  # not stepped
    step = rk.kernel(compiled)
    TQ = np.zeros((n, n_sub, 5))
    DQ = np.zeros((n, n_sub, 3))
    noisy = [i for i, r in enumerate(runs) if r is not None and r.airframe.sensing is not None]
    NZ = np.zeros((n, 1, 6))
    NW: np.ndarray | None = None
    if noisy:
        NW = np.zeros((n, NOISE_WINDOW, n_sub, 6))
        NZ = np.zeros((n, n_sub, 6))
    capturing = any(r is not None and r.chunked for r in runs)
    REC = np.zeros((n, n_sub if capturing else 0, rk.R_SIZE))
    # Delta_q: in the kernel (disturbances.delta_q) without turbulence, else from the run's
    # own QuadForce here.
    forces = [
        r.plant.quad_force
        if r is not None
        and r.plant.quad_force.enabled
        and not rk.pack_quad_force(r.plant.quad_force, P[i])
        else None
        for i, r in enumerate(runs)
    ]
    h_sub = h / n_sub
    for k in range(n_steps):
        if NW is not None and k % NOISE_WINDOW == 0:
            w = min(NOISE_WINDOW, n_steps - k)
            for i in noisy:
                if alive[i]:
                    af = runs[i].airframe  # type: ignore[union-attr]
                    NW[i, :w] = rk.noise_normals(af, w * n_sub).reshape(w, n_sub, 6)
        for i in np.flatnonzero(alive).tolist():
            r = runs[i]
            assert r is not None
            try:
                cmd = r.control(k)
            except Exception as exc:  # noqa: BLE001 - as simulate would raise it
                out[i] = exc
                alive[i] = False
                S[i, rk.S_SLACK] = 2.0
                continue
            if cmd is None:  # the controller gave up: the run ends here, as in simulate
                alive[i] = False
                S[i, rk.S_SLACK] = 2.0
                continue
            if r.chunked:
                TQ[i] = [(c.q[0], c.q[1], c.q[2], c.q[3], c.thrust) for c in r.targets(k, cmd)]  # type: ignore[attr-defined]
            else:
                q = cmd.q  # type: ignore[attr-defined]
                TQ[i] = (q[0], q[1], q[2], q[3], cmd.thrust)  # type: ignore[attr-defined]
            qf = forces[i]
            if qf is not None:
                tp = float(S[i, rk.S_T])
                dq = []
                for _ in range(n_sub):
                    dq.append(qf(tp + 0.5 * h_sub))
                    tp = tp + h_sub
                DQ[i] = dq
        if NW is not None:
            NZ[:] = NW[:, k % NOISE_WINDOW]
        step(S, P, TQ, DQ, h, n_sub, NZ, REC)
        for i in np.flatnonzero(alive).tolist():
            r = runs[i]
            assert r is not None
            if S[i, rk.S_SLACK] > 0.5:  # slack: the scalar engine's two-body phase
                alive[i] = False
                continue
            plant = r.plant
            imu = r.airframe.sensing  # type: ignore[union-attr]
            if r.chunked:
                # ClosedLoop.advance's captures after each truth step: only where a line is due
                # (the lines with a rate of their own within the period, every line at its end).
                thr = _next_due(r)
                for j in range(n_sub):
                    tc, last = r.sub_time(k, j)
                    if (last or tc >= thr) and r.capture_due(tc, last):
                        row = REC[i, j].tolist()
                        plant.x = row[rk.R_X : rk.R_X + 15]
                        a = rk.R_ATT
                        plant.att = (row[a], row[a + 1], row[a + 2], row[a + 3])
                        if imu is not None:
                            e = rk.R_AERR
                            imu.att_err.x = (row[e], row[e + 1], row[e + 2])
                        r.capture(tc, last)
                        thr = _next_due(r)
            _sync(plant, S[i])
            if imu is not None:
                e = rk.S_AERR
                imu.att_err.x = (float(S[i, e]), float(S[i, e + 1]), float(S[i, e + 2]))
            if not r.check(k):
                alive[i] = False
                S[i, rk.S_SLACK] = 2.0
        if not alive.any():
            break
    for i, r in enumerate(runs):
        if r is None or isinstance(out[i], BaseException):
            continue
        if S[i, rk.S_SLACK] > 0.5 and S[i, rk.S_SLACK] < 1.5:
            out[i] = None  # went slack
            continue
        _sync_end(r.plant, S[i])
        out[i] = r.result()
    return out
