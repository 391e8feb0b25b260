"""One figure per run, laid out like the paper's Figures 2/5: outputs, inputs, weights, S_N."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mpcbench.simulate import Trajectory  # noqa: E402

WEIGHT_CAP = 1e100


def trajectory_figure(traj: Trajectory, path: Path) -> None:
    """Draw and save; the figure is closed whatever happens (the caller records errors)."""
    has_weights = traj.q is not None
    rows = 3 if has_weights else 2
    fig, axes = plt.subplots(rows, 2, figsize=(10, 2.6 * rows), sharex=True, squeeze=False)
    try:
        _draw(traj, fig, axes, has_weights)
        fig.savefig(path, dpi=80)
    finally:
        plt.close(fig)


def _draw(traj: Trajectory, fig: plt.Figure, axes: object, has_weights: bool) -> None:
    plant = traj.plant
    for i in range(min(plant.nr, 2)):
        ax = axes[0, i]
        ax.plot(traj.t, traj.y[:, i], label=f"y{i + 1}")
        ax.step(traj.t, traj.w[:, i], where="post", ls="--", label="w")
        ax.step(traj.t, traj.ymin[:, i], where="post", color="r", lw=0.8, label="bounds")
        ax.step(traj.t, traj.ymax[:, i], where="post", color="r", lw=0.8)
        ax.set_ylabel(f"{plant.output_names[i]} [{plant.output_units[i]}]")
        ax.legend(loc="best", fontsize=7)
    for i in range(min(plant.nu, 2)):
        ax = axes[1, i]
        ax.step(traj.t, traj.u[:, i], where="post", label=f"u{i + 1}")
        ax.step(traj.t, traj.umin[:, i], where="post", color="r", lw=0.8)
        ax.step(traj.t, traj.umax[:, i], where="post", color="r", lw=0.8)
        ax.set_ylabel(f"{plant.input_names[i]} [{plant.input_units[i]}]")
    if has_weights:
        # matplotlib's log axis overflows on weights near 1e300: drawn capped at WEIGHT_CAP
        # (the CSV and metrics keep the true values), and said so on the axis.
        q, r = np.minimum(traj.q, WEIGHT_CAP), np.minimum(traj.r, WEIGHT_CAP)
        for i in range(min(plant.nr, 2)):
            axes[2, 0].semilogy(traj.t, q[:, i], label=f"q{i + 1}")
        for i in range(min(plant.nu, 2)):
            axes[2, 1].semilogy(traj.t, r[:, i], label=f"r{i + 1}")
        capped = (
            " (capped at 1e100)"
            if (traj.q > WEIGHT_CAP).any() or (traj.r > WEIGHT_CAP).any()
            else ""
        )
        axes[2, 0].set_ylabel(f"q (log){capped}")
        axes[2, 1].set_ylabel(f"r (log){capped}")
        for ax in axes[2]:
            ax.legend(loc="best", fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    status = traj.run_status
    if traj.stop_step is not None:
        status += f" at step {traj.stop_step}"
    fig.suptitle(
        f"{plant.name} / {traj.scenario.name} / {traj.controller_name} ({traj.solver}): {status}"
    )
    fig.tight_layout()
