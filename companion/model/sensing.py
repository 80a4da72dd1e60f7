"""The loop's delays and the autopilot's sensing noise (issue 16 item 1, ``plant.delays``): one
model shared by the offline simulator (companion/sim/offline.py), the simulated MAVLink vehicle
(companion/vehicle/sim_vehicle.py) and the physics servers (companion/vehicle/firmware_*.py).

- :class:`DelayLine`: a signal sampled on a fixed grid of ``rate_hz`` (or at every offer) and
  returned ``latency_s`` after each capture, held (zero-order) until the next one arrives. It
  models the mocap path (capture -> companion), the attitude telemetry (estimator ->
  ATTITUDE_QUATERNION -> companion) and the set-point transport (companion -> autopilot).
- :class:`AttitudeError`: the autopilot's attitude-estimate error, a first-order Gauss-Markov
  small rotation per body axis, ``x_{k+1} = a x_k + sqrt(1 - a^2) sigma w_k`` with
  ``a = exp(-dt / tau)`` (the exact discretisation: stationary rms ``sigma`` for any ``dt``),
  applied as ``q_est = q (x) dq(x)`` (body frame). Started from its stationary distribution.
- :class:`GyroNoise`: white gyro noise of std ``sigma`` per axis and per sample (what PX4 SIH
  and ArduPilot SITL add to each IMU sample), optionally through a first-order low-pass
  ``y += alpha (w - y)``, ``alpha = dt / (RC + dt)``, ``RC = 1 / (2 pi f_c)``: the firmware's
  gyro filter where the inner-loop model has none of its own. Only the noise is filtered, so the
  true rates reach the inner loop exactly as without noise.
- :class:`ImuSensing`: both noises for one vehicle: what its inner loop measures of itself
  (:meth:`ImuSensing.body`) and what its telemetry reports (:meth:`ImuSensing.estimate`).

Each noise process draws from its own :class:`Normals` stream seeded from the run's seed, so that the
runs are reproducible and the other random streams (measurement noise, gusts) are unchanged by
switching the sensing noise on. Zero delays and zero noise are the ideal loop: the simulators
then skip this module, so that earlier results are reproduced bit for bit.

Pure computation: plain floats and tuples, a deque (numpy only draws the normals in blocks);
no I/O.
"""

from __future__ import annotations

import hashlib
import math
from collections import deque
from typing import Any, Generic, TypeVar

import numpy as np

from companion.config.core import LoopDelays
from companion.geometry import quat_mul
from companion.types import Quat, Vec3

T = TypeVar("T")

# Sample times closer than this are the same instant (float grids of truth steps).
EPS_T = 1e-9


def mocap_active(d: LoopDelays) -> bool:
    """Whether the mocap path is not the ideal one (latency, or a rate of its own)."""
    return d.mocap_latency_s > 0.0 or d.mocap_rate_hz is not None


def telemetry_active(d: LoopDelays) -> bool:
    """Whether the attitude telemetry is delayed or sampled at a rate of its own."""
    return d.attitude_delay_s > 0.0 or d.attitude_rate_hz is not None


def noise_active(d: LoopDelays) -> bool:
    """Whether the autopilot's IMU noise (gyro or attitude estimate) is on."""
    return d.attitude_noise_deg > 0.0 or any(s > 0.0 for s in d.gyro_noise)


def delays_active(d: LoopDelays) -> bool:
    """Whether any delay or sampling differs from the ideal loop (noise not counted)."""
    return mocap_active(d) or telemetry_active(d) or d.setpoint_delay_s > 0.0


def sub_seed(seed: int, stream: str) -> str:
    """The seed of one named random stream of a run (:class:`Normals` hashes it with SHA-256:
    independent of PYTHONHASHSEED and of the run's other streams)."""
    return f"{stream}:{int(seed)}"


