"""``followme simulate --plot``: the route with the drivers' paths and the lead's, one panel per candidate.

matplotlib is an optional extra (``pip install 'followme[plot]'``), imported only when drawing
(``scoring.plotting.new_figure`` says which extra is missing otherwise).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from followme_core.simulation.rollout import Rollouts

#: Most candidate panels per row.
PANELS_PER_ROW = 3


def check_plotting() -> None:
    """MissingDependencyError (one line, naming the extra) unless matplotlib can be imported: checked before a
    rollout, so that a missing extra does not cost the simulation first."""
    from followme_core.scoring.plotting import new_figure

    new_figure((1.0, 1.0))


def plot_rollouts(rollouts: Rollouts, route: np.ndarray, out: Path) -> Any:
    """Draw each candidate's lead path (as driven), the recorded route (the lead's recorded path) and every
    simulated driver's path (map frame, feet) to ``out``; ``route [F, 2]`` is the lead's recorded path. The warm
    start is the real driver's."""
    from followme_core.scoring.plotting import new_figure, save

    count = rollouts.candidates
    columns = min(count, PANELS_PER_ROW)
    rows = -(-count // columns)
    fig = new_figure((5.0 * columns, 5.0 * rows))
    for c in range(count):
        ax = fig.add_subplot(rows, columns, c + 1)
        ax.plot(route[:, 0], route[:, 1], color="0.8", linewidth=6, label="route (recorded lead)", zorder=1)
        for d in range(rollouts.drivers):
            ax.plot(
                rollouts.ego[c, d, :, 0], rollouts.ego[c, d, :, 1], linewidth=0.7, alpha=0.6, zorder=2, label="drivers" if d == 0 else None
            )
        ax.plot(rollouts.lead[c, :, 0], rollouts.lead[c, :, 1], color="black", linewidth=1.2, linestyle="--", label="lead", zorder=3)
        start = rollouts.ego[c, 0, 0]
        ax.plot(*start, marker="o", color="tab:green", zorder=4, label="start")
        ax.set_title(f"{rollouts.labels[c]} ({rollouts.drivers} drivers)", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (ft)")
        ax.set_ylabel("y (ft)")
        if c == 0:
            ax.legend(fontsize=7, loc="best")
    fig.suptitle(
        f"followme simulate: {rollouts.recording}, replanning every {rollouts.replan_frames / rollouts.frame_rate:g} s", fontsize=10
    )
    save(fig, Path(out))
    return fig
