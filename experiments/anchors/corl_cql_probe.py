"""Anchor: CORL's CQL trainer (`ContinuousCQL` of algorithms/offline/cql.py, PyTorch) on a qtbench
dataset, logging what qtbench's `train --method cql` logs, so the two trainers' dynamics can be
compared on the same data.

The transitions are those `train` trains on: the dataset's states normalised by their mean and
standard deviation, `done` the true terminals (and, for delayed-reward data, every episode end,
which carries the return). The networks are CORL's with their width set by --hidden (qtbench's
small preset: 64; CORL: 256), built by CORL's own classes. Every --every steps it prints one
JSON line with
- CORL's log fields averaged over the last 100 steps: average_qf1, cql_q1_current_actions,
  cql_q1_next_actions, cql_q1_rand, cql_qf1_diff, alpha_prime, alpha, policy_loss, qf1_loss
  (as qtbench names them in `train`'s log.jsonl "train" lines);
- the critic probe on fixed dataset states (as `train`'s "critic" lines): min(Q1, Q2) at the
  data's actions, at the policy's deterministic action and at the zero action, the behaviour's
  discounted Monte-Carlo return to the end of its trajectory (split at goal switches on maze2d,
  as qtbench splits them), Q − MC on trajectories that end in a terminal state, the Q–MC
  correlation and the RMS gap between the policy's actions and the data's.
There is no environment here, so nothing is evaluated.

    python corl_cql_probe.py --corl CORL_CLONE --data data/quick/maze2d-umaze-v1 \
        --steps 30000 --every 5000 --hidden 64 --batch 64 --lagrange --action-gap 5 --seed 100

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
parser.add_argument("--policy-lr", type=float, default=3e-5)
parser.add_argument("--qf-lr", type=float, default=3e-4)
parser.add_argument("--cql-alpha", type=float, default=10.0)
parser.add_argument("--lagrange", action="store_true", help="CORL's maze2d configs use it")
parser.add_argument("--action-gap", type=float, default=-1.0)
parser.add_argument("--probe-states", type=int, default=2560)
parser.add_argument("--seed", type=int, default=0)
parser.add_argument("--threads", type=int, default=1)
args = parser.parse_args()

import numpy as np  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(args.threads)
from corl_module import import_corl_cql, load_transitions, resized_linear  # noqa: E402

cql = import_corl_cql(args.corl)

cql.set_seed(args.seed)
d = load_transitions(args.data)
state_dim, action_dim = d.state_dim, d.action_dim

# CORL's classes at the chosen width: its 256-wide layers become --hidden wide.
with resized_linear(args.hidden):
    q1 = cql.FullyConnectedQFunction(state_dim, action_dim, True, 3)
    q2 = cql.FullyConnectedQFunction(state_dim, action_dim, True, 3)
    actor = cql.TanhGaussianPolicy(state_dim, action_dim, 1.0, orthogonal_init=True)
learner = cql.ContinuousCQL(
    critic_1=q1, critic_1_optimizer=torch.optim.Adam(q1.parameters(), args.qf_lr),
    critic_2=q2, critic_2_optimizer=torch.optim.Adam(q2.parameters(), args.qf_lr),
    actor=actor, actor_optimizer=torch.optim.Adam(actor.parameters(), args.policy_lr),
    target_entropy=-float(action_dim), discount=0.99, alpha_multiplier=1.0,
    use_automatic_entropy_tuning=True, backup_entropy=False, policy_lr=args.policy_lr,
    qf_lr=args.qf_lr, soft_target_update_rate=5e-3, bc_steps=0, target_update_period=1,
    cql_n_actions=10, cql_importance_sample=True, cql_lagrange=args.lagrange,
    cql_target_action_gap=args.action_gap, cql_temp=1.0, cql_alpha=args.cql_alpha,
    cql_max_target_backup=False, cql_clip_diff_min=-np.inf, cql_clip_diff_max=np.inf,
    device="cpu")


def tensor(x):
    return torch.tensor(np.asarray(x), dtype=torch.float32)


states, next_states = tensor(d.states), tensor(d.next_states)
actions, rewards, done = tensor(d.actions), tensor(d.rewards[:, None]), tensor(d.dones[:, None])
probe = np.random.default_rng(0x5EED_C817).choice(len(d.rewards), size=args.probe_states, replace=False)
fields = ["average_qf1", "cql_q1_current_actions", "cql_q1_next_actions", "cql_q1_rand",
          "cql_qf1_diff", "alpha_prime", "alpha", "policy_loss", "qf1_loss"]
history = {k: [] for k in fields}
start = time.time()
for step in range(1, args.steps + 1):
    idx = np.random.randint(0, len(d.rewards), size=args.batch)
    logged = learner.train([states[idx], actions[idx], rewards[idx], next_states[idx], done[idx]])
    for k in fields:
        history[k].append(float(logged.get(k, 0.0)))
    if step % args.every:
        continue
    line = {"anchor": "corl-cql-probe", "step": step, "seed": args.seed}
    line.update({k: float(np.mean(v[-100:])) for k, v in history.items()})
    with torch.no_grad():
        s, a = states[probe], actions[probe]
        policy_actions, _ = actor(s, deterministic=True)

        def min_q(x):
            return torch.minimum(q1(s, x), q2(s, x)).numpy().astype(np.float64)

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