class Normals:
    """Standard normal draws of one seeded stream, made in blocks by numpy (a draw costs
    ~0.05 us here against ~0.5 us for ``random.gauss``), reproducible from ``seed`` alone."""

    __slots__ = ("_g", "_buf", "_i")

    BLOCK = 1024  # draws of three

    def __init__(self, seed: int | str) -> None:
        h = hashlib.sha256(str(seed).encode()).digest()
        self._g = np.random.default_rng(int.from_bytes(h[:8], "little"))
        self._buf: list[float] = []
        self._i = 0

    def three(self) -> tuple[float, float, float]:
        i, b = self._i, self._buf
        if i + 3 > len(b):
            b = self._buf = self._g.standard_normal(self.BLOCK * 3).tolist()
            i = 0
        self._i = i + 3
        return b[i], b[i + 1], b[i + 2]

    def take(self, n: int) -> np.ndarray:
        """The next ``n`` draws of three as an (n, 3) array: what ``n`` calls of :meth:`three`
        return (the same blocks of the generator), and the stream advanced past them."""
        parts = [np.asarray(self._buf[self._i :], dtype=float)]
        have = parts[0].size
        need = 3 * n
        while have < need:
            blk = self._g.standard_normal(self.BLOCK * 3)
            parts.append(blk)
            have += blk.size
        flat = np.concatenate(parts)
        out = flat[:need].reshape(n, 3)
        last = parts[-1]
        used_in_last = need - (have - last.size)
        if len(parts) > 1:
            self._buf = last.tolist()
            self._i = used_in_last
        else:
            self._i += need
        return out


class DelayLine(Generic[T]):
    """Samples of a signal, each returned ``latency_s`` after its capture and held until the next.

    :meth:`offer` the signal's value at every time it is known (e.g. each truth step); a sample
    is captured at the first offer at or after each grid time ``t0 + k / rate_hz`` (every offer
    when ``rate_hz`` is None). :meth:`get` at time ``t`` returns the newest sample captured at or
    before ``t - latency_s``, or None when none is old enough yet. Use :meth:`due` to skip
    computing values that would not be captured.
    """

    __slots__ = ("latency", "period", "next_t", "_q")

    def __init__(self, latency_s: float, rate_hz: float | None = None, t0: float = 0.0) -> None:
        if not (latency_s >= 0.0 and math.isfinite(latency_s)):
            raise ValueError(f"latency_s must be finite and >= 0, got {latency_s!r}")
        if rate_hz is not None and not (rate_hz > 0.0 and math.isfinite(rate_hz)):
            raise ValueError(f"rate_hz must be finite and > 0, got {rate_hz!r}")
        self.latency = float(latency_s)
        self.period = 1.0 / rate_hz if rate_hz is not None else None
        self.next_t = t0
        self._q: deque[tuple[float, T]] = deque()

    def due(self, t: float) -> bool:
        """Whether an offer at ``t`` would be captured."""
        return self.period is None or t >= self.next_t - EPS_T

    def offer(self, t: float, value: T) -> bool:
        """The signal's value at ``t``; True when it was captured as a sample."""
        p = self.period
        if p is not None:
            if t < self.next_t - EPS_T:
                return False
            # The next grid point after t (a paused caller does not get a burst of samples).
            k = math.floor((t - self.next_t) / p + EPS_T) + 1
            self.next_t += k * p
        self._q.append((t, value))
        return True

    def get(self, t: float) -> T | None:
        """The newest sample captured at or before ``t - latency_s`` (None: none yet)."""
        q = self._q
        edge = t - self.latency + EPS_T
        while len(q) > 1 and q[1][0] <= edge:
            q.popleft()
        if q and q[0][0] <= edge:
            return q[0][1]
        return None

    def get_each(self, times: list[float]) -> list[T | None]:
        """:meth:`get` at each of ``times`` (ascending), in one call."""
        q, lat = self._q, self.latency
        out: list[T | None] = []
        for t in times:
            edge = t - lat + EPS_T
            while len(q) > 1 and q[1][0] <= edge:
                q.popleft()
            out.append(q[0][1] if q and q[0][0] <= edge else None)
        return out

    def arrivals(self, t: float) -> list[tuple[float, T]]:
        """Every sample (capture time, value) that became available in ``(last call, t]``, in
        order, and forget them (the mocap path: each frame reaches the estimator once)."""
        q = self._q
        edge = t - self.latency + EPS_T
        out = []
        while q and q[0][0] <= edge:
            out.append(q.popleft())
        return out

    def oldest(self) -> T | None:
        """The oldest sample still held (before any is old enough: the first one captured, i.e.
        the state the loop started from)."""
        return self._q[0][1] if self._q else None

    def clear(self) -> None:
        self._q.clear()


