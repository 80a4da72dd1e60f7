"""Vehicle presets (``--vehicle-preset NAME`` / ``vehicle_preset: NAME``): one airframe's plant
truth and the controller's nominal model set together, so the two agree unless a file or a
``--set`` says otherwise (issue 9).

- ``px4-sih``: PX4's SIH quadrotor (src/modules/simulation/simulator_sih, parameters SIH_*):
  1.0 kg, diag(0.025, 0.025, 0.030) kg m^2, 5 N and 0.1 N m per rotor (SIH_T_MAX, SIH_Q_MAX),
  roll/pitch arm 0.2 m (SIH_L_ROLL, i.e. 0.283 m centre to rotor on the X), rotor time constant
  0.05 s (SIH_T_TAU), drag 1.0 N/(m/s) (SIH_KDV) and 0.025 N m/(rad/s) (SIH_KDW), thrust linear in
  the actuator output; hover at 0.51 of full thrust with the 0.05 kg load.
- ``ardupilot-quad``: ArduPilot SITL's default ``quad`` frame (libraries/SITL/SIM_Frame.cpp,
  SIM_Motor.cpp): 3.0 kg, 0.35 m "diagonal" (SIM_Motor puts the rotors at that distance from the
  centre), inertia as SIM_Frame computes it, MOT_THST_EXPO 0.65, spin 0.15..0.95, hover throttle
  0.39. SITL's ``quad`` is a **plus** frame (Tools/autotest/pysim/vehicleinfo.py, FRAME_TYPE 0);
  this plant is an X frame, as SITL's ``-f X``: start SITL with that frame to compare.
- ``paper``: the paper's 0.21 kg vehicle (Section 4) with a plausible airframe of that size.

Each preset also carries the experiment's load (0.05 kg on 0.4 m, paper Section 5) for the SITL
vehicles with a physical drag of that load (``LOAD_DRAG``), the limits and the thrust model of
that vehicle. The paper's disturbance force on the quadrotor (Delta_q) stays as configured.
"""

from __future__ import annotations

import math
from typing import Any

# Drag of the 0.05 kg load, Delta_l = -c v|v| (N): 1/2 rho C_d A of a ~7 cm bag is ~0.002; 0.01 is
# five times that. The paper's 0.1 (its Section 4, for its own simulation) would decelerate this
# light load at 0.2 g at 1 m/s and tilt the cable by 11 deg: the paper's vehicle keeps it.
LOAD_DRAG = 0.01

# plant.delays of the lab both SITL presets fly in (companion/model/sensing.py). Mocap: an
# OptiTrack / Vicon system at 120 Hz (the emitter's default rate) reports a frame 3-6 ms after the
# exposure (processing + NatNet / DataStream), plus the LAN and the receiver: 8 ms from exposure to
# the companion's socket. The 120 Hz grid adds its own hold (4 ms on average) on top.
MOCAP_LATENCY_S = 0.008
MOCAP_RATE_HZ = 120.0

