"""Offline closed-loop simulation: truth plant (companion.model.plant) at the truth rate, the
controller sampled at the control rate with zero-order hold (spec "Scenarios of the paper").

Measurement noise (paper case 3) is added to ``p_L`` and ``v_L`` fed to the controller, from a
seeded generator. The run records what the metrics and figures need, including the true lumped
disturbances as the observers see them:

    dist_F* = m_A0 v_L_dot - [(q.F) q - m_Q0 l0 |omega|^2 q + m_A0 g e3]
    dist_M* = omega_dot + q x F / (m_Q0 l0)

(nominal masses and length; with the paper's model this equals (12)-(13) plus the mass error).

The loop's delays and the autopilot's sensing noise (``plant.delays``, companion/model/sensing.py):
with any delay or a sampling rate of its own, the plant is stepped at the truth rate within each
control period and every path is a :class:`DelayLine`: the mocap positions (or, with
``sim.measurement: truth``, the whole state) reach the controller ``mocap_latency_s`` after
capture at ``mocap_rate_hz``; the attitude the controller uses (thrust direction, projection,
lead) is the autopilot's estimate as its telemetry reports it (``attitude_delay_s``,
``attitude_rate_hz``, estimate noise); the set point reaches the airframe ``setpoint_delay_s``
after it is sent. The inner loop flies on the noisy estimate and gyro (companion.model.airframe).
The record then holds the true load position and velocity (what the metrics score). With all
delays zero the earlier code path runs unchanged (the paper's tables, bit for bit).
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from companion.config import Config
from companion.control.base import Controller
from companion.control.excitation import make_doublets
from companion.control.factory import make_controller
from companion.control.setpoint import Setpoint, SetpointConverter
from companion.model.airframe import Airframe
from companion.model.inner_loop.base import AttitudeTarget
from companion.model.plant import SlungLoadPlant
from companion.model.sensing import (
    DelayLine,
    ImuSensing,
    delays_active,
    mocap_active,
    noise_active,
    telemetry_active,
)
from companion.reference import Blended, engage_start, engaged, make_reference, previewed
from companion.runtime.estimation import Estimator, thrust_dir_of
from companion.runtime.flightlog import CycleRecord, FlightLog
from companion.types import ControlCommand, Quat, RefPoint, SlungState, Vec3


@dataclass
class SimRecord:
    """Time series of one run (numpy arrays, one row per control sample)."""

    t: np.ndarray
    p_L: np.ndarray
    p_d: np.ndarray
    v_L: np.ndarray
    v_d: np.ndarray
    p_Q: np.ndarray
    F: np.ndarray
    thrust: np.ndarray
    tilt_deg: np.ndarray
    tension: np.ndarray
    dist_F_hat: np.ndarray
    dist_F_true: np.ndarray
    dist_M_hat: np.ndarray
    dist_M_true: np.ndarray
    q: np.ndarray
    q_d: np.ndarray
    saturated: np.ndarray
    # The attitude set point sent (after the lead; the controller's own on the paper plant).
    q_sp: np.ndarray


@dataclass
class SimResult:
    record: SimRecord
    controller: str
    scenario: str
    wall_time_s: float
    slack_events: int
    min_tension_n: float
    diverged: bool = False
    notes: list[str] = field(default_factory=list)


@dataclass(slots=True)
class _Pose:
    valid: bool
    p: tuple[float, float, float]


@dataclass(slots=True)
class _Frame:
    seq: int
    t_sender: float
    t_recv: float
    vehicle: _Pose
    load: _Pose


def _mocap_state(
    est: Estimator,
    plant: SlungLoadPlant,
    t: float,
    k: int,
    sigma: float,
    rng: random.Random,
    att: tuple[float, float, float, float],
) -> SlungState:
    """The runtime estimator's state from mocap positions of both bodies at time ``t``; the
    estimator is warmed on the initial positions first (as after a real start-up)."""

    def noisy(p: tuple[float, float, float]) -> tuple[float, float, float]:
        if sigma <= 0.0:
            return p
        g = rng.gauss
        return (p[0] + sigma * g(0, 1), p[1] + sigma * g(0, 1), p[2] + sigma * g(0, 1))

    if k == 0:
        for i in range(-5, 0):
            ti = t + 0.01 * i
            est.update(_Frame(i, ti, ti, _Pose(True, plant.p_Q), _Pose(True, plant.p_L)))
    e = est.update(
        _Frame(k, t, t, _Pose(True, noisy(plant.p_Q)), _Pose(True, noisy(plant.p_L))),
        thrust_dir_of(att),
    )
    if e.state is None:
        raise FloatingPointError(f"t={t:.2f}s: no estimate from the mocap positions")
    return e.state


def autopilot_hover_param(cfg: Config, airframe: Airframe) -> float | None:
    """The hover throttle parameter ``companion run`` would read from this vehicle's autopilot
    after the pilot's hover: ArduPilot learns MOT_THST_HOVER in flight (MOT_HOVER_LEARN 1/2,
    AP_MotorsMulticopter::update_throttle_hover: a 10 s filter in a level hover, kept within
    [0.125, 0.6875]), so it is the vehicle's true hover throttle; PX4's hover thrust estimator
    publishes only a uORB topic (hover_thrust_estimate, not MAVLink) and never writes
    MPC_THR_HOVER, so it is the configured parameter (sim_vehicle.hover_throttle)."""
    name = airframe.inner_name
    if name == "ardupilot" and cfg.plant.ardupilot.MOT_HOVER_LEARN > 0:
        return min(max(airframe.hover_throttle, 0.125), 0.6875)
    if name == "px4":
        return cfg.sim_vehicle.hover_throttle
    return None


def _noisy(p: Vec3, sigma: float, rng: random.Random) -> Vec3:
    if sigma <= 0.0:
        return p
    g = rng.gauss
    return (p[0] + sigma * g(0, 1), p[1] + sigma * g(0, 1), p[2] + sigma * g(0, 1))


def _delayed_mocap_state(
    est: Estimator,
    line: DelayLine[tuple[Vec3, Vec3]],
    t: float,
    k: int,
    sigma: float,
    rng: random.Random,
    att: tuple[float, float, float, float],
    exposure: list[float],
) -> SlungState:
    """``_mocap_state`` through the mocap delay line: every frame that has arrived by ``t`` (sent
    at its capture time, received ``latency`` later) goes to the estimator once, in order; between
    arrivals the last estimate holds. Warmed on the initial positions before the first frame.
    ``exposure[0]`` is set to the capture time of the newest frame used."""
    lat = line.latency
    if k == 0:
        first = line.oldest()
        if first is None:
            raise FloatingPointError("no mocap frame captured at t=0")
        for i in range(-5, 0):
            ti = t + 0.01 * i
            est.update(_Frame(i, ti, ti + lat, _Pose(True, first[0]), _Pose(True, first[1])))
    td = thrust_dir_of(att)
    for tc, (pq, pl) in line.arrivals(t):
        exposure[0] = tc
        seq = int(round(tc * 1e6))
        frame = _Frame(
            seq,
            tc,
            tc + lat,
            _Pose(True, _noisy(pq, sigma, rng)),
            _Pose(True, _noisy(pl, sigma, rng)),
        )
        est.update(frame, td)
    e = est.last
    if e is None or e.state is None:
        raise FloatingPointError(f"t={t:.2f}s: no estimate from the mocap positions")
    return e.state


def sim_cycle_record(
    t: float,
    k: int,
    state: SlungState,
    ref: RefPoint,
    cmd: ControlCommand,
    sp: Setpoint | None,
    att_meas: Quat | None,
    plant: SlungLoadPlant,
) -> CycleRecord:
    """One offline control cycle as a flight-log row: the controller's measured state, the set
    point sent, and the measured attitude (``att_meas``, else the plant's own); the autopilot's
    clock is the simulation's (``ap_boot_ms`` = t)."""
    pl, pq = state.p_L, state.p_Q
    rec = CycleRecord(t, "ENGAGED", "ok", "sim", True, seq=k, mocap_age=0.0, sent=True)
    rec.p_L, rec.v_L, rec.q, rec.omega = pl, state.v_L, state.q, state.omega
    rec.p_Q, rec.v_Q = pq, state.v_Q
    rec.cable_len = math.sqrt(sum((pl[i] - pq[i]) ** 2 for i in range(3)))
    rec.tension = plant.tension
    rec.p_ref, rec.v_ref = ref.p, ref.v
    rec.e_p, rec.e_v, rec.F = cmd.e_p, cmd.e_v, cmd.F
    rec.dist_F, rec.dist_M, rec.ctrl_sat = cmd.dist_F, cmd.dist_M, cmd.saturated
    rec.att_q = att_meas if att_meas is not None else plant.attitude()
    if sp is not None:
        rec.sp_q, rec.sp_thrust, rec.sp_thrust_n = sp.q, sp.thrust_norm, sp.thrust_n
        rec.sp_tilt_deg, rec.sp_clamped = sp.tilt_deg, sp.clamped
    else:
        rec.sp_q, rec.sp_thrust_n = cmd.attitude, cmd.thrust
    rec.ap_boot_ms = t * 1e3
    return rec


class ClosedLoop:
    """One run of :func:`simulate`, a control cycle at a time: :meth:`control` (measure, control,
    set point), :meth:`advance` (the airframe over one control period, with the delay lines'
    captures) and :meth:`check` (divergence). The batched rigid-body engine
    (companion/sim/batched_lockstep.py) runs many of these with the airframes stepped together
    in its compiled kernel: :meth:`targets` and :meth:`capture_due` / :meth:`capture` let it
    replace :meth:`advance` with the same operations."""

    def __init__(
        self,
        cfg: Config,
        seed: int | None = None,
        controller: Controller | None = None,
        flightlog: FlightLog | None = None,
        monitor: Callable[[float, SlungState, ControlCommand], None] | None = None,
    ) -> None:
        self.cfg = cfg
        sc, plant_cfg = cfg.scenario, cfg.plant
        self.h = h = 1.0 / cfg.sim.control_rate
        self.n_steps = int(round(sc.duration / h))
        self.rng = random.Random(cfg.sim.seed if seed is None else seed)
        self.sig_p, self.sig_v = sc.noise.sigma_p, sc.noise.sigma_v
        self.flightlog, self.monitor = flightlog, monitor

        self.ref = ref = make_reference(sc.reference)
        # The paper plant is flown with the controller's newtons directly (the paper's tables);
        # the rigid body through the set-point path a real autopilot gets: attitude quaternion
        # and normalised thrust from the thrust model, then the autopilot's inner loop and rotors.
        self.airframe: Airframe | None = None
        self.conv: SetpointConverter | None = None
        if plant_cfg.model == "rigid-body":
            airframe = self.airframe = Airframe(
                cfg,
                personality=cfg.mavlink.autopilot,
                disturbances=sc.disturbances,
                truth_rate=cfg.sim.truth_rate,
                seed=cfg.sim.seed if seed is None else seed,
            )
            self.plant = airframe.plant
            # No configured hover throttle: the autopilot's parameter, as companion run reads it
            # (MPC_THR_HOVER / MOT_THST_HOVER of the simulated vehicle, not the true hover point).
            hov = (
                cfg.sim_vehicle.hover_throttle if cfg.thrust_model.hover_throttle is None else None
            )
            if airframe.angle_boost and cfg.thrust_model.angle_boost == "refuse":
                raise ValueError(
                    "plant.ardupilot.ATC_ANGLE_BOOST is 1 and thrust_model.angle_boost is refuse: "
                    "companion run would refuse this autopilot (set ATC_ANGLE_BOOST = 0)"
                )
            # ArduPilot boosts by 1/cos of its measured tilt: compensated with the measured
            # attitude.
            self.conv = SetpointConverter(cfg, hover_throttle=hov, angle_boost=airframe.angle_boost)
        else:
            self.plant = SlungLoadPlant(
                plant_cfg,
                disturbances=sc.disturbances,
                truth_rate=cfg.sim.truth_rate,
                seed=cfg.sim.seed if seed is None else seed,
            )
        plant = self.plant
        ic = sc.initial
        p0 = ic.p_L if ic.p_L is not None else ref.sample(0.0).p
        if self.airframe is not None:
            self.airframe.reset(p0, ic.v_L, ic.q)
        else:
            plant.reset(p0, ic.v_L, ic.q)
        self.ctrl = controller if controller is not None else make_controller(cfg)
        engage = engaged(p0, ref, cfg.sim.engage_blend_s)
        if engage is not None and cfg.mission.engage_from != "load":
            # As companion run engages with mission.engage_from (the scenario's target stays put).
            start, v0 = engage_start(cfg.mission.engage_from, p0, plant.p_Q, plant.v_Q)
            engage = Blended(start, ref, cfg.sim.engage_blend_s, v0, cfg.mission.engage_coast_s)
        self.engage = engage
        self.flown = engage if engage is not None else ref  # what the controller tracks
        self.tau_ff = cfg.controller.reference_preview_s

        self.m_A0 = cfg.vehicle.quad_mass + cfg.vehicle.load_mass
        self.m_Ql0 = cfg.vehicle.quad_mass * cfg.vehicle.cable_length
        self.g = cfg.vehicle.gravity

        self.cols: dict[str, list] = {k: [] for k in SimRecord.__dataclass_fields__}
        self.t0 = time.perf_counter()
        self.diverged = False
        self.notes: list[str] = []
        self.mocap = mocap = cfg.sim.measurement == "mocap"
        self.estimator = Estimator(cfg) if mocap else None
        self.sig_m = cfg.sim.mocap_noise_m
        self.att_meas = plant.attitude() if mocap else (1.0, 0.0, 0.0, 0.0)
        self.doublets = make_doublets(sc.identify) if self.airframe is not None else None

        # plant.delays (module docstring): the delay lines and the autopilot's IMU noise.
        dl = plant_cfg.delays
        self.chunked = delays_active(dl)
        self.imu = self.airframe.sensing if self.airframe is not None else None
        if self.airframe is None and noise_active(dl):
            self.imu = ImuSensing(dl, cfg.sim.seed if seed is None else seed)
        # The controller's attitude is the autopilot's telemetry (delayed and/or noisy).
        self.tel_on = telemetry_active(dl) or dl.attitude_noise_deg > 0.0
        self.mocap_line: DelayLine | None = (
            DelayLine(dl.mocap_latency_s, dl.mocap_rate_hz) if mocap_active(dl) else None
        )
        self.tel_line: DelayLine | None = (
            DelayLine(dl.attitude_delay_s, dl.attitude_rate_hz) if telemetry_active(dl) else None
        )
        self.sp_line: DelayLine | None = (
            DelayLine(dl.setpoint_delay_s) if dl.setpoint_delay_s > 0 else None
        )
        self.n_sub = max(1, int(round(h * cfg.sim.truth_rate))) if self.chunked else 1
        self.h_sub = h / self.n_sub
        self.first_cmd: object = None
        self.capture(0.0, True)
        self.exposure = [0.0]  # capture time of the newest mocap frame the estimator has

    def att_estimate(self) -> tuple[float, float, float, float]:
        qa = self.plant.attitude()
        imu = self.imu
        return imu.estimate(qa) if imu is not None else qa

    def capture_due(self, tc: float, cycle: bool) -> bool:
        """Whether :meth:`capture` at ``tc`` would offer anything to a line."""
        ml, tl = self.mocap_line, self.tel_line
        return (ml is not None and (cycle or ml.period is not None) and ml.due(tc)) or (
            tl is not None and (cycle or tl.period is not None) and tl.due(tc)
        )

    def capture(self, tc: float, cycle: bool) -> None:
        """Offer the sources at ``tc`` (lines without a rate of their own: once per cycle)."""
        mocap_line, tel_line, plant = self.mocap_line, self.tel_line, self.plant
        if mocap_line is not None and (cycle or mocap_line.period is not None):
            if mocap_line.due(tc):
                if self.mocap:
                    mocap_line.offer(tc, (plant.p_Q, plant.p_L))
                else:
                    p_ = plant
                    mocap_line.offer(tc, (p_.p_L, p_.v_L, p_.q, p_.omega, p_.p_Q, p_.v_Q))
        if tel_line is not None and (cycle or tel_line.period is not None) and tel_line.due(tc):
            tel_line.offer(tc, self.att_estimate())

    def apply(self, command: object, dt: float) -> None:
        if self.airframe is not None:
            self.airframe.step(command, dt)  # type: ignore[arg-type]
        else:
            c_dir, c_T = command  # type: ignore[misc]
            self.plant.step(c_dir, c_T, dt)
            if self.imu is not None:
                self.imu.advance(dt)

    def control(self, k: int) -> object | None:
        """Control cycle ``k``: the command the airframe flies next, or None when the
        controller gave up (the run has diverged)."""
        cfg, plant, h, rng = self.cfg, self.plant, self.h, self.rng
        estimator, mocap_line, tel_line = self.estimator, self.mocap_line, self.tel_line
        mocap, tel_on = self.mocap, self.tel_on
        t = k * h
        if tel_line is not None:
            self.att_meas = tel_line.get(t) or tel_line.oldest()
        elif tel_on:
            self.att_meas = self.att_estimate()
        att_meas = self.att_meas
        pq_d = vq_d = None
        if estimator is not None:
            if mocap_line is not None:
                st_m = _delayed_mocap_state(
                    estimator, mocap_line, t, k, self.sig_m, rng, att_meas, self.exposure
                )
            else:
                st_m = _mocap_state(estimator, plant, t, k, self.sig_m, rng, att_meas)
            p_L, v_L, q, w = st_m.p_L, st_m.v_L, st_m.q, st_m.omega
        elif mocap_line is not None:
            p_L, v_L, q, w, pq_d, vq_d = mocap_line.get(t) or mocap_line.oldest()
        else:
            p_L, v_L = plant.p_L, plant.v_L
            q, w = plant.q, plant.omega
        sig_p, sig_v = self.sig_p, self.sig_v
        if sig_p > 0.0 or sig_v > 0.0:
            gs = rng.gauss
            p_m = (p_L[0] + sig_p * gs(0, 1), p_L[1] + sig_p * gs(0, 1), p_L[2] + sig_p * gs(0, 1))
            v_m = (v_L[0] + sig_v * gs(0, 1), v_L[1] + sig_v * gs(0, 1), v_L[2] + sig_v * gs(0, 1))
        else:
            p_m, v_m = p_L, v_L
        # The quadrotor's measured state shares the load's measurement error (p_Q = p_L - l q).
        if estimator is not None:
            pq, vq = st_m.p_Q, st_m.v_Q
        elif pq_d is not None:
            pq, vq = pq_d, vq_d
        else:
            pq, vq = plant.p_Q, plant.v_Q
        if p_m is not p_L:
            pq = tuple(pq[i] + p_m[i] - p_L[i] for i in range(3))
            vq = tuple(vq[i] + v_m[i] - v_L[i] for i in range(3))
        td = thrust_dir_of(att_meas) if estimator is not None or tel_on else plant.thrust_dir
        state = SlungState(t, p_m, v_m, q, w, pq, vq, td)
        r_traj = self.ref.sample(t)
        engage = self.engage
        r = engage.blend(t, r_traj) if engage is not None else r_traj
        if self.tau_ff > 0.0:
            r = previewed(self.flown, t, self.tau_ff, r)
        ctrl = self.ctrl
        airframe = self.airframe
        if k == 0:
            engage_hover = getattr(ctrl, "set_engage_hover", None)
            if engage_hover is not None and airframe is not None:
                # What companion run reads at start: the autopilot's hover parameter.
                engage_hover(self.conv.map.hover_throttle, autopilot_hover_param(cfg, airframe))  # type: ignore[union-attr]
            ctrl.reset(state, r)
        try:
            cmd = ctrl.step(state, r, h)
        except (FloatingPointError, ValueError, ZeroDivisionError) as exc:
            self.diverged = True
            self.notes.append(f"t={t:.2f}s: {exc}")
            return None
        if self.monitor is not None:
            self.monitor(t, state, cmd)

        # Truth of the lumped disturbances (observer frame), before the plant moves.
        if plant.slack:
            dF_true, dM_true = (math.nan,) * 3, (math.nan,) * 3
        else:
            m_A0, m_Ql0 = self.m_A0, self.m_Ql0
            acc, wdot = plant.true_accels()
            Fa = plant.F
            rad = (
                q[0] * Fa[0]
                + q[1] * Fa[1]
                + q[2] * Fa[2]
                - m_Ql0 * (w[0] ** 2 + w[1] ** 2 + w[2] ** 2)
            )
            dF_true = tuple(m_A0 * acc[i] - rad * q[i] for i in range(3))
            dF_true = (dF_true[0], dF_true[1], dF_true[2] - m_A0 * self.g)
            qxF = (
                q[1] * Fa[2] - q[2] * Fa[1],
                q[2] * Fa[0] - q[0] * Fa[2],
                q[0] * Fa[1] - q[1] * Fa[0],
            )
            dM_true = tuple(wdot[i] + qxF[i] / m_Ql0 for i in range(3))

        cols = self.cols
        cols["t"].append(t)
        # Delayed measurements: score the true load (the measured one lags it).
        cols["p_L"].append(plant.p_L if mocap_line is not None else p_L)
        cols["p_d"].append(r_traj.p)
        cols["v_L"].append(plant.v_L if mocap_line is not None else v_L)
        cols["v_d"].append(r_traj.v)
        cols["p_Q"].append(plant.p_Q)
        cols["F"].append(cmd.F)
        cols["thrust"].append(cmd.thrust)
        td = plant.thrust_dir
        cols["tilt_deg"].append(math.degrees(math.acos(max(-1.0, min(1.0, -td[2])))))
        cols["tension"].append(plant.tension)
        cols["dist_F_hat"].append(cmd.dist_F)
        cols["dist_F_true"].append(dF_true)
        cols["dist_M_hat"].append(cmd.dist_M)
        cols["dist_M_true"].append(dM_true)
        cols["q"].append(q)
        cols["q_d"].append(cmd.q_d)
        cols["saturated"].append(cmd.saturated)

        flightlog = self.flightlog
        if airframe is not None:
            conv = self.conv
            assert conv is not None
            att = (
                (att_meas if mocap or tel_on else plant.attitude())
                if cfg.controller.project_thrust
                else None
            )
            sp = conv.convert(cmd, att, t)
            if self.doublets is not None:
                sp = self.doublets.apply(t, sp)
                lo, hi = conv.map.lo, conv.map.hi  # the throttle limits the gate would keep
                sp.thrust_norm = min(max(sp.thrust_norm, lo), hi)
            if flightlog is not None:
                att_log = att_meas if mocap or tel_on else None
                row = sim_cycle_record(t, k, state, r_traj, cmd, sp, att_log, plant)
                if mocap_line is None:
                    row.mocap_exposure_age = 0.0
                elif estimator is not None:
                    row.mocap_exposure_age = t - self.exposure[0]
                flightlog.write(row)
            command: object = AttitudeTarget(sp.q, sp.thrust_norm, sp.body_rates)
            cols["q_sp"].append(sp.q)
        else:
            T = cmd.thrust
            F = cmd.F
            nF = math.sqrt(F[0] ** 2 + F[1] ** 2 + F[2] ** 2)
            command = ((F[0] / nF, F[1] / nF, F[2] / nF), T)
            if flightlog is not None:
                flightlog.write(sim_cycle_record(t, k, state, r_traj, cmd, None, None, plant))
            cols["q_sp"].append(cmd.attitude)
        return command

    def targets(self, k: int, command: object) -> list[object]:
        """The command the airframe flies in each of cycle ``k``'s ``n_sub`` truth steps (the
        set point reaches it ``setpoint_delay_s`` after it is sent)."""
        sp_line = self.sp_line
        if sp_line is None:
            return [command] * self.n_sub
        sp_line.offer(k * self.h, command)
        if self.first_cmd is None:
            self.first_cmd = command  # what the autopilot flew before the first one arrives
        t, h_sub, first = k * self.h, self.h_sub, self.first_cmd
        got = sp_line.get_each([t + j * h_sub for j in range(self.n_sub)])
        return [c or first for c in got]

    def sub_time(self, k: int, j: int) -> tuple[float, bool]:
        """The time after truth step ``j`` of cycle ``k``, and whether it ends the cycle."""
        last = j == self.n_sub - 1
        return ((k + 1) * self.h if last else k * self.h + (j + 1) * self.h_sub), last

    def advance(self, k: int, command: object) -> None:
        """Fly ``command`` over control period ``k`` (the delay lines fed at the truth rate)."""
        if not self.chunked:
            self.apply(command, self.h)
            return
        for j, c_j in enumerate(self.targets(k, command)):
            self.apply(c_j, self.h_sub)
            self.capture(*self.sub_time(k, j))

    def check(self, k: int) -> bool:
        """After period ``k``: False when the run stops here (diverged)."""
        plant, h = self.plant, self.h
        if self.mocap:
            self.att_meas = plant.attitude()  # what the next cycle knows: one period old
        pl = plant.p_L
        t = k * h
        if not all(math.isfinite(c) for c in pl) or abs(pl[0]) + abs(pl[1]) + abs(pl[2]) > 1e4:
            self.diverged = True
            self.notes.append(f"t={t:.2f}s: state diverged")
            return False
        e_max = self.cfg.scenario.max_error_m
        if e_max is not None:
            rd = self.ref.sample(t + h).p
            e2 = (pl[0] - rd[0]) ** 2 + (pl[1] - rd[1]) ** 2 + (pl[2] - rd[2]) ** 2
            if e2 > e_max * e_max:
                self.diverged = True
                self.notes.append(
                    f"t={t + h:.2f}s: load {math.sqrt(e2):.1f} m from its reference "
                    f"(> scenario.max_error_m {e_max:g} m): diverged"
                )
                return False
        return True

    def result(self) -> SimResult:
        wall = time.perf_counter() - self.t0
        rec = SimRecord(**{k: np.asarray(v, dtype=float) for k, v in self.cols.items()})
        plant = self.plant
        notes = self.notes
        if plant.slack_events:
            notes.append(
                f"cable went slack {plant.slack_events} time(s): the taut model's validity was left"
            )
        return SimResult(
            record=rec,
            controller=self.ctrl.name,
            scenario=self.cfg.scenario.name,
            wall_time_s=wall,
            slack_events=plant.slack_events,
            min_tension_n=plant.min_tension,
            diverged=self.diverged,
            notes=notes,
        )


def simulate(
    cfg: Config,
    seed: int | None = None,
    controller: Controller | None = None,
    flightlog: FlightLog | None = None,
    monitor: Callable[[float, SlungState, ControlCommand], None] | None = None,
) -> SimResult:
    """One closed-loop run of ``cfg.scenario``; ``controller`` overrides the configured one.
    ``flightlog``: every control cycle is also written as a flight-log row (the format of
    ``companion run``, runtime/flightlog.py), which ``companion identify`` reads.
    ``scenario.identify`` adds its doublets to the rigid body's set points.
    ``monitor`` sees each cycle's state and command (companion.sim.abort_checks.AbortMonitor)."""
    run = ClosedLoop(cfg, seed, controller, flightlog, monitor)
    for k in range(run.n_steps):
        command = run.control(k)
        if command is None:
            break
        run.advance(k, command)
        if not run.check(k):
            break
    return run.result()
