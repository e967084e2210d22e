"""Anchor: the official QT trainer (charleshsc/QT, PyTorch) on a qtbench dataset, probed as
qtbench's `train` probes its own runs.

Windows are built as the official experiment.py's get_batch builds them (state normalisation,
RTG scale 1000, K 10, padding on the left), at qtbench's small preset: H 64, 2 blocks, 1 head,
batch 64, dropout 0.1, EMA 0.995 every 5 steps from --ema-start, lr 3e-4 held constant (the
official cosine is stepped by train_iteration, once per 1000 steps; calling train_step, as here,
never steps it, and at T_max 500 it would barely move in these runs), weight decay 1e-4. The
official step also trains its next-state head (weight 1; qtbench's quick preset has it off), so
its BC loss includes that term. There is no environment here, so nothing is evaluated; every
--every steps it prints one JSON line with the mean Q1 at the policy's actions, the critic and
BC losses over the last 100 steps, and the RMS gap between the policy's actions (in eval mode, on
data windows with the data's RTGs) and the data's, for the online and the EMA policy: what qtbench
logs as `q_policy` (there min(Q1, Q2), which is at most Q1), `critic_loss`, `bc_loss` and
`action_rms_gap`.

    python official_qt_probe.py --qt QT_CLONE --data data/quick/walker2d-like-medium-replay-v0 \
        --eta 2 --steps 3000 --critic-width 256 --grad-norm 5 --seed 0 --threads 1
"""
import argparse
import json
import sys
import time

parser = argparse.ArgumentParser()
parser.add_argument("--qt", required=True, help="a checkout of charleshsc/QT")
parser.add_argument("--data", required=True, help="a qtbench dataset directory (data.npz)")
parser.add_argument("--eta", type=float, required=True)
parser.add_argument("--steps", type=int, default=3000)
parser.add_argument("--every", type=int, default=500)
parser.add_argument("--critic-width", type=int, default=64)
parser.add_argument("--grad-norm", type=float, default=9.0)
parser.add_argument("--ema-start", type=int, default=300)
parser.add_argument("--seed", type=int, default=0)
parser.add_argument("--threads", type=int, default=1)
args = parser.parse_args()
sys.path.insert(0, args.qt)

import numpy as np  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(args.threads)
torch.manual_seed(args.seed)
np.random.seed(args.seed)
from decision_transformer.models.ql_DT import Critic, DecisionTransformer  # noqa: E402
from decision_transformer.training.ql_trainer import Trainer  # noqa: E402

data = np.load(f"{args.data}/data.npz")
obs, act, rew = data["observations"], data["actions"], data["rewards"]
ends = data["terminals"].astype(bool) | data["timeouts"].astype(bool)
ends[-1] = True
last = np.flatnonzero(ends)
first = np.concatenate([[0], last[:-1] + 1])
trajectories = [
    dict(
        observations=obs[s : e + 1],
        actions=act[s : e + 1],
        rewards=rew[s : e + 1],
        terminals=data["terminals"][s : e + 1].astype(np.float32),
    )
    for s, e in zip(first, last)
]
state_mean, state_std = obs.mean(0), obs.std(0) + 1e-6
K, SCALE, MAX_EP_LEN = 10, 1000.0, 1000
state_dim, act_dim = obs.shape[1], act.shape[1]
lengths = np.array([len(t["rewards"]) for t in trajectories])
weights = lengths / lengths.sum()


def returns_to_go(rewards):
    out = np.zeros_like(rewards)
    out[-1] = rewards[-1]
    for t in reversed(range(len(rewards) - 1)):
        out[t] = rewards[t] + out[t + 1]
    return out


def get_batch(batch_size):
    S, A, R, D, RTG, TS, M = [], [], [], [], [], [], []
    for i in np.random.choice(len(trajectories), size=batch_size, p=weights):
        tr = trajectories[i]
        si = np.random.randint(0, len(tr["rewards"]))
        s, a = tr["observations"][si : si + K], tr["actions"][si : si + K]
        r, d = tr["rewards"][si : si + K, None], tr["terminals"][si : si + K, None]
        rtg = returns_to_go(tr["rewards"][si:])[: len(s) + 1, None]
        if len(rtg) <= len(s):
            rtg = np.concatenate([rtg, np.zeros((1, 1))])
        ts = np.minimum(np.arange(si, si + len(s)), MAX_EP_LEN - 1)
        pad = K - len(s)
        S.append(np.concatenate([np.zeros((pad, state_dim)), (s - state_mean) / state_std]))
        A.append(np.concatenate([np.zeros((pad, act_dim)), a]))
        R.append(np.concatenate([np.zeros((pad, 1)), r]))
        D.append(np.concatenate([np.ones((pad, 1)), d]))
        RTG.append(np.concatenate([np.zeros((pad, 1)), rtg]) / SCALE)
        TS.append(np.concatenate([np.zeros(pad), ts]))
        M.append(np.concatenate([np.zeros(pad), np.ones(len(s))]))

    def f(x, dtype=torch.float32):
        return torch.tensor(np.array(x), dtype=dtype)

    actions = f(A)
    return f(S), actions, f(R), actions.clone(), f(D, torch.long), f(RTG), f(TS, torch.long), f(M)


model = DecisionTransformer(
    state_dim=state_dim, act_dim=act_dim, max_length=K, max_ep_len=MAX_EP_LEN, hidden_size=64,
    n_layer=2, n_head=1, n_inner=256, activation_function="relu", n_positions=1024,
    resid_pdrop=0.1, attn_pdrop=0.1, scale=SCALE, sar=False, rtg_no_q=False, infer_no_q=False,
)
critic = Critic(state_dim, act_dim, hidden_dim=args.critic_width)
trainer = Trainer(
    model=model, critic=critic, batch_size=64, tau=0.005, discount=0.99, get_batch=get_batch,
    loss_fn=lambda *a: None, eta=args.eta, ema_decay=0.995, step_start_ema=args.ema_start,
    update_ema_every=5, lr=3e-4, weight_decay=1e-4, lr_decay=False,
    grad_norm=args.grad_norm, scale=SCALE, k_rewards=True, use_discount=True,
)
metric = {k: [] for k in ["bc_loss", "ql_loss", "actor_loss", "critic_loss", "target_q_mean"]}
probe = get_batch(256)  # the same windows at every probe
start = time.time()
for step in range(1, args.steps + 1):
    trainer.train_step(None, metric)
    if step % args.every:
        continue
    s, a, r, at, d, rtg, ts, m = probe
    keep = m.reshape(-1) > 0
    line = {"anchor": "official-qt-probe", "step": step, "eta": args.eta, "seed": args.seed}
    with torch.no_grad():
        for name, net in [("online", model), ("ema", trainer.ema_model)]:
            was_training = net.training
            net.eval()
            _, policy_actions, _ = net(s, a, r, at, rtg[:, :-1], ts, attention_mask=m)
            net.train(was_training)
            policy_actions = policy_actions.reshape(-1, act_dim)[keep]
            gap = (policy_actions - a.reshape(-1, act_dim)[keep]) ** 2
            line[f"action_rms_gap_{name}"] = gap.mean().sqrt().item()
            if name == "online":
                q1, _ = critic(s.reshape(-1, state_dim)[keep], policy_actions)
                line["mean_q_policy"] = q1.mean().item()
    line["critic_loss"] = float(np.mean(metric["critic_loss"][-100:]))
    line["bc_loss"] = float(np.mean(metric["bc_loss"][-100:]))
    line["seconds"] = time.time() - start
    print(json.dumps(line), flush=True)
