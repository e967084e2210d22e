"""Anchor: environment steps per second of Gymnasium's MuJoCo bodies, and of D4RL's maze2d
point-mass model in raw MuJoCo, with uniform random actions and resets at episode ends.

    python env_loop.py --env Hopper-v5|HalfCheetah-v5|Walker2d-v5|point-umaze [--steps 20000]
    python env_loop.py --env Hopper-v5|HalfCheetah-v5|Walker2d-v5 --rollout [--steps 20000]

`point-umaze` is D4RL's umaze point model (timestep 0.01, Euler, damping 1, gear 100) stepped
from Python one `mj_step` at a time, as D4RL's `MazeEnv.step` does (velocity clipped to 5).
`--rollout` steps the Gymnasium body's own MuJoCo model in C (`mujoco.rollout`, one thread, no
Python per step): episodes of 1000 env steps (Gymnasium's time limit) of uniform random
actions, each held for the env's `frame_skip` physics steps, from the env's reset state. It
keeps stepping after a fall, where Gymnasium would reset: the physics alone, no rewards,
observations or termination checks.
Prints one JSON line: {"anchor": ..., "steps_per_s": ...}.
"""
import argparse
import json
import time

import numpy as np

parser = argparse.ArgumentParser()
parser.add_argument("--env", required=True)
parser.add_argument("--steps", type=int, default=20000)
parser.add_argument("--rollout", action="store_true")
args = parser.parse_args()
rng = np.random.default_rng(0)

if args.env == "point-umaze":
    import mujoco

    layout = ["#####", "#GOO#", "###O#", "#OOO#", "#####"]
    walls = "".join(
        f'<geom type="box" pos="{i + 1.0} {j + 1.0} 0" size="0.5 0.5 0.2" conaffinity="1"/>'
        for i, row in enumerate(layout) for j, cell in enumerate(row) if cell == "#")
    model = mujoco.MjModel.from_xml_string(f"""<mujoco>
<compiler inertiafromgeom="true" coordinate="local"/>
<option timestep="0.01" gravity="0 0 0" iterations="20" integrator="Euler"/>
<default><joint damping="1" limited="false"/>
<geom friction=".5 .1 .1" density="1000" margin="0.002" condim="1" contype="2" conaffinity="1"/>
</default>
<worldbody><body name="particle" pos="1.2 1.2 0"><geom type="sphere" size="0.1" contype="1"/>
<joint name="x" type="slide" axis="1 0 0"/><joint name="y" type="slide" axis="0 1 0"/></body>
{walls}</worldbody>
<actuator><motor joint="x" ctrlrange="-1 1" ctrllimited="true" gear="100"/>
<motor joint="y" ctrlrange="-1 1" ctrllimited="true" gear="100"/></actuator></mujoco>""")
    data = mujoco.MjData(model)
    data.qpos[:] = [3.0, 1.0]
    start = time.perf_counter()
    for t in range(args.steps):
        data.ctrl[:] = rng.uniform(-1.0, 1.0, 2)
        data.qvel[:] = np.clip(data.qvel, -5.0, 5.0)
        mujoco.mj_step(model, data)
        if t % 300 == 299:
            mujoco.mj_resetData(model, data)
            data.qpos[:] = [3.0, 1.0]
    rate = args.steps / (time.perf_counter() - start)
    version = "mujoco " + mujoco.__version__
elif args.rollout:
    import gymnasium
    import mujoco
    from mujoco import rollout

    env = gymnasium.make(args.env)
    env.reset(seed=0)
    body = env.unwrapped
    model, frame_skip = body.model, body.frame_skip
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    initial = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, body.data, initial, spec)
    episode = 1000
    episodes = max(1, args.steps // episode)
    low, high = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
    actions = rng.uniform(low, high, (episodes, episode, model.nu))
    control = np.repeat(actions, frame_skip, axis=1)
    data = mujoco.MjData(model)
    start = time.perf_counter()
    rollout.rollout(model, data, np.tile(initial, (episodes, 1)), control)
    rate = episodes * episode / (time.perf_counter() - start)
    version = f"mujoco {mujoco.__version__} rollout, frame_skip {frame_skip}"
else:
    import gymnasium

    env = gymnasium.make(args.env)
    env.reset(seed=0)
    env.action_space.seed(0)
    start = time.perf_counter()
    for _ in range(args.steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    rate = args.steps / (time.perf_counter() - start)
    version = "gymnasium " + gymnasium.__version__
anchor = args.env + (" rollout" if args.rollout else "")
print(json.dumps({"anchor": anchor, "version": version, "steps_per_s": rate}))
