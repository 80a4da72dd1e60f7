"""The simulated autopilot's own position controller (POSCTL / Hold / LOITER / LAND).

A cascaded PD + I on the quadrotor position with the load treated as extra mass: the acceleration
command ``a = k_p (p_ref - p_Q) + k_d (v_ref - v_Q) + k_i int(p_ref - p_Q)`` becomes the thrust
force ``F = m_A (a - g e3)``. About 2.5 rad/s: stiff enough to hold against the paper's disturbance
forces (up to 0.5 N) to ~0.15 m, yet below the load's pendulum frequency (~4 rad/s) so it does not
excite the swing. It is the vehicle's fallback, not the paper's controller.
"""

from __future__ import annotations

import math

from companion.types import Vec3


class PositionHold:
    """Position hold / descent on p_Q; ``update`` returns (unit thrust direction, thrust N)."""

    def __init__(
        self,
        mass: float,
        gravity: float,
        k_p: float = 6.0,
        k_d: float = 4.5,
        k_i: float = 4.0,
        a_max: float = 4.0,
        i_max: float = 3.0,
        tilt_max_deg: float = 35.0,
    ) -> None:
        self.m = mass
        self.g = gravity
        self.k_p, self.k_d, self.k_i = k_p, k_d, k_i
        self.a_max = a_max
        self.i_max = i_max
        self.tan_tilt = math.tan(math.radians(tilt_max_deg))
        self.p_ref: Vec3 = (0.0, 0.0, 0.0)
        self.v_ref: Vec3 = (0.0, 0.0, 0.0)
        self.i: list[float] = [0.0, 0.0, 0.0]

    def hold_at(self, p: Vec3, v: Vec3 = (0.0, 0.0, 0.0), keep_integral: bool = True) -> None:
        """Hold where a vehicle at ``p`` moving at ``v`` comes to rest (as PX4/ArduPilot brake):
        the PD loop's stopping distance is about ``v k_d / k_p``."""
        lead = self.k_d / self.k_p
        self.p_ref = (p[0] + lead * v[0], p[1] + lead * v[1], p[2] + lead * v[2])
        self.v_ref = (0.0, 0.0, 0.0)
        if not keep_integral:
            self.i = [0.0, 0.0, 0.0]

    def descend(self, rate: float, dt: float) -> None:
        """Move the reference down (NED +z) at ``rate`` m/s."""
        self.v_ref = (0.0, 0.0, rate)
        self.p_ref = (self.p_ref[0], self.p_ref[1], self.p_ref[2] + rate * dt)

    def update(self, p: Vec3, v: Vec3, dt: float) -> tuple[Vec3, float]:
        a = [0.0, 0.0, 0.0]
        for k in range(3):
            e = self.p_ref[k] - p[k]
            self.i[k] = max(-self.i_max, min(self.i_max, self.i[k] + self.k_i * e * dt))
            ak = self.k_p * e + self.k_d * (self.v_ref[k] - v[k]) + self.i[k]
            a[k] = max(-self.a_max, min(self.a_max, ak))
        # Horizontal acceleration limited by the tilt budget at hover thrust.
        up = self.g - a[2]
        h = math.hypot(a[0], a[1])
        hmax = max(up, 0.2 * self.g) * self.tan_tilt
        if h > hmax:
            a[0] *= hmax / h
            a[1] *= hmax / h
        F = (self.m * a[0], self.m * a[1], self.m * (a[2] - self.g))
        T = math.sqrt(F[0] * F[0] + F[1] * F[1] + F[2] * F[2])
        if T < 1e-6:
            return (0.0, 0.0, -1.0), 0.0
        return (F[0] / T, F[1] / T, F[2] / T), T
