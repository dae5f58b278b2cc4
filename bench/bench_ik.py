"""Differential IK choices for the env's arm control: dexdash's damped least squares vs mink.

Both run inside the real env's control loop, side by side in one run: each control step the
solver maps the commanded palm pose to joint targets (one linearised step from the measured
state, the same closed loop for both), and the joint servos track them for 25 physics
steps. Measured per solver, over a set of reachable palm targets from the home pose:
- microseconds per solve (both arms), median over repeats;
- control steps until the palm is within 1 cm and 5 degrees of the target;
- the final position and orientation error after 30 steps.

Run: python bench/bench_ik.py [--repeats 5] [--targets 12]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import mujoco
import numpy as np

from dexdash.contract import LEFT_POS_SLICE, LEFT_QUAT_SLICE, RIGHT_POS_SLICE, RIGHT_QUAT_SLICE
from dexdash.env import make_env
from dexdash.sim.bimanual_env import BimanualEnv

SLICES = {"right": (RIGHT_POS_SLICE, RIGHT_QUAT_SLICE), "left": (LEFT_POS_SLICE, LEFT_QUAT_SLICE)}


class MinkArm:
    """One arm solved with mink: a frame task on the palm site, a posture task towards home,
    configuration limits; only the arm's joints move (the rest are frozen)."""

    def __init__(self, env: BimanualEnv, side: str) -> None:
        import mink

        self.mink = mink
        self.model = env.model
        self.config = mink.Configuration(env.model)
        self.ik = env._ik[side]
        self.task = mink.FrameTask(
            f"{side}_palm", "site", position_cost=1.0, orientation_cost=1.0, lm_damping=1e-3
        )
        self.posture = mink.PostureTask(env.model, cost=1e-2)
        q0 = env.data.qpos.copy()
        self.posture.set_target(q0)
        others = [
            j
            for j in range(env.model.njnt)
            if env.model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
            and int(env.model.jnt_dofadr[j]) not in set(self.ik.dof_adr.tolist())
        ]
        self.freeze = mink.DofFreezingTask(
            env.model, dof_indices=[int(env.model.jnt_dofadr[j]) for j in others]
        )
        self.limits = [mink.ConfigurationLimit(env.model)]

    def solve(self, data: mujoco.MjData, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
        mink = self.mink
        self.config.update(data.qpos)
        self.task.set_target(mink.SE3.from_rotation_and_translation(mink.SO3(quat), pos))
        dt = 0.05
        vel = mink.solve_ik(
            self.config,
            [self.task, self.posture],
            dt,
            solver="daqp",
            damping=1e-3,
            limits=self.limits,
            constraints=[self.freeze],
        )
        q = data.qpos[self.ik.qpos_adr] + vel[self.ik.dof_adr] * dt
        return np.clip(q, self.ik.q_lo, self.ik.q_hi)


def targets(env: BimanualEnv, n: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Reachable bimanual targets: home palm poses moved up to 15 cm and rotated up to 30 deg."""
    home = env.hold_action()
    out = []
    for _ in range(n):
        action = home.copy()
        for pos_sl, quat_sl in SLICES.values():
            action[pos_sl] += rng.uniform(-0.15, 0.15, 3) * np.array([1, 1, 0.8])
            axis = rng.normal(size=3)
            rot = np.zeros(4)
            mujoco.mju_axisAngle2Quat(
                rot, axis / np.linalg.norm(axis), np.radians(rng.uniform(0, 30))
            )
            q = np.zeros(4)
            mujoco.mju_mulQuat(q, rot, action[quat_sl])
            action[quat_sl] = q
        out.append(action)
    return out


def run(env: BimanualEnv, solvers: dict, action: np.ndarray, steps: int = 30):
    """Track `action` with `solvers` (per side); returns (solve seconds list, steps-to-reach,
    final errors)."""
    env.seed(0)
    env.reset()
    m, d = env.model, env.data
    solve_s: list[float] = []
    reached_at = None
    for t in range(steps):
        t0 = time.perf_counter()
        for side, (pos_sl, quat_sl) in SLICES.items():
            quat = action[quat_sl] / np.linalg.norm(action[quat_sl])
            d.ctrl[env._arm_act[side]] = solvers[side].solve(d, action[pos_sl], quat)
        solve_s.append(time.perf_counter() - t0)
        d.ctrl[env._hand_act["right"]] = 0
        d.ctrl[env._hand_act["left"]] = 0
        mujoco.mj_step(m, d, nstep=25)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        pos_err, rot_err = errors(env, action)
        if reached_at is None and pos_err < 0.01 and rot_err < 5.0:
            reached_at = t + 1
    return solve_s, reached_at, errors(env, action)


def errors(env: BimanualEnv, action: np.ndarray) -> tuple[float, float]:
    held = env.hold_action()
    pos_err = max(np.linalg.norm(held[p] - action[p]) for p, _ in SLICES.values())
    rot_err = max(
        np.degrees(
            2 * np.arccos(min(1.0, abs(float(held[q] @ action[q]) / np.linalg.norm(action[q]))))
        )
        for _, q in SLICES.values()
    )
    return float(pos_err), float(rot_err)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--targets", type=int, default=12)
    args = parser.parse_args()
    env = make_env("lift_box", seed=0)
    rng = np.random.default_rng(0)
    goals = targets(env, args.targets, rng)
    dls = {side: env._ik[side] for side in SLICES}
    mink_solvers = {side: MinkArm(env, side) for side in SLICES}
    print(
        f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}"
    )
    print(f"command: python bench/bench_ik.py --repeats {args.repeats} --targets {args.targets}")
    results: dict[str, dict[str, list]] = {
        name: {"us": [], "reach": [], "pos": [], "rot": []} for name in ("dls", "mink")
    }
    for _ in range(args.repeats):
        for goal in goals:
            # Interleaved, so both solvers see the same machine load.
            for name, solvers in (("dls", dls), ("mink", mink_solvers)):
                solve_s, reached, (pos_err, rot_err) = run(env, solvers, goal)
                results[name]["us"].append(statistics.median(solve_s) * 1e6)
                results[name]["reach"].append(reached if reached is not None else np.inf)
                results[name]["pos"].append(pos_err)
                results[name]["rot"].append(rot_err)
    print(
        f"{'solver':8} {'us/solve (2 arms)':>18} {'steps to 1cm/5deg':>18} {'reached':>8} "
        f"{'final cm':>9} {'final deg':>9}"
    )
    for name, r in results.items():
        reach = np.array(r["reach"])
        ok = np.isfinite(reach)
        print(
            f"{name:8} {statistics.median(r['us']):18.1f} "
            f"{(np.median(reach[ok]) if ok.any() else float('nan')):18.1f} "
            f"{ok.mean() * 100:7.0f}% {np.median(r['pos']) * 100:9.2f} {np.median(r['rot']):9.2f}"
        )


if __name__ == "__main__":
    main()
