"""The simulator's own numbers; the action and observation contract is `dexdash.contract`."""

from __future__ import annotations

from dexdash.contract import CONTROL_DT_S

PHYSICS_DT_S = 0.002
SUBSTEPS = round(CONTROL_DT_S / PHYSICS_DT_S)  # 25
