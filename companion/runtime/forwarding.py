"""Mocap forwarding: the vehicle's pose to the autopilot's estimator (``forward.*``), and the EKF
origin an ArduPilot without GPS needs before it can use it.

:class:`Forwarder` sends VISION_POSITION_ESTIMATE or ODOMETRY (spec mavlink.md) at
``forward.rate_hz`` from the control cycle, stamped with the frame's exposure time on the
companion's boot clock. :func:`set_origin` sends SET_GPS_GLOBAL_ORIGIN at ``forward.origin`` and,
after it, MAV_CMD_DO_SET_HOME (COMMAND_INT) at the same point (``Copter::set_home`` fails until an
origin exists), when ArduPilot has no GPS (companion.runtime.preflight.no_gps). Whether the
estimator fuses the forwarded pose is checked before (companion.runtime.preflight).
"""

from __future__ import annotations

import logging
import math
from typing import Any

from companion.config import Config
from companion.config.runtime import ForwardConfig
from companion.mavlink.streams import RESULT_NAMES

from .preflight import no_gps

log = logging.getLogger(__name__)

MAV_CMD_DO_SET_HOME = 179
MAV_FRAME_GLOBAL = 0  # altitude AMSL


class Forwarder:
    """The vehicle's mocap pose to the autopilot's estimator, at ``forward.rate_hz``."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.period = 1.0 / cfg.forward.rate_hz
        self._t_forward = -math.inf

    def send(self, link: Any, now: float, frame: Any, st: Any) -> None:
        """Forward ``frame``'s vehicle pose (``st``: the estimate, for ODOMETRY's velocity) when
        its slot at ``forward.rate_hz`` has come."""
        veh = frame.vehicle
        if veh is None or not veh.valid or now - self._t_forward < self.period:
            return
        # Advance the schedule by one period rather than to "now": sends wait for the next cycle,
        # and restarting from "now" would lower the rate (30 Hz at a 100 Hz loop gave 25 Hz).
        nxt = self._t_forward + self.period
        self._t_forward = nxt if now - nxt < self.period else now
        fwd = self.cfg.forward
        # Stamp with the exposure (receive) time on the companion's boot clock, not the send time.
        usec = max(0, int(link.time_boot_ms() * 1000 - (now - frame.t_recv) * 1e6))
        if fwd.message == "odometry":
            v = st.v_Q if st is not None else None
            # ArduPilot takes ODOMETRY only in LOCAL_FRD / BODY_FRD (spec mavlink.md).
            frame_id = "local_frd" if self.cfg.mavlink.autopilot == "ardupilot" else fwd.frame
            link.send_odometry(usec, veh.p, veh.quat, v, frame=frame_id)
        else:
            link.send_vision_position_estimate(usec, veh.p, veh.quat)


async def set_origin(
    fwd: ForwardConfig, link: Any, params: dict[str, float | None]
) -> dict[str, Any]:
    """SET_GPS_GLOBAL_ORIGIN, then MAV_CMD_DO_SET_HOME at the same point, when ArduPilot has
    no GPS (``forward.set_origin``; ``params`` the autopilot's, for :func:`~companion.runtime.
    preflight.no_gps`); returns what was done, for the log and the run summary."""
    if fwd.set_origin == "never":
        why = None
    elif fwd.set_origin == "always":
        why = "forward.set_origin: always"
    else:
        why = no_gps(params, link.gps_fix_type)
    if why is None:
        why_not = "forward.set_origin: never" if fwd.set_origin == "never" else "GPS present"
        log.info("EKF origin: not sent (%s)", why_not)
        return {"sent": False, "why": why_not}
    o = fwd.origin
    link.send_set_gps_global_origin(o.lat_deg, o.lon_deg, o.alt_m)
    res = await link.command_int(
        MAV_CMD_DO_SET_HOME,
        MAV_FRAME_GLOBAL,
        (0.0, 0.0, 0.0, 0.0),
        round(o.lat_deg * 1e7),
        round(o.lon_deg * 1e7),
        o.alt_m,
        timeout=1.5,
    )
    home = "no answer" if res is None else RESULT_NAMES.get(res.result, str(res.result))
    origin = {"sent": True, "why": why, "lat_deg": o.lat_deg, "lon_deg": o.lon_deg,
              "alt_m": o.alt_m, "home": home}  # fmt: skip
    log.info(
        "EKF origin and home sent at %.7f, %.7f, %.1f m AMSL (%s); DO_SET_HOME: %s",
        o.lat_deg,
        o.lon_deg,
        o.alt_m,
        why,
        home,
    )
    if home != "ACCEPTED":
        log.warning("ArduPilot did not accept MAV_CMD_DO_SET_HOME (%s): home is unset", home)
    return origin
