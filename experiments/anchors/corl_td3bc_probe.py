"""Anchor: CORL's TD3+BC trainer (`TD3_BC` of algorithms/offline/td3_bc.py, PyTorch) on a
qtbench dataset, logging what qtbench's `train --method td3bc` logs, so the two trainers'
dynamics can be compared on the same data.

The transitions are those `train` trains on: the dataset's states normalised by their mean and
standard deviation (qtbench's ε 1e-6; CORL's own script adds 1e-3), `done` the true terminals
(and, for delayed-reward data, every episode end, which carries the return). The networks are
CORL's `Actor` and `Critic` with their width set by --hidden (qtbench's small preset: 64; CORL:
256). Every --every steps it prints one JSON line with
- CORL's log fields averaged over the last 100 steps that logged them: critic_loss and
  actor_loss (CORL logs the actor's only on its update steps), with qtbench's extra fields
  measured on the same batches: mean_q (Q1 at the data's actions), mean_target_q, q_policy
  (Q1 at π(s)), lambda (α / mean|Q1(s, π(s))|) and bc_mse;
- the critic probe on fixed dataset states (as `train`'s "critic" lines): min(Q1, Q2) at the
  data's actions, at the policy's action and at the zero action, the behaviour's discounted
  Monte-Carlo return to the end of its trajectory (split at goal switches on maze2d, as qtbench
  splits them), Q − MC on trajectories that end in a terminal state, the Q–MC correlation and
  the RMS gap between the policy's actions and the data's.
There is no environment here, so nothing is evaluated.

    python corl_td3bc_probe.py --corl CORL_CLONE --data data/quick/maze2d-umaze-v1 \
        --steps 30000 --every 5000 --hidden 64 --batch 64 --seed 100

CORL's module imports d4rl, gym, pyrallis and wandb at the top, unused by its trainer: they
are stood in for (corl_module.py).
"""
import argparse
import json
import time

parser = argparse.ArgumentParser()
parser.add_argument("--corl", required=True, help="a checkout of tinkoff-ai/CORL")
parser.add_argument("--data", required=True, help="a qtbench dataset directory")
parser.add_argument("--steps", type=int, default=30000)
parser.add_argument("--every", type=int, default=5000)
parser.add_argument("--hidden", type=int, default=64, help="network width (CORL: 256)")
parser.add_argument("--batch", type=int, default=64)
parser.add_argument("--alpha", type=float, default=2.5)
parser.add_argument("--probe-states", type=int, default=2560)
parser.add_argument("--seed", type=int, default=0)
parser.add_argument("--threads", type=int, default=1)
args = parser.parse_args()

import numpy as np  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(args.threads)
from corl_module import import_corl, load_transitions, resized_linear  # noqa: E402

td3_bc = import_corl(args.corl, "td3_bc")

td3_bc.set_seed(args.seed)
d = load_transitions(args.data)
state_dim, action_dim = d.state_dim, d.action_dim

# CORL's classes at the chosen width: its 256-wide layers become --hidden wide.
with resized_linear(args.hidden):
    actor = td3_bc.Actor(state_dim, action_dim, 1.0)
    q1 = td3_bc.Critic(state_dim, action_dim)
    q2 = td3_bc.Critic(state_dim, action_dim)
learner = td3_bc.TD3_BC(
    max_action=1.0, actor=actor, actor_optimizer=torch.optim.Adam(actor.parameters(), lr=3e-4),
    critic_1=q1, critic_1_optimizer=torch.optim.Adam(q1.parameters(), lr=3e-4),
    critic_2=q2, critic_2_optimizer=torch.optim.Adam(q2.parameters(), lr=3e-4),
    discount=0.99, tau=5e-3, policy_noise=0.2, noise_clip=0.5, policy_freq=2, alpha=args.alpha,
    device="cpu")


def tensor(x):
    return torch.tensor(np.asarray(x), dtype=torch.float32)


states, next_states = tensor(d.states), tensor(d.next_states)
actions, rewards, done = tensor(d.actions), tensor(d.rewards[:, None]), tensor(d.dones[:, None])
probe = np.random.default_rng(0x5EED_C817).choice(len(d.rewards), size=args.probe_states, replace=False)
history = {k: [] for k in ["critic_loss", "actor_loss", "mean_q", "mean_target_q", "q_policy",
                           "lambda", "bc_mse"]}
start = time.time()
for step in range(1, args.steps + 1):
    idx = np.random.randint(0, len(d.rewards), size=args.batch)
    batch = [states[idx], actions[idx], rewards[idx], next_states[idx], done[idx]]
    # qtbench's extra fields, from the networks as CORL's step finds them (the actor's after
    # the critic's update, as its actor loss sees them).
    with torch.no_grad():
        history["mean_q"].append(q1(batch[0], batch[1]).mean().item())
        next_pi = learner.actor_target(batch[3])
        target = torch.minimum(learner.critic_1_target(batch[3], next_pi),
                               learner.critic_2_target(batch[3], next_pi))
        history["mean_target_q"].append(target.mean().item())
    logged = learner.train(batch)
    history["critic_loss"].append(logged["critic_loss"])
    if "actor_loss" in logged:
        history["actor_loss"].append(logged["actor_loss"])
        with torch.no_grad():
            pi = actor(batch[0])
            q = q1(batch[0], pi)
            history["q_policy"].append(q.mean().item())
            history["lambda"].append(args.alpha / q.abs().mean().item())
            history["bc_mse"].append(((pi - batch[1]) ** 2).mean().item())
    if step % args.every:
        continue
    line = {"anchor": "corl-td3bc-probe", "step": step, "seed": args.seed}
    line.update({k: float(np.mean(v[-100:])) for k, v in history.items() if v})
    with torch.no_grad():
        s, a = states[probe], actions[probe]
        policy_actions = actor(s)

        def min_q(x):
            # CORL's TD3+BC critics return [N, 1].
            return torch.minimum(q1(s, x), q2(s, x)).numpy().astype(np.float64).ravel()

        q_data, returns = min_q(a), d.mc[probe]
        exact = d.ends_terminal[probe]
        line["probe"] = {
            "q_data": q_data.mean(),
            "q_policy": min_q(policy_actions).mean(),
            "q_zero": min_q(torch.zeros_like(a)).mean(),
            "mc_return": returns.mean(),
            "overestimate_terminal": (q_data - returns)[exact].mean() if exact.any() else None,
            "q_mc_correlation": float(np.corrcoef(q_data, returns)[0, 1]),
            "action_rms_gap": ((policy_actions - a) ** 2).mean().sqrt().item(),
        }
    line["seconds"] = time.time() - start
    print(json.dumps(line), flush=True)
