"""The simulated vehicle below the companion: a plant and the autopilot inner loop in front of it.

``plant.model``/``plant.inner_loop`` select it (issue 9):

- ``paper`` plant: the reduced model with the paper's first-order thrust-direction lag; a set
  point's normalised thrust becomes newtons through the vehicle's linear thrust model (the
  vehicle's ``hover_throttle`` at its true weight).
- ``rigid-body`` plant with ``px4`` / ``ardupilot``: the autopilot's attitude + rate controllers
  and mixer turn the set point into four actuator outputs at the truth rate; the rotors do the
  rest. With ``paper``: the ideal inner loop of :meth:`RigidBodyPlant.step_ideal`, thrust =
  set point x the four rotors' full thrust (the firmware's normalised thrust). With
  ``identified``: the per-axis first order + delay of ``plant.identified``
  (inner_loop/identified.py) gives the attitude and the normalised thrust, applied by
  :meth:`RigidBodyPlant.step_attitude` (thrust = set point x the rotors' full thrust, as ``paper``).

Pure computation: no I/O. Used by the offline simulator and the simulated MAVLink vehicle.
"""

from __future__ import annotations

import math

from companion.config import Config
from companion.geometry import attitude_from_b3, body_z_of
from companion.types import Quat, Vec3

from .inner_loop.base import AttitudeTarget, BodyState, InnerLoop
from .inner_loop.identified import IdentifiedInnerLoopModel
from .plant import SlungLoadPlant
from .rigid_body import RigidBodyPlant
from .sensing import ImuSensing, noise_active

INNER_LOOPS = ("paper", "px4", "ardupilot", "identified")
PLANTS = ("paper", "rigid-body")


def resolve_inner_loop(cfg: Config, personality: str) -> str:
    """The configured inner loop; ``auto`` is the wire personality on the rigid body and the
    paper's lag on the paper plant."""
    il = cfg.plant.inner_loop
    if il == "auto":
        return personality if cfg.plant.model == "rigid-body" else "paper"
    return il


def make_inner_loop(cfg: Config, name: str) -> InnerLoop | None:
    """The inner-loop model by name (None: the paper's lag, which lives in the plant)."""
    if name == "px4":
        from .inner_loop.px4 import PX4InnerLoop

        return PX4InnerLoop(cfg.plant.px4, cfg.plant.rigid_body)
    if name == "ardupilot":
        from .inner_loop.ardupilot import ArduPilotInnerLoop

        return ArduPilotInnerLoop(cfg.plant.ardupilot, cfg.plant.rigid_body)
    return None


