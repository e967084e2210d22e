"""Anchor: milliseconds per `Trainer.train_step` of the official QT code (charleshsc/QT, PyTorch).

The shapes are those of `bench train`'s configs: a = d128, 3 blocks, K 20; b = d64, 2 blocks, K 10;
batch 64, 1 head, critic width d, dropout 0.1, maze2d's state 4 and action 2, EMA updated every
step. The official step also trains its next-state head (qtbench's is off by default).

    python qt_step.py --qt QT_CLONE --config a --threads 1 [--steps 10]

Prints one JSON line: {"anchor": "official-qt", "config": ..., "threads": ..., "ms_per_step": ...}.
"""
import argparse
import json
import sys
import time

parser = argparse.ArgumentParser()
parser.add_argument("--qt", required=True, help="a checkout of charleshsc/QT")
parser.add_argument("--config", choices=["a", "b"], default="a")
parser.add_argument("--threads", type=int, default=1)
parser.add_argument("--steps", type=int, default=10)
args = parser.parse_args()
sys.path.insert(0, args.qt)

import torch  # noqa: E402

torch.set_num_threads(args.threads)
torch.manual_seed(0)
from decision_transformer.models.ql_DT import Critic, DecisionTransformer  # noqa: E402
from decision_transformer.training.ql_trainer import Trainer  # noqa: E402

hidden, blocks, context = {"a": (128, 3, 20), "b": (64, 2, 10)}[args.config]
state_dim, action_dim, batch, horizon = 4, 2, 64, 1000

policy = DecisionTransformer(
    state_dim=state_dim, act_dim=action_dim, max_length=context, max_ep_len=horizon,
    hidden_size=hidden, n_layer=blocks, n_head=1, n_inner=4 * hidden, activation_function="relu",
    n_positions=1024, resid_pdrop=0.1, attn_pdrop=0.1, scale=10.0, sar=False, rtg_no_q=False,
    infer_no_q=False)
critic = Critic(state_dim, action_dim, hidden_dim=hidden)


def windows(size):
    """A batch in the official trainer's layout: s, a, r, next a, done, rtg (K + 1), t, mask."""
    actions = torch.rand(size, context, action_dim) * 2 - 1
    return (torch.randn(size, context, state_dim), actions, torch.randn(size, context, 1),
            actions.clone(), torch.zeros(size, context, 1, dtype=torch.long),
            torch.randn(size, context + 1, 1), torch.randint(0, horizon, (size, context)),
            torch.ones(size, context))


trainer = Trainer(
    model=policy, critic=critic, batch_size=batch, tau=0.005, discount=0.99, get_batch=windows,
    loss_fn=lambda s_hat, a_hat, r_hat, s, a, r: torch.mean((a_hat - a) ** 2), eta=1.0,
    ema_decay=0.995, step_start_ema=0, update_ema_every=1, lr=3e-4, weight_decay=1e-4,
    lr_decay=True, lr_maxt=100000, grad_norm=5.0, scale=10.0, k_rewards=True, use_discount=True)
log = {k: [] for k in ["bc_loss", "ql_loss", "actor_loss", "critic_loss", "target_q_mean"]}
for _ in range(2):
    trainer.train_step(None, log)
start = time.perf_counter()
for _ in range(args.steps):
    trainer.train_step(None, log)
ms = (time.perf_counter() - start) * 1e3 / args.steps
print(json.dumps({"anchor": "official-qt", "torch": torch.__version__, "config": args.config,
                  "threads": args.threads, "ms_per_step": ms}))