def gauss_markov_coeffs(dt: float, tau: float, sigma: float) -> tuple[float, float]:
    """``(a, b)`` of the exact discretisation ``x_{k+1} = a x_k + b w_k`` over ``dt`` of a
    first-order Gauss-Markov process of stationary rms ``sigma`` and time constant ``tau``."""
    a = math.exp(-dt / tau)
    return a, sigma * math.sqrt(max(0.0, 1.0 - a * a))


def lowpass_alpha(dt: float, rc: float) -> float:
    """The first-order low-pass ``y += alpha (w - y)`` step of ``dt`` at time constant ``rc``."""
    return dt / (rc + dt)


def _small_rotation(x: float, y: float, z: float) -> Quat:
    """The unit quaternion of the small rotation vector ``(x, y, z)`` (rad): ``(1, v/2)``
    normalised, whose angle ``2 atan(|v|/2)`` is ``|v|`` to 1e-4 relative at 3 deg (no sin/cos on
    the hot path)."""
    n = 1.0 / math.sqrt(1.0 + 0.25 * (x * x + y * y + z * z))
    return (n, 0.5 * n * x, 0.5 * n * y, 0.5 * n * z)


class AttitudeError:
    """Gauss-Markov small-rotation error of an attitude estimate (rms ``rms_deg`` per axis)."""

    __slots__ = ("sigma", "tau", "rng", "x", "_dt", "_a", "_b")

    def __init__(self, rms_deg: float, tau_s: float, rng: Normals) -> None:
        if not (tau_s > 0.0):
            raise ValueError(f"attitude_noise_tau_s must be > 0, got {tau_s!r}")
        self.sigma = math.radians(rms_deg)
        self.tau = tau_s
        self.rng = rng
        s = self.sigma
        w = rng.three() if s > 0.0 else (0.0, 0.0, 0.0)
        self.x: Vec3 = (s * w[0], s * w[1], s * w[2])
        self._dt = -1.0
        self._a = self._b = 0.0

    def step(self, dt: float) -> None:
        """Advance ``dt`` s."""
        if self.sigma <= 0.0:
            return
        if dt != self._dt:
            self._dt = dt
            self._a, self._b = gauss_markov_coeffs(dt, self.tau, self.sigma)
        a, b, x = self._a, self._b, self.x
        w = self.rng.three()
        self.x = (a * x[0] + b * w[0], a * x[1] + b * w[1], a * x[2] + b * w[2])

    def apply(self, q: Quat) -> Quat:
        """``q (x) dq``: the true attitude seen through the current error (body frame)."""
        if self.sigma <= 0.0:
            return q
        x = self.x
        return quat_mul(q, _small_rotation(x[0], x[1], x[2]))