class Airframe:
    """Plant + inner loop. :meth:`step` flies a SET_ATTITUDE_TARGET, :meth:`step_force` a thrust
    force (the vehicle's own position hold)."""

    def __init__(
        self,
        cfg: Config,
        personality: str = "px4",
        disturbances: bool = True,
        truth_rate: float = 1000.0,
        seed: int = 0,
        hover_throttle: float = 0.5,
    ) -> None:
        pc = cfg.plant
        self.model = pc.model
        self.inner_name = resolve_inner_loop(cfg, personality)
        if self.model == "paper" and self.inner_name != "paper":
            raise ValueError(
                f"plant.inner_loop: {self.inner_name!r} needs plant.model: rigid-body (the paper "
                "plant has only the paper's first-order lag)"
            )
        self.rigid = self.model == "rigid-body"
        self.plant: SlungLoadPlant = (
            RigidBodyPlant(pc, disturbances=disturbances, truth_rate=truth_rate, seed=seed)
            if self.rigid
            else SlungLoadPlant(pc, disturbances=disturbances, truth_rate=truth_rate, seed=seed)
        )
        self.inner = make_inner_loop(cfg, self.inner_name) if self.rigid else None
        self.ident: IdentifiedInnerLoopModel | None = None
        if self.rigid and self.inner_name == "identified":
            self.ident = IdentifiedInnerLoopModel(pc.identified)
        self.dt = 1.0 / truth_rate
        m_A = pc.quad_mass + pc.load_mass
        self.weight = m_A * pc.gravity
        # Newtons of one unit of normalised thrust (the vehicle's own thrust model).
        if self.rigid:
            self.full_thrust = 4.0 * pc.rigid_body.motor_thrust_max
        else:
            self.full_thrust = self.weight / hover_throttle
        self.angle_boost = self.inner_name == "ardupilot" and pc.ardupilot.ATC_ANGLE_BOOST == 1
        self.yaw = 0.0
        # plant.delays' IMU noise (companion/model/sensing.py): what the inner loop and the
        # telemetry measure. None = the ideal sensors (earlier results, bit for bit).
        self.sensing: ImuSensing | None = (
            ImuSensing(pc.delays, seed, filter_gyro=self.inner_name != "px4")
            if noise_active(pc.delays)
            else None
        )

    @property
    def hover_throttle(self) -> float:
        """Normalised thrust that holds the true weight (what the autopilot would learn)."""
        return self.weight / (self.full_thrust * self.plant.cfg.thrust_scale)

    def reset(self, p_L: Vec3, v_L: Vec3 = (0.0, 0.0, 0.0), q: Vec3 = (0.0, 0.0, 1.0)) -> None:
        self.plant.reset(p_L, v_L, q)
        if self.inner is not None:
            self.inner.reset()
        if self.ident is not None:
            self.ident.reset(self.plant.attitude(self.yaw), self.hover_throttle)

    def body(self) -> BodyState:
        p = self.plant
        return BodyState(p.attitude(self.yaw), p.rates if self.rigid else (0.0, 0.0, 0.0))  # type: ignore[attr-defined]

    def attitude_estimate(self, yaw: float = 0.0) -> Quat:
        """The autopilot's attitude estimate now (what its telemetry reports)."""
        q = self.plant.attitude(yaw)
        return self.sensing.estimate(q) if self.sensing is not None else q

    def step(self, target: AttitudeTarget, dt: float) -> None:
        """Fly ``target`` for ``dt`` s."""
        p = self.plant
        sensing = self.sensing
        if self.ident is not None:
            if sensing is not None:  # the estimate's error for the telemetry; the fit is the loop
                sensing.advance(dt)
            self._step_identified(target, dt)
            return
        if self.inner is None:
            if sensing is not None:
                sensing.advance(dt)
            d = body_z_of(target.q)
            T = target.thrust * self.full_thrust
            if self.rigid:
                p.step_ideal((-d[0], -d[1], -d[2]), T, dt)  # type: ignore[attr-defined]
            else:
                p.step((-d[0], -d[1], -d[2]), T, dt)
            return
        n = max(1, int(round(dt / self.dt)))
        h = dt / n
        inner = self.inner
        for _ in range(n):
            if sensing is None:
                body = BodyState(p.att, p.rates)  # type: ignore[attr-defined]
            else:
                body = BodyState(*sensing.body(p.att, p.rates, h))  # type: ignore[attr-defined]
            p.step(inner.update(target, body, h), h)

    def _step_identified(self, target: AttitudeTarget, dt: float) -> None:
        ident = self.ident
        assert ident is not None
        ident.command(target)
        n = max(1, int(round(dt / self.dt)))
        h = dt / n
        full = self.full_thrust
        p = self.plant
        for _ in range(n):
            att, u, rates = ident.step(h)
            p.step_attitude(att, min(max(u, 0.0), 1.0) * full, rates, h)  # type: ignore[attr-defined]

    def step_force(self, thrust_dir: Vec3, thrust_n: float, dt: float, yaw: float = 0.0) -> None:
        """Fly a thrust force (unit direction, newtons) through the same inner loop."""
        if not self.rigid:
            self.plant.step(thrust_dir, thrust_n, dt)
            return
        if thrust_n <= 0.0:  # disarmed: rotors off, no inner loop
            self.plant.step((0.0, 0.0, 0.0, 0.0), dt)
            return
        u = thrust_n / (self.full_thrust * self.plant.cfg.thrust_scale)
        if self.angle_boost:  # the firmware boosts by 1/cos(tilt): ask for the vertical part
            u *= max(-thrust_dir[2], 0.1)
        q = attitude_from_b3((-thrust_dir[0], -thrust_dir[1], -thrust_dir[2]), yaw)
        self.step(AttitudeTarget(q, min(max(u, 0.0), 1.0)), dt)

    def tilt_deg(self) -> float:
        d = self.plant.thrust_dir
        return math.degrees(math.acos(max(-1.0, min(1.0, -d[2]))))
