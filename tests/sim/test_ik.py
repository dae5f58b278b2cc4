"""The arms' IK: one arm's and stacked arms' targets are those of the plain damped
least-squares expressions, bit for bit; `clip` is `np.clip` bit for bit."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from dexdash.contract import PANDA_HOME_QPOS, SIDES
from dexdash.sim.bimanual_env import BimanualEnv
from dexdash.sim.ik import DifferentialIK, StackedIK, as_slice, clip


def reference_solve(
    ik: DifferentialIK, data: mujoco.MjData, target_pos: np.ndarray, target_quat: np.ndarray
) -> np.ndarray:
    """The IK step as plain numpy expressions (what `DifferentialIK.solve` computes)."""
    err = np.zeros(6)
    err[:3] = target_pos - data.site_xpos[ik.site_id]
    site_quat, conj, err_quat = np.zeros(4), np.zeros(4), np.zeros(4)
    mujoco.mju_mat2Quat(site_quat, data.site_xmat[ik.site_id])
    mujoco.mju_negQuat(conj, site_quat)
    mujoco.mju_mulQuat(err_quat, target_quat, conj)
    if err_quat[0] < 0:
        err_quat = -err_quat
    mujoco.mju_quat2Vel(err[3:], err_quat, 1.0)
    pos_norm = np.sqrt(err[0] ** 2 + err[1] ** 2 + err[2] ** 2)
    if pos_norm > ik.max_pos_error_m:
        err[:3] *= ik.max_pos_error_m / pos_norm
    rot_norm = np.sqrt(err[3] ** 2 + err[4] ** 2 + err[5] ** 2)
    if rot_norm > ik.max_rot_error_rad:
        err[3:] *= ik.max_rot_error_rad / rot_norm
    jac_full = np.zeros((6, ik.model.nv))
    mujoco.mj_jacSite(ik.model, data, jac_full[:3], jac_full[3:], ik.site_id)
    jac = jac_full[:, ik.dof_adr]
    q = data.qpos[ik.qpos_adr]
    jac_pinv = np.linalg.solve(jac @ jac.T + ik.damping_sq * np.eye(6), jac).T
    dq = jac_pinv @ err
    dq += (np.eye(len(q)) - jac_pinv @ jac) @ (ik.null_gain * (ik.home_qpos - q))
    return np.clip(q + dq, ik.q_lo, ik.q_hi)


@pytest.fixture(scope="module")
def env():
    return BimanualEnv("lift_box", seed=0)


def _random_poses(env: BimanualEnv, rng: np.random.Generator):
    """Random arm joints (some past their limits) and targets near and far from the palms."""
    m, d = env.model, env.data
    for side in SIDES:
        ik = env._ik[side]
        d.qpos[ik.qpos_adr] = rng.uniform(ik.q_lo - 0.2, ik.q_hi + 0.2)
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    targets = []
    for side in SIDES:
        pos, quat = env._ik[side].site_pose(d)
        reach = rng.choice([0.001, 0.05, 0.5])
        pos = pos + rng.normal(scale=reach, size=3)
        quat = quat + rng.normal(scale=reach, size=4)
        targets.append((pos, quat / np.linalg.norm(quat)))
    return targets


def test_stacked_and_lone_arms_solve_as_the_plain_expressions(env):
    rng = np.random.default_rng(0)
    arms = [env._ik[side] for side in SIDES]
    stacked = StackedIK(arms, [env.data] * 2)
    for _ in range(200):
        targets = _random_poses(env, rng)
        want = [
            reference_solve(ik, env.data, p, q) for ik, (p, q) in zip(arms, targets, strict=True)
        ]
        got = stacked.solve([p for p, _ in targets], [q for _, q in targets])
        for k, ik in enumerate(arms):
            lone = ik.solve(env.data, *targets[k])
            assert want[k].tobytes() == got[k].tobytes() == lone.tobytes()


def test_lone_solves_return_their_own_arrays(env):
    ik = env._ik["right"]
    pos, quat = ik.site_pose(env.data)
    first = ik.solve(env.data, pos + 0.01, quat)
    kept = first.copy()
    ik.solve(env.data, pos - 0.05, quat)
    assert first.tobytes() == kept.tobytes()


def test_stacked_arms_need_one_data_each_and_the_same_joints(env):
    model = env.model
    short = DifferentialIK(
        model, site="right_palm", joints=["right_joint1"], home_qpos=PANDA_HOME_QPOS[:1]
    )
    with pytest.raises(ValueError, match="same number of joints"):
        StackedIK([env._ik["left"], short], [env.data] * 2)
    with pytest.raises(ValueError, match="one data per arm"):
        StackedIK([env._ik["left"]], [env.data] * 2)


def test_clip_is_np_clip_bit_for_bit():
    rng = np.random.default_rng(1)
    special = np.array([0.0, -0.0, np.nan, np.inf, -np.inf, 1.0, -1.0])
    x = np.concatenate([special, rng.normal(size=200)])
    lo = np.concatenate([np.array([-0.0, 0.0, -1.0, -1.0, -1.0, 1.0, -1.0]), -rng.random(200)])
    hi = np.concatenate([np.array([0.0, -0.0, 1.0, 1.0, 1.0, 1.0, -1.0]), rng.random(200)])
    for n in (1, 4, 7, 32, len(x)):  # numpy's short and vectorised loops
        for xs, los, his in ((x, lo, hi), (lo, x, hi), (hi, lo, x)):
            want = np.clip(xs[:n], los[:n], his[:n])
            assert clip(xs[:n], los[:n], his[:n]).tobytes() == want.tobytes()
            out = np.empty(n)
            assert clip(xs[:n], los[:n], his[:n], out=out) is out
            assert out.tobytes() == want.tobytes()


def test_as_slice_makes_a_slice_of_a_run_only():
    assert as_slice(np.array([3, 4, 5])) == slice(3, 6)
    kept = np.array([8, 7, 9])
    assert as_slice(kept) is kept


def test_arms_of_several_envs_stack_as_each_env_alone():
    envs = [BimanualEnv("lift_box", seed=seed) for seed in (1, 2, 3)]
    rng = np.random.default_rng(2)
    targets = [_random_poses(env, rng) for env in envs]
    alone = [
        StackedIK([env._ik[side] for side in SIDES], [env.data] * 2)
        .solve([p for p, _ in t], [q for _, q in t])
        .copy()
        for env, t in zip(envs, targets, strict=True)
    ]
    stacked = StackedIK(
        [env._ik[side] for env in envs for side in SIDES],
        [env.data for env in envs for _ in SIDES],
    )
    got = stacked.solve([p for t in targets for p, _ in t], [q for t in targets for _, q in t])
    assert got.tobytes() == np.concatenate(alone).tobytes()
