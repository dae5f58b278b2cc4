"""LEAP hand joint conventions: the MuJoCo angle, DexCap's dataset value and the hardware value.

- `q_sim`: the MuJoCo joint angle, 0 = the flat open hand.
- `q_hw`: the LEAP_Hand_API position, pi = the flat hand, so `q_hw = q_sim + pi`.
- DexCap's dataset value `a = (q_hw - pi) / 2 = q_sim / 2`.

All three are in LEAP hardware index order (joint k of a hand is named "k").
"""

from __future__ import annotations

import numpy as np

from dexdash.contract import DEXCAP_HAND_SCALE, HAND_CONVENTIONS
from dexdash.errors import UnknownNameError


def check_convention(convention: str) -> str:
    if convention not in HAND_CONVENTIONS:
        raise UnknownNameError("hand convention", convention, HAND_CONVENTIONS)
    return convention


def to_sim(values: np.ndarray, convention: str) -> np.ndarray:
    """Hand values in `convention` to MuJoCo joint angles (radians)."""
    if convention == "dexcap":
        return np.asarray(values, dtype=np.float64) / DEXCAP_HAND_SCALE
    return np.asarray(values, dtype=np.float64)


def from_sim(q_sim: np.ndarray, convention: str) -> np.ndarray:
    """MuJoCo joint angles (radians) to hand values in `convention`."""
    if convention == "dexcap":
        return np.asarray(q_sim, dtype=np.float64) * DEXCAP_HAND_SCALE
    return np.asarray(q_sim, dtype=np.float64)


def dexcap_to_hardware(a: np.ndarray) -> np.ndarray:
    """DexCap's dataset value to the LEAP_Hand_API position: `q_hw = 2a + pi`."""
    return np.asarray(a, dtype=np.float64) / DEXCAP_HAND_SCALE + np.pi


def hardware_to_dexcap(q_hw: np.ndarray) -> np.ndarray:
    """The LEAP_Hand_API position to DexCap's dataset value: `a = (q_hw - pi) / 2`."""
    return (np.asarray(q_hw, dtype=np.float64) - np.pi) * DEXCAP_HAND_SCALE


def chain_to_hardware_order(values: np.ndarray) -> np.ndarray:
    """A vector in MJCF kinematic-chain order (MCP-forward before side) to hardware order.

    In the chain, each of index, middle and ring lists its MCP-forward joint before its side
    joint; hardware order is the reverse, so pairs [0, 1], [4, 5], [8, 9] swap. The swap is
    its own inverse.
    """
    out = np.array(values, dtype=np.float64, copy=True)
    for i in (0, 4, 8):
        out[..., [i, i + 1]] = out[..., [i + 1, i]]
    return out
