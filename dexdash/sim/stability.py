"""Whether a MuJoCo step left the physics unstable.

MuJoCo checks the positions, velocities and accelerations of every substep: a NaN, Inf or
huge value makes it warn and reset the data to the model's defaults, and the next substeps
run from there as if nothing had happened. An env step must end the episode instead.
"""

from __future__ import annotations

import mujoco
import numpy as np

__all__ = ["UNSTABLE_WARNINGS", "instability"]

UNSTABLE_WARNINGS = {
    int(mujoco.mjtWarning.mjWARN_BADQPOS): "positions (qpos)",
    int(mujoco.mjtWarning.mjWARN_BADQVEL): "velocities (qvel)",
    int(mujoco.mjtWarning.mjWARN_BADQACC): "accelerations (qacc)",
}


def instability(warnings: np.ndarray, qpos: np.ndarray) -> str | None:
    """Why the physics is unstable, or None: `warnings` is `data.warning.number` (each
    warning's count since the last reset), `qpos` the data's positions."""
    bad = [what for w, what in UNSTABLE_WARNINGS.items() if warnings[w]]
    if bad:
        return (
            f"MuJoCo found a NaN, Inf or huge value in the {' and '.join(bad)} and reset "
            "the simulation"
        )
    if not np.isfinite(qpos).all():
        return "the positions are not finite"
    return None
