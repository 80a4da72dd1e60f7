"""The controller factory: a controller by its name (``controller.type``).

Apart from the controllers' interface (companion.control.base), so that the base module imports
no controller and no controller imports its factory back.
"""

from __future__ import annotations

from companion.config import Config

from .base import Controller
from .proposed import CompositeBackstepping
from .quad import QuadBaseline


def make_controller(cfg: Config) -> Controller:
    """The controller named by ``cfg.controller.type``: 'proposed', 'no-do' or 'quad'."""
    kind = cfg.controller.type
    if kind in ("proposed", "no-do"):
        return CompositeBackstepping(cfg, observers=(kind == "proposed"))
    if kind == "quad":
        return QuadBaseline(cfg)
    raise ValueError(f"unknown controller {kind!r}")


CONTROLLERS = ("proposed", "no-do", "quad")
