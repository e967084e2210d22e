"""Anchor: CORL's IQL trainer (`ImplicitQLearning` of algorithms/offline/iql.py, PyTorch) on a
qtbench dataset, logging what qtbench's `train --method iql` logs, so the two trainers' dynamics
can be compared on the same data.

The transitions are those `train` trains on (corl_module.load_transitions); rewards are scaled
as CORL's `normalize_reward` does with --normalize-reward (its hopper configs). The networks are
CORL's `GaussianPolicy` (or `DeterministicPolicy` with --deterministic), `TwinQ` and
`ValueFunction`, --hidden wide (qtbench's small preset: 64; CORL: 256), the actor's cosine
schedule over --steps (as qtbench anneals over its run). Every --every steps it prints one JSON
line with
- CORL's log fields averaged over the last 100 steps: value_loss, q_loss, actor_loss, with
  qtbench's extra fields measured on the same batches: mean_v (V(s)), mean_q (min Q′(s, a) at
  the data's actions), mean_advantage, mean_weight, clipped_weights;
- the critic probe on fixed dataset states (as `train`'s "critic" lines), the policy acting with
  its mean.
There is no environment here, so nothing is evaluated.

    python corl_iql_probe.py --corl CORL_CLONE --data data/quick/maze2d-umaze-v1 \
        --steps 30000 --every 10000 --hidden 64 --batch 64 --seed 100

CORL's module imports d4rl, gym, pyrallis and wandb at the top, unused by its trainer: they
are stood in for (corl_module.py).
"""
import argparse
import time

parser = argparse.ArgumentParser()
parser.add_argument("--corl", required=True, help="a checkout of tinkoff-ai/CORL")
parser.add_argument("--data", required=True, help="a qtbench dataset directory")
parser.add_argument("--steps", type=int, default=30000)
parser.add_argument("--every", type=int, default=10000)
parser.add_argument("--hidden", type=int, default=64, help="network width (CORL: 256)")
parser.add_argument("--batch", type=int, default=64)
parser.add_argument("--beta", type=float, default=3.0)
parser.add_argument("--expectile", type=float, default=0.7)
parser.add_argument("--tau", type=float, default=5e-3)
parser.add_argument("--deterministic", action="store_true", help="CORL's hopper configs")
parser.add_argument("--normalize-reward", action="store_true", help="CORL's hopper configs")
parser.add_argument("--probe-states", type=int, default=2560)
parser.add_argument("--seed", type=int, default=0)
parser.add_argument("--threads", type=int, default=1)
args = parser.parse_args()

import json  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(args.threads)
from corl_module import import_corl, load_transitions, resized_linear  # noqa: E402

iql = import_corl(args.corl, "iql")

iql.set_seed(args.seed)
d = load_transitions(args.data)
state_dim, action_dim = d.state_dim, d.action_dim
rewards = d.rewards.copy()
if args.normalize_reward:
    returns, running = [], 0.0
    ends = np.zeros(len(rewards), dtype=bool)
    ends[-1] = True
    data = np.load(f"{args.data}/data.npz")
    ends |= data["terminals"].astype(bool) | data["timeouts"].astype(bool)
    for r, end in zip(rewards, ends):
        running += r
        if end:
            returns.append(running)
            running = 0.0
    rewards *= 1000.0 / (max(returns) - min(returns))

with resized_linear(args.hidden):
    q_network = iql.TwinQ(state_dim, action_dim, hidden_dim=args.hidden)
    v_network = iql.ValueFunction(state_dim, hidden_dim=args.hidden)
    policy = iql.DeterministicPolicy if args.deterministic else iql.GaussianPolicy
    actor = policy(state_dim, action_dim, 1.0, hidden_dim=args.hidden)
learner = iql.ImplicitQLearning(
    max_action=1.0, actor=actor, actor_optimizer=torch.optim.Adam(actor.parameters(), lr=3e-4),
    q_network=q_network, q_optimizer=torch.optim.Adam(q_network.parameters(), lr=3e-4),
    v_network=v_network, v_optimizer=torch.optim.Adam(v_network.parameters(), lr=3e-4),
    iql_tau=args.expectile, beta=args.beta, max_steps=args.steps, discount=0.99, tau=args.tau,
    device="cpu")


def tensor(x):
    return torch.tensor(np.asarray(x), dtype=torch.float32)


states, next_states = tensor(d.states), tensor(d.next_states)
actions, reward_t, done = tensor(d.actions), tensor(rewards[:, None]), tensor(d.dones[:, None])
probe = np.random.default_rng(0x5EED_C817).choice(len(rewards), size=args.probe_states,
                                                  replace=False)
fields = ["value_loss", "q_loss", "actor_loss", "mean_v", "mean_q", "mean_advantage",
          "mean_weight", "clipped_weights"]
history = {k: [] for k in fields}
start = time.time()
for step in range(1, args.steps + 1):
    idx = np.random.randint(0, len(rewards), size=args.batch)
    batch = [states[idx], actions[idx], reward_t[idx], next_states[idx], done[idx]]
    # qtbench's extra fields, from the networks as CORL's step finds them.
    with torch.no_grad():
        target_q = learner.q_target(batch[0], batch[1])
        v = v_network(batch[0])
        adv = target_q - v
        weights = torch.exp(args.beta * adv).clamp(max=100.0)
        history["mean_v"].append(v.mean().item())
        history["mean_q"].append(target_q.mean().item())
        history["mean_advantage"].append(adv.mean().item())
        history["mean_weight"].append(weights.mean().item())
        history["clipped_weights"].append((weights >= 100.0).float().mean().item())
    logged = learner.train(batch)
    for k in ["value_loss", "q_loss", "actor_loss"]:
        history[k].append(logged[k])
    if step % args.every:
        continue
    line = {"anchor": "corl-iql-probe", "step": step, "seed": args.seed}
    line.update({k: float(np.mean(v[-100:])) for k, v in history.items()})
    actor.eval()
    with torch.no_grad():
        s, a = states[probe], actions[probe]
        out = actor(s)
        policy_actions = (out.mean if isinstance(out, torch.distributions.Distribution)
                          else out).clamp(-1.0, 1.0)

        def min_q(x):
            return q_network(s, x).numpy().astype(np.float64)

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
    actor.train()
    line["seconds"] = time.time() - start
    print(json.dumps(line), flush=True)
