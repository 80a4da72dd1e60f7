"""6-DoF quadrotor (X frame) with rotors, carrying the cable-slung load (issue 9; spec "Truth model").

The vehicle is a rigid body: position ``p_Q``, velocity ``v_Q``, attitude ``R`` (quaternion
body FRD -> NED) and body rates ``w_b``, driven by four rotors:

    rotor i:   s_i = clamp((u_i - spin_min)/(spin_max - spin_min), 0, 1),
               f(s) = (1 - e) s + e s^2  (thrust curve, e = thrust_expo: linear or "expo"),
               n_i_dot = (sqrt(k f(s_i)) - n_i)/motor_tau   (normalised rotor speed),
               T_i = T_max n_i^2,   Q_i = Q_max n_i^2  (k = true thrust scale x battery sag)
    thrust     F = -(sum T_i) R e3
    torques    tau = sum (r_i x (0, 0, -T_i)) + yaw_i Q_i e3 - c_w w_b
    rotation   J w_b_dot = tau - w_b x J w_b,   R_dot = R S(w_b)

The cable is attached at the centre of mass (it exerts no torque), so the translational part is
the reduced model (9)-(13) of companion.model.plant with the rotor thrust plus the body drag
``-c_v v_Q`` and the paper's ``Delta_q`` as the force on the quadrotor; taut / slack / re-tension
and the floor are inherited from :class:`~companion.model.plant.SlungLoadPlant`.

Integration: semi-implicit (symplectic) Euler at the truth rate, the rotor lag exact for a held
command, the attitude by the exact exponential of the body rates, ``q`` rotated (stays unit).
That is one force evaluation per sub-step instead of RK4's four: the 1 kHz step must stay plain
and cheap (see tools/bench.py). Its accuracy is checked against the RK4 reduced model in the
tests (the ideal inner loop below makes the two the same equations).

Ideal inner loop (``inner_loop: paper``): :meth:`step_ideal` skips the rotors and rotation, the
thrust direction follows the paper's first-order lag and the thrust is applied as commanded, so
with it this plant and the reduced one integrate the same model.
"""

from __future__ import annotations

import math

from companion.config.core import PlantConfig
from companion.geometry import attitude_from_b3
from companion.types import Quat, Vec3

from .inner_loop.base import X_LAYOUT, Motors
from .plant import SlungLoadPlant
from .schedule import load_mass_at, thrust_scale_at


