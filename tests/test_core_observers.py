"""Finite-time disturbance observers converge on a known disturbance."""

import math

import numpy as np
import pytest

from companion.config.core import ObserverConfig
from companion.control.observers import FiniteTimeObserver


def run_observer(cfg: ObserverConfig, d_of_t, T=4.0, h=0.01, sub=20):
    """x_dot = f(t) + d(t), integrated finely; the observer samples it at h."""
    obs = FiniteTimeObserver(cfg, clamp=100.0)
    x = np.zeros(3)
    obs.reset(tuple(x))
    f = lambda t: np.array([math.sin(t), 0.5, -0.2 * t])  # noqa: E731
    errs = []
    for k in range(int(T / h)):
        t = k * h
        d_hat = np.array(obs.update(tuple(x), tuple(f(t)), h))
        errs.append((t, np.linalg.norm(d_hat - d_of_t(t))))
        for j in range(sub):
            tt = t + j * h / sub
            x = x + h / sub * (f(tt) + d_of_t(tt))
    return errs


@pytest.mark.parametrize("variant", ["super-twisting", "boundary-layer"])
def test_observer_converges_on_constant_disturbance(variant):
    d = np.array([0.3, -0.4, 0.8])
    cfg = ObserverConfig(k_d1=6.0, k_d2=8.0, variant=variant, boundary_layer=0.01)
    errs = run_observer(cfg, lambda t: d)
    late = [e for t, e in errs if t >= 2.5]
    assert max(late) < 0.1 * np.linalg.norm(d)
    early = [e for t, e in errs if t < 0.1]
    assert early[0] == pytest.approx(np.linalg.norm(d))  # it really had to learn it


def test_observer_tracks_slowly_varying_disturbance():
    d = lambda t: np.array([0.3 * math.sin(0.5 * t), 0.2 + 0.3 * math.cos(0.25 * t), 0.0])  # noqa: E731
    errs = run_observer(ObserverConfig(k_d1=6.0, k_d2=8.0), d, T=10.0)
    late = np.array([e for t, e in errs if t >= 3.0])
    # Super-twisting chatters by about K_d2 h = 0.08 per sample; on average it sits on d.
    assert np.sqrt(np.mean(late**2)) < 0.05
    assert late.max() < 1.5 * 8.0 * 0.01


def test_observer_estimate_is_clamped():
    obs = FiniteTimeObserver(ObserverConfig(k_d1=6.0, k_d2=8.0), clamp=0.5)
    obs.reset((0.0, 0.0, 0.0))
    x = np.zeros(3)
    for _ in range(400):
        x = x + 0.01 * np.array([5.0, 0.0, 0.0])
        d = obs.update(tuple(x), (0.0, 0.0, 0.0), 0.01)
    assert np.linalg.norm(d) == pytest.approx(0.5)
