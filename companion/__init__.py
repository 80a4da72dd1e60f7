"""Slung-load companion: the paper's composite backstepping controller on a companion computer.

Data flow: mocap input -> state estimation -> controller -> set-point conversion -> MAVLink output,
with the safety supervisor around it and the simulator beside it.
"""

__version__ = "0.1.0"