class RigidBodyPlant(SlungLoadPlant):
    """Rigid-body quadrotor + slung load; see the module docstring."""

    def __init__(
        self,
        cfg: PlantConfig,
        disturbances: bool = True,
        truth_rate: float = 1000.0,
        seed: int = 0,
    ) -> None:
        rb = cfg.rigid_body
        self.rb = rb
        self.J = tuple(rb.inertia)
        self.t_max = rb.motor_thrust_max
        self.k_q = rb.motor_torque_max / rb.motor_thrust_max
        a = rb.arm_length
        # Per rotor: roll arm (-y), pitch arm (x), yaw torque per newton of thrust.
        self._arms = tuple((-a * y, a * x, s * self.k_q) for x, y, s in X_LAYOUT)
        self.body_drag = rb.body_drag if disturbances else 0.0
        self.angular_drag = rb.angular_drag
        self.att: Quat = (1.0, 0.0, 0.0, 0.0)
        self.rates: Vec3 = (0.0, 0.0, 0.0)
        self.motor_speed: list[float] = [0.0] * 4
        self.motor_cmd: list[float] = [0.0] * 4
        self._f_ext: Vec3 = (0.0, 0.0, 0.0)  # non-gravity force on the quadrotor, last sub-step
        self._acc: tuple[Vec3, Vec3] = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))  # v_L_dot, omega_dot
        super().__init__(cfg, disturbances=disturbances, truth_rate=truth_rate, seed=seed)

    # ---------------------------------------------------------------- state
    def reset(
        self,
        p_L: Vec3,
        v_L: Vec3 = (0.0, 0.0, 0.0),
        q: Vec3 = (0.0, 0.0, 1.0),
        omega: Vec3 = (0.0, 0.0, 0.0),
        t: float = 0.0,
        att: Quat = (1.0, 0.0, 0.0, 0.0),
    ) -> None:
        """Place the system; rotors spin at the speed that holds the whole weight (hover)."""
        super().reset(p_L, v_L, q, omega, t)
        n = math.sqrt(sum(c * c for c in att))
        self.att = (att[0] / n, att[1] / n, att[2] / n, att[3] / n)
        self.rates = (0.0, 0.0, 0.0)
        share = self.m_A * self.g / (4.0 * self.t_max * self.cfg.thrust_scale)
        n_h = math.sqrt(min(max(share, 0.0), 1.0))
        self.motor_speed = [n_h] * 4
        self.motor_cmd = [self.u_for_speed(n_h)] * 4
        b3 = self._b3()
        self.x[12:15] = [-b3[0], -b3[1], -b3[2]]
        self.thrust = self.t_max * self.cfg.thrust_scale * 4.0 * n_h * n_h
        self._f_ext = (0.0, 0.0, -self.m_A * self.g)

    def u_for_speed(self, n: float) -> float:
        """Actuator output that settles the rotor at normalised speed ``n`` (inverse curve)."""
        rb = self.rb
        f = min(max(n * n, 0.0), 1.0)
        e = rb.thrust_expo
        s = f if e <= 1e-9 else (-(1.0 - e) + math.sqrt((1.0 - e) ** 2 + 4.0 * e * f)) / (2.0 * e)
        return rb.spin_min + s * (rb.spin_max - rb.spin_min)

    def _b3(self) -> Vec3:
        w, x, y, z = self.att
        return (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))

    @property
    def thrust_dir(self) -> Vec3:
        """Applied unit thrust direction ``-R e3``."""
        if self._ideal:
            return super().thrust_dir
        b3 = self._b3()
        return (-b3[0], -b3[1], -b3[2])

    def attitude_cos_tilt(self) -> float:
        """cos of the angle between body z and NED down (ArduPilot's cos_roll cos_pitch)."""
        return self._b3()[2]

    def attitude(self, yaw: float = 0.0) -> Quat:
        """The vehicle's attitude (``yaw`` is used only by the ideal inner loop)."""
        if self._ideal and not self._given_att:
            return super().attitude(yaw)
        return self.att

    @property
    def accel_body(self) -> Vec3:
        """Specific force in FRD (accelerometer, m/s^2): the non-gravity force over m_Q."""
        f = self._f_ext
        m = self.m_Q
        a = (f[0] / m, f[1] / m, f[2] / m)
        w, x, y, z = self.att  # R^T a
        r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
        r10, r11, r12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
        r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
        return (
            r00 * a[0] + r10 * a[1] + r20 * a[2],
            r01 * a[0] + r11 * a[1] + r21 * a[2],
            r02 * a[0] + r12 * a[1] + r22 * a[2],
        )

    _ideal = False
    _given_att = False  # step_attitude: the inner loop gives the attitude itself

    # ---------------------------------------------------------- commands
    def step(self, motors: Motors, dt: float) -> None:  # type: ignore[override]
        """Advance ``dt`` s holding the four actuator outputs ``motors`` (0..1)."""
        rb = self.rb
        span = rb.spin_max - rb.spin_min
        e = rb.thrust_expo
        k = thrust_scale_at(self.cfg, self.t)  # model error x battery sag
        cmd = []
        for u in motors:
            if not math.isfinite(u):
                u = 0.0
            s = min(max((u - rb.spin_min) / span, 0.0), 1.0)
            cmd.append(math.sqrt(min(k * ((1.0 - e) * s + e * s * s), 1.0)))
        self.motor_cmd = list(motors)
        n = max(1, int(round(dt * self.truth_rate)))
        h = dt / n
        for _ in range(n):
            if self._t_payload is not None and self.t >= self._t_payload - 1e-9:
                self._set_load_mass(load_mass_at(self.cfg, self._t_payload))
                self._t_payload = None
            self._rigid_substep(cmd, h)

    def step_ideal(self, thrust_dir_cmd: Vec3, thrust_cmd: float, dt: float) -> None:
        """The paper's inner loop: thrust direction lag ``attitude_tau``, thrust as commanded."""
        self._ideal = True
        SlungLoadPlant.step(self, thrust_dir_cmd, thrust_cmd, dt)

    def step_attitude(self, att: Quat, thrust_cmd: float, rates: Vec3, dt: float) -> None:
        """An inner loop that yields the attitude itself (``inner_loop: identified``): the thrust
        ``thrust_cmd`` (N, before the thrust scale) acts along its body z axis for ``dt`` s; no
        rotor or rotation dynamics (the identified model replaces them)."""
        self._ideal = self._given_att = True
        self.att, self.rates = att, rates
        b3 = self._b3()
        d = (-b3[0], -b3[1], -b3[2])
        self.x[12:15] = list(d)  # the direction is the model's, not the paper's lag
        SlungLoadPlant.step(self, d, thrust_cmd, dt)

    def _rigid_substep(self, n_cmd: list[float], h: float) -> None:
        a_m = 1.0 - math.exp(-h / self.rb.motor_tau)
        ns = self.motor_speed
        t_max = self.t_max
        T = tx = ty = tz = 0.0
        for i in range(4):
            ni = ns[i] + (n_cmd[i] - ns[i]) * a_m
            ns[i] = ni
            Ti = t_max * ni * ni
            arm = self._arms[i]
            T += Ti
            tx += arm[0] * Ti
            ty += arm[1] * Ti
            tz += arm[2] * Ti
        # Rotation: J w_dot = tau - w x J w - c_w w (semi-implicit: new rates, then attitude).
        Jx, Jy, Jz = self.J
        p, q_, r = self.rates
        cw = self.angular_drag
        p += h * (tx - (Jz - Jy) * q_ * r - cw * p) / Jx
        q_ += h * (ty - (Jx - Jz) * r * p - cw * q_) / Jy
        r += h * (tz - (Jy - Jx) * p * q_ - cw * r) / Jz
        self.rates = (p, q_, r)
        w, x, y, z = self.att
        ang = math.sqrt(p * p + q_ * q_ + r * r) * h
        if ang > 1e-12:
            c, sa = math.cos(0.5 * ang), math.sin(0.5 * ang) / ang * h
            dx, dy, dz = p * sa, q_ * sa, r * sa
            w, x, y, z = (
                w * c - x * dx - y * dy - z * dz,
                w * dx + x * c + y * dz - z * dy,
                w * dy - x * dz + y * c + z * dx,
                w * dz + x * dy - y * dx + z * c,
            )
            nq = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
            w, x, y, z = w * nq, x * nq, y * nq, z * nq
            self.att = (w, x, y, z)
        b3x, b3y, b3z = 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)
        self.thrust = T
        if self.slack:
            self._slack_rigid(T, (b3x, b3y, b3z), h)
            return
        s = self.x
        t = self.t
        # Force on the quadrotor other than gravity and tension: rotors and Delta_q (the body
        # drag depends on v_Q and is added in _trans).
        dq = self.quad_force(t + 0.5 * h)
        fx, fy, fz = -T * b3x + dq[0], -T * b3y + dq[1], -T * b3z + dq[2]
        vx, vy, vz = s[3], s[4], s[5]
        qx, qy, qz = s[6], s[7], s[8]
        wx, wy, wz = s[9], s[10], s[11]
        # Midpoint rule (RK2) on the translational state: two force evaluations per sub-step.
        a1 = self._trans(vx, vy, vz, qx, qy, qz, wx, wy, wz, fx, fy, fz)
        h2 = 0.5 * h
        mx, my, mz = vx + h2 * a1[0], vy + h2 * a1[1], vz + h2 * a1[2]
        mwx, mwy, mwz = wx + h2 * a1[3], wy + h2 * a1[4], wz + h2 * a1[5]
        mqx = qx + h2 * (wy * qz - wz * qy)
        mqy = qy + h2 * (wz * qx - wx * qz)
        mqz = qz + h2 * (wx * qy - wy * qx)
        a2 = self._trans(mx, my, mz, mqx, mqy, mqz, mwx, mwy, mwz, fx, fy, fz)
        s[0] += h * mx
        s[1] += h * my
        s[2] += h * mz
        qx += h * (mwy * mqz - mwz * mqy)
        qy += h * (mwz * mqx - mwx * mqz)
        qz += h * (mwx * mqy - mwy * mqx)
        vx, vy, vz = vx + h * a2[0], vy + h * a2[1], vz + h * a2[2]
        wx, wy, wz = wx + h * a2[3], wy + h * a2[4], wz + h * a2[5]
        tl = a2[6]
        self._acc = ((a2[0], a2[1], a2[2]), (a2[3], a2[4], a2[5]))
        self._f_ext = (a2[7] + tl * mqx, a2[8] + tl * mqy, a2[9] + tl * mqz)
        nn = 1.0 / math.sqrt(qx * qx + qy * qy + qz * qz)
        qx, qy, qz = qx * nn, qy * nn, qz * nn
        wq = wx * qx + wy * qy + wz * qz
        s[3], s[4], s[5] = vx, vy, vz
        s[6], s[7], s[8] = qx, qy, qz
        s[9], s[10], s[11] = wx - wq * qx, wy - wq * qy, wz - wq * qz
        s[12], s[13], s[14] = -b3x, -b3y, -b3z
        self.t = t + h
        self.tension = tl
        if tl < self.min_tension:
            self.min_tension = tl
        if tl < 0.0 and self.cfg.slack_model:
            self._go_slack()

    def _trans(
        self,
        vx: float,
        vy: float,
        vz: float,
        qx: float,
        qy: float,
        qz: float,
        wx: float,
        wy: float,
        wz: float,
        fx: float,
        fy: float,
        fz: float,
    ) -> tuple[float, ...]:
        """Taut model (9)-(13): (v_L_dot, omega_dot, T_L, force on the quadrotor) for the
        non-gravity force ``f`` on it before body drag."""
        m_Q, m_L, m_A, l = self.m_Q, self.m_L, self.m_A, self.l
        kd = self.body_drag
        Fx = fx - kd * (vx - l * (wy * qz - wz * qy))
        Fy = fy - kd * (vy - l * (wz * qx - wx * qz))
        Fz = fz - kd * (vz - l * (wx * qy - wy * qx))
        cd = self.drag_c
        lx, ly = -cd * vx * abs(vx), -cd * vy * abs(vy)
        ax, ay, az = lx / m_L - Fx / m_Q, ly / m_L - Fy / m_Q, -Fz / m_Q
        inv_l = 1.0 / l
        w2 = wx * wx + wy * wy + wz * wz
        rr = m_Q / m_L
        radial = qx * Fx + qy * Fy + qz * Fz - m_Q * l * w2 - rr * (qx * lx + qy * ly)
        inv_mA = 1.0 / m_A
        return (
            (radial * qx + (1.0 + rr) * lx) * inv_mA,
            (radial * qy + (1.0 + rr) * ly) * inv_mA,
            radial * qz * inv_mA + self.g,
            (qy * az - qz * ay) * inv_l,
            (qz * ax - qx * az) * inv_l,
            (qx * ay - qy * ax) * inv_l,
            (l * w2 + qx * ax + qy * ay + qz * az) / (1.0 / m_L + 1.0 / m_Q),
            Fx,
            Fy,
            Fz,
        )

    def _slack_rigid(self, T: float, b3: Vec3, h: float) -> None:
        b, t = self._two_body, self.t
        m_Q, m_L, g = self.m_Q, self.m_L, self.g
        dq = self.quad_force(t + 0.5 * h)
        kd = self.body_drag
        f = (
            -T * b3[0] + dq[0] - kd * b[3],
            -T * b3[1] + dq[1] - kd * b[4],
            -T * b3[2] + dq[2] - kd * b[5],
        )
        self._f_ext = f
        cd = self.drag_c
        aL = (-cd * b[9] * abs(b[9]) / m_L, -cd * b[10] * abs(b[10]) / m_L, g)
        for i in range(3):
            b[3 + i] += h * (f[i] / m_Q + (g if i == 2 else 0.0))
            b[i] += h * b[3 + i]
            b[9 + i] += h * aL[i]
            b[6 + i] += h * b[9 + i]
        self.x[12:15] = [-b3[0], -b3[1], -b3[2]]
        self.t = t + h
        d = (b[6] - b[0], b[7] - b[1], b[8] - b[2])
        dist = math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
        if dist >= self.l:
            self._go_taut(d, dist)

    def floor_contact(self, z_floor: float = 0.0) -> tuple[float, float]:
        z_Q, z_L = super().floor_contact(z_floor)
        if z_Q >= 0.0:  # a vehicle on the floor does not spin
            self.rates = (0.0, 0.0, 0.0)
        return z_Q, z_L

    def true_accels(self) -> tuple[Vec3, Vec3]:
        """(v_L_dot, omega_dot) of the taut model at the current state and thrust."""
        if self._ideal:
            return super().true_accels()
        return self._acc


def ideal_attitude(thrust_dir: Vec3, yaw: float) -> Quat:
    """Attitude of the ideal inner loop: body z opposite to the thrust direction, heading ``yaw``."""
    return attitude_from_b3((-thrust_dir[0], -thrust_dir[1], -thrust_dir[2]), yaw)
