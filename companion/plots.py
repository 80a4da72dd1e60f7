"""PNG figures in the spirit of the paper's Figures 3-12: 3-D path, position error, velocity error,
disturbance estimates against truth, control inputs. Used by ``companion sim --plot`` (from a
SimResult) and ``companion plot`` (from a flight log), through one ``Series`` container.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class Series:
    """Time series to draw; optional arrays may be None (e.g. no disturbance truth in flight)."""

    title: str
    t: np.ndarray
    p_L: np.ndarray
    p_d: np.ndarray
    v_L: np.ndarray | None = None
    v_d: np.ndarray | None = None
    p_Q: np.ndarray | None = None
    F: np.ndarray | None = None
    thrust: np.ndarray | None = None
    dist_F_hat: np.ndarray | None = None
    dist_F_true: np.ndarray | None = None
    dist_M_hat: np.ndarray | None = None
    dist_M_true: np.ndarray | None = None
    events: list[tuple[float, str]] = field(default_factory=list)


def series_from_sim(res) -> Series:  # noqa: ANN001 - SimResult, imported lazily
    r = res.record
    return Series(
        title=f"{res.scenario} / {res.controller}",
        t=r.t,
        p_L=r.p_L,
        p_d=r.p_d,
        v_L=r.v_L,
        v_d=r.v_d,
        p_Q=r.p_Q,
        F=r.F,
        thrust=r.thrust,
        dist_F_hat=r.dist_F_hat,
        dist_F_true=r.dist_F_true,
        dist_M_hat=r.dist_M_hat,
        dist_M_true=r.dist_M_true,
    )


def _mark_events(ax, s: Series) -> None:  # noqa: ANN001
    """Vertical markers; events closer than 2 % of the run share one label (readable text)."""
    span = float(s.t[-1] - s.t[0]) if len(s.t) > 1 else 1.0
    groups: list[tuple[float, list[str]]] = []
    for t, label in sorted(s.events):
        ax.axvline(t, color="tab:red", lw=0.8, ls=":")
        if groups and t - groups[-1][0] < 0.02 * span:
            groups[-1][1].append(label)
        else:
            groups.append((t, [label]))
    for t, labels in groups:
        text = labels[-1] if len(labels) == 1 else f"{labels[-1]} (+{len(labels) - 1})"
        ax.annotate(
            text,
            (t, 1.0),
            xycoords=("data", "axes fraction"),
            fontsize=6,
            rotation=90,
            va="top",
            ha="right",
            color="tab:red",
        )


def plot_series(s: Series, out_dir: str | Path, prefix: str = "") -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    axes = "xyz"

    def save(fig, name: str) -> None:  # noqa: ANN001
        p = out / f"{prefix}{name}.png"
        fig.tight_layout()
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)

    # 3-D path (altitude up: plot -z).
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    ax.plot(s.p_d[:, 0], s.p_d[:, 1], -s.p_d[:, 2], "k--", lw=1, label="reference")
    ax.plot(s.p_L[:, 0], s.p_L[:, 1], -s.p_L[:, 2], lw=1.2, label="load")
    if s.p_Q is not None:
        ax.plot(s.p_Q[:, 0], s.p_Q[:, 1], -s.p_Q[:, 2], lw=0.8, alpha=0.7, label="quadrotor")
    ax.set_xlabel("N (m)")
    ax.set_ylabel("E (m)")
    ax.set_zlabel("up (m)")
    ax.set_title(f"3-D path: {s.title}")
    ax.legend(fontsize=7)
    save(fig, "path3d")

    fig, axs = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    e = s.p_L - s.p_d
    for i in range(3):
        axs[0].plot(s.t, s.p_L[:, i], label=f"p_L{axes[i]}")
        axs[0].plot(s.t, s.p_d[:, i], "k--", lw=0.7)
        axs[1].plot(s.t, e[:, i], label=f"e_{axes[i]}")
    axs[1].plot(s.t, np.linalg.norm(e, axis=1), "k", lw=1, label="|e_p|")
    axs[0].set_ylabel("position (m)")
    axs[1].set_ylabel("error (m)")
    axs[1].set_xlabel("t (s)")
    for a in axs:
        a.grid(alpha=0.3)
        a.legend(fontsize=7, ncol=4)
        _mark_events(a, s)
    axs[0].set_title(f"load position: {s.title}")
    save(fig, "position_error")

    if s.v_L is not None and s.v_d is not None:
        fig, ax = plt.subplots(figsize=(7, 3.5))
        ev = s.v_L - s.v_d
        for i in range(3):
            ax.plot(s.t, ev[:, i], label=f"v_L{axes[i]} - v_d{axes[i]}")
        ax.set_ylabel("velocity error (m/s)")
        ax.set_xlabel("t (s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3)
        ax.set_title(f"load velocity error: {s.title}")
        save(fig, "velocity_error")

    if s.dist_F_hat is not None:
        fig, axs = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
        for i in range(3):
            (ln,) = axs[0].plot(s.t, s.dist_F_hat[:, i], label=f"est {axes[i]}")
            if s.dist_F_true is not None:
                axs[0].plot(s.t, s.dist_F_true[:, i], "--", color=ln.get_color(), lw=0.8)
            if s.dist_M_hat is not None:
                (ln,) = axs[1].plot(s.t, s.dist_M_hat[:, i], label=f"est {axes[i]}")
                if s.dist_M_true is not None:
                    axs[1].plot(s.t, s.dist_M_true[:, i], "--", color=ln.get_color(), lw=0.8)
        axs[0].set_ylabel("dist_F (N)")
        axs[1].set_ylabel("dist_M (rad/s^2)")
        axs[1].set_xlabel("t (s)")
        axs[0].set_title(f"disturbance estimates (solid) vs truth (dashed): {s.title}")
        for a in axs:
            a.grid(alpha=0.3)
            a.legend(fontsize=7, ncol=3)
        save(fig, "disturbances")

    if s.F is not None:
        fig, ax = plt.subplots(figsize=(7, 3.5))
        for i in range(3):
            ax.plot(s.t, s.F[:, i], label=f"F_{axes[i]}")
        if s.thrust is not None:
            ax.plot(s.t, s.thrust, "k", lw=1, label="thrust |T|")
        ax.set_ylabel("N")
        ax.set_xlabel("t (s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=4)
        _mark_events(ax, s)
        ax.set_title(f"control inputs: {s.title}")
        save(fig, "control")
    return paths


def plot_sim(res, out_dir: str | Path) -> list[Path]:  # noqa: ANN001
    return plot_series(series_from_sim(res), out_dir, prefix=f"{res.scenario}_{res.controller}_")