PRESETS: dict[str, dict[str, Any]] = {
    "px4-sih": {
        "vehicle": {"quad_mass": 1.0, "load_mass": 0.05, "cable_length": 0.4},
        "plant": {
            "model": "rigid-body",
            "quad_mass": 1.0,
            "load_mass": 0.05,
            "cable_length": 0.4,
            "load_drag": LOAD_DRAG,
            "thrust_max": 20.0,
            "rigid_body": {
                "inertia": [0.025, 0.025, 0.030],
                "arm_length": 0.2 * math.sqrt(2.0),
                "motor_tau": 0.05,
                "motor_thrust_max": 5.0,
                "motor_torque_max": 0.1,
                "thrust_expo": 0.0,
                "spin_min": 0.0,
                "spin_max": 1.0,
                "body_drag": 1.0,
                "angular_drag": 0.025,
            },
            # PX4 SIH's sensing (src/modules/simulation/simulator_sih/sih.cpp,
            # reconstruct_sensors_signals): white noise on every IMU sample while the thrust is
            # non-zero, gyro sigma 0.14 / 0.07 / 0.03 rad/s, accel 0.5 / 1.7 / 1.4 m/s^2 (0.01
            # and 0.1 when disarmed; the newest main disables the armed levels, "too much noise
            # at least for the low update rate": set these to 0.01 / 0.1 for such a build). The
            # PX4 inner-loop model filters the gyro itself (IMU_GYRO_CUTOFF 40 Hz). EKF2's
            # attitude error: 1.5 deg rms with 0.05 s correlation gives the ~1.4 deg rms above
            # 2 Hz measured in SIH's ATTITUDE_QUATERNION (firmware.md). ATTITUDE_QUATERNION at the
            # 50 Hz the companion asks for, 4 ms after the estimate (MAVLink stream scheduling);
            # a set point acts 4 ms after it is sent (receiver -> mc_att_control's next run at
            # IMU_INTEG_RATE 250 Hz).
            "delays": {
                "mocap_latency_s": MOCAP_LATENCY_S,
                "mocap_rate_hz": MOCAP_RATE_HZ,
                "attitude_delay_s": 0.004,
                "attitude_rate_hz": 50.0,
                "setpoint_delay_s": 0.004,
                "gyro_noise": [0.14, 0.07, 0.03],
                "accel_noise": [0.5, 1.7, 1.4],
                "attitude_noise_deg": 1.5,
                "attitude_noise_tau_s": 0.05,
            },
        },
        "limits": {"thrust_max": 17.0, "thrust_min": 2.0, "tilt_max_deg": 35.0},
        # Normalised thrust = T / (4 x 5 N): SIH is linear and PX4 scales by the full thrust, so
        # the weight with the load (10.30 N) is 0.515.
        "thrust_model": {"kind": "linear", "hover_throttle": 0.515, "hover_thrust": None},
        "sim_vehicle": {"hover_throttle": 0.5},
        "mavlink": {"autopilot": "px4"},
    },
    "ardupilot-quad": {
        "vehicle": {"quad_mass": 3.0, "load_mass": 0.05, "cable_length": 0.4},
        "plant": {
            "model": "rigid-body",
            "quad_mass": 3.0,
            "load_mass": 0.05,
            "cable_length": 0.4,
            "load_drag": LOAD_DRAG,
            "thrust_max": 75.4,
            "rigid_body": {
                # SIM_Frame: inertia m/4 (d/2)^2, m/2 (d/2)^2 of the 0.35 m frame, rotors at d.
                "inertia": [0.02297, 0.02297, 0.04594],
                "arm_length": 0.35,
                # m g / (4 x 0.39): the frame's hover throttle. SIM_Motor has no lag, only a
                # 150 /s slew limit: with 10 ms here real ArduPilot SITL limit-cycled at hover.
                "motor_thrust_max": 18.86,
                "motor_tau": 0.002,
                # SIM_Motor yaw: 0.0175 x command x thrust -> 0.182 N m at full thrust.
                "motor_torque_max": 0.182,
                "thrust_expo": 0.65,
                "spin_min": 0.15,
                "spin_max": 0.95,
                # Rotor momentum drag ~0.72 N/(m/s) at hover plus the frame's quadratic drag.
                "body_drag": 0.8,
                "angular_drag": 0.0015,
            },
            # ArduPilot SITL's sensing: SIM_GYR1_RND and SIM_ACC1_RND default to 0
            # (libraries/SITL/SITL.cpp), so the IMU and the EKF3 output are nearly noise-free
            # (firmware.md). ATTITUDE_QUATERNION at the 50 Hz asked for, 3 ms after the estimate;
            # GUIDED takes a target at the next 400 Hz main-loop run, 3 ms after it is sent.
            "delays": {
                "mocap_latency_s": MOCAP_LATENCY_S,
                "mocap_rate_hz": MOCAP_RATE_HZ,
                "attitude_delay_s": 0.003,
                "attitude_rate_hz": 50.0,
                "setpoint_delay_s": 0.003,
                "gyro_cutoff_hz": 20.0,
            },
        },
        "limits": {"thrust_max": 60.0, "thrust_min": 6.0, "tilt_max_deg": 35.0},
        # ArduPilot's throttle is thrust-linearised (MOT_THST_EXPO): T / (4 x 18.86 N), so the
        # weight with the load (29.92 N) is 0.397. (Real SITL hovered at 0.367: its air density.)
        "thrust_model": {"kind": "linear", "hover_throttle": 0.397, "hover_thrust": None},
        "sim_vehicle": {"hover_throttle": 0.39},
        "mavlink": {"autopilot": "ardupilot"},
    },
    "paper": {
        "vehicle": {"quad_mass": 0.21, "load_mass": 0.09, "cable_length": 0.6},
        "plant": {
            "quad_mass": 0.21,
            "load_mass": 0.05,
            "cable_length": 0.6,
            "thrust_max": 8.0,
            "rigid_body": {
                "inertia": [2.5e-4, 2.5e-4, 4.5e-4],
                "arm_length": 0.1,
                "motor_tau": 0.03,
                "motor_thrust_max": 2.0,
                "motor_torque_max": 0.02,
                "thrust_expo": 0.0,
                "spin_min": 0.0,
                "spin_max": 1.0,
                "body_drag": 0.1,
                "angular_drag": 1e-3,
            },
        },
        "limits": {"thrust_max": 7.5, "thrust_min": 0.3, "tilt_max_deg": 40.0},
        # 4 x 2 N full thrust: the nominal weight 2.94 N is 0.368.
        "thrust_model": {"kind": "linear", "hover_throttle": 0.368, "hover_thrust": None},
    },
}


def preset(name: str) -> dict[str, Any]:
    """The override mapping of preset ``name``; ValueError names the known ones."""
    if name not in PRESETS:
        raise ValueError(f"unknown vehicle preset {name!r} (known: {', '.join(PRESETS)})")
    return PRESETS[name]