class GyroNoise:
    """White gyro noise (std ``sigma`` per axis and sample), low-passed at ``cutoff_hz`` (None:
    unfiltered, the inner-loop model filters its gyro itself)."""

    __slots__ = ("sigma", "rc", "rng", "y", "_dt", "_alpha", "on")

    def __init__(self, sigma: Vec3, cutoff_hz: float | None, rng: Normals) -> None:
        self.sigma = (float(sigma[0]), float(sigma[1]), float(sigma[2]))
        self.on = any(s > 0.0 for s in self.sigma)
        self.rc = 1.0 / (2.0 * math.pi * cutoff_hz) if cutoff_hz is not None else None
        self.rng = rng
        self.y: Vec3 = (0.0, 0.0, 0.0)
        self._dt = -1.0
        self._alpha = 1.0

    def sample(self, dt: float) -> Vec3:
        """The noise of the next gyro sample, ``dt`` s after the previous one."""
        if not self.on:
            return (0.0, 0.0, 0.0)
        s = self.sigma
        z = self.rng.three()
        w = (s[0] * z[0], s[1] * z[1], s[2] * z[2])
        if self.rc is None:
            self.y = w
            return w
        if dt != self._dt:
            self._dt = dt
            self._alpha = lowpass_alpha(dt, self.rc)
        a, y = self._alpha, self.y
        self.y = (y[0] + a * (w[0] - y[0]), y[1] + a * (w[1] - y[1]), y[2] + a * (w[2] - y[2]))
        return self.y


class ImuSensing:
    """The autopilot's view of its own body: estimate error + gyro noise, advanced per truth step.

    ``filter_gyro``: False where the inner-loop model runs the firmware's own gyro filter on its
    feedback (PX4: IMU_GYRO_CUTOFF in companion/model/inner_loop/px4.py), True where it has none
    (ArduPilot's model: INS_GYRO_FILTER is not modelled there), so the noise passes one filter.
    """

    __slots__ = ("att_err", "gyro", "q_est")

    def __init__(self, d: LoopDelays, seed: int, filter_gyro: bool = True) -> None:
        self.att_err = AttitudeError(
            d.attitude_noise_deg, d.attitude_noise_tau_s, Normals(sub_seed(seed, "att"))
        )
        self.gyro = GyroNoise(
            tuple(d.gyro_noise),  # type: ignore[arg-type]
            d.gyro_cutoff_hz if filter_gyro else None,
            Normals(sub_seed(seed, "gyro")),
        )
        self.q_est: Quat | None = None

    def advance(self, dt: float) -> None:
        """Advance the estimate error only (a plant without a rate loop)."""
        self.att_err.step(dt)

    def body(self, q: Quat, rates: Vec3, dt: float) -> tuple[Quat, Vec3]:
        """One IMU sample ``dt`` s after the last: the estimated attitude and measured rates."""
        self.att_err.step(dt)
        n = self.gyro.sample(dt)
        qe = self.att_err.apply(q)
        self.q_est = qe
        return qe, (rates[0] + n[0], rates[1] + n[1], rates[2] + n[2])

    def estimate(self, q: Quat) -> Quat:
        """The estimator's attitude for the true attitude ``q`` now (telemetry)."""
        return self.att_err.apply(q)


def scaled(d: LoopDelays, **factors: float) -> LoopDelays:
    """``d`` with its latencies / noise levels multiplied by ``factors`` (keys: mocap_latency,
    attitude_delay, setpoint_delay, gyro_noise, attitude_noise; the Monte Carlo's draws)."""
    f: dict[str, Any] = {k: float(v) for k, v in factors.items()}
    known = {"mocap_latency", "attitude_delay", "setpoint_delay", "gyro_noise", "attitude_noise"}
    bad = set(f) - known
    if bad:
        raise ValueError(f"unknown delay factor(s) {sorted(bad)} (known: {sorted(known)})")
    g = f.get("gyro_noise", 1.0)
    return d.model_copy(
        update={
            "mocap_latency_s": d.mocap_latency_s * f.get("mocap_latency", 1.0),
            "attitude_delay_s": d.attitude_delay_s * f.get("attitude_delay", 1.0),
            "setpoint_delay_s": d.setpoint_delay_s * f.get("setpoint_delay", 1.0),
            "gyro_noise": tuple(s * g for s in d.gyro_noise),
            "attitude_noise_deg": d.attitude_noise_deg * f.get("attitude_noise", 1.0),
        }
    )
