"""Anchor: milliseconds per `Trainer.train_step` of the official QT code (charleshsc/QT, PyTorch).

The shapes are those of `bench train`'s configs: a = d128, 3 blocks, K 20; b = d64, 2 blocks, K 10
(batch 64, 1 head); paper = d256, 4 blocks, 4 heads, K 20, batch 256. All: critic width d,
dropout 0.1, maze2d's state 4 and action 2, EMA updated every step. The official step also
trains its next-state head (qtbench's is off by default).

    python qt_step.py --qt QT_CLONE --config a --threads 1 [--steps 10] [--device cuda:0]
        [--precision bf16]

On a GPU the models and batches live on the device and the clock waits for its queue
(torch.cuda.synchronize) at both ends.
Prints one JSON line: {"anchor": "official-qt", "config": ..., "device": ..., "ms_per_step": ...}.
"""
import argparse
import json
import sys
import time

parser = argparse.ArgumentParser()
parser.add_argument("--qt", required=True, help="a checkout of charleshsc/QT")
parser.add_argument("--config", choices=["a", "b", "paper"], default="a")
parser.add_argument("--threads", type=int, default=1)
parser.add_argument("--steps", type=int, default=10)
parser.add_argument("--device", default="cpu", help="cpu, or cuda[:N]")
parser.add_argument("--precision", choices=["f32", "bf16"], default="f32",
                    help="bf16: the step under PyTorch's bf16 autocast (step_clock.precision)")
args = parser.parse_args()
sys.path.insert(0, args.qt)
# transformers 4.27 (the official code's) refuses to import beside a tokenizers newer than 0.13,
# as on machines whose image has today's; the step uses no tokenizer, so it is hidden.
sys.modules.setdefault("tokenizers", None)

import torch  # noqa: E402

torch.set_num_threads(args.threads)
torch.manual_seed(0)
from decision_transformer.models.ql_DT import Critic, DecisionTransformer  # noqa: E402
from decision_transformer.training.ql_trainer import Trainer  # noqa: E402
from step_clock import precision  # noqa: E402

hidden, blocks, heads, context, batch = {
    "a": (128, 3, 1, 20, 64), "b": (64, 2, 1, 10, 64), "paper": (256, 4, 4, 20, 256)}[args.config]
state_dim, action_dim, horizon = 4, 2, 1000
device = torch.device(args.device)

policy = DecisionTransformer(
    state_dim=state_dim, act_dim=action_dim, max_length=context, max_ep_len=horizon,
    hidden_size=hidden, n_layer=blocks, n_head=heads, n_inner=4 * hidden,
    activation_function="relu",
    n_positions=1024, resid_pdrop=0.1, attn_pdrop=0.1, scale=10.0, sar=False, rtg_no_q=False,
    infer_no_q=False).to(device)
critic = Critic(state_dim, action_dim, hidden_dim=hidden).to(device)


def windows(size):
    """A batch in the official trainer's layout: s, a, r, next a, done, rtg (K + 1), t, mask."""
    actions = torch.rand(size, context, action_dim) * 2 - 1
    tensors = (torch.randn(size, context, state_dim), actions, torch.randn(size, context, 1),
               actions.clone(), torch.zeros(size, context, 1, dtype=torch.long),
               torch.randn(size, context + 1, 1), torch.randint(0, horizon, (size, context)),
               torch.ones(size, context))
    return tuple(t.to(device) for t in tensors)


def wait():
    """Waits for the GPU's queue, so the clock measures the work and not its launch."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


trainer = Trainer(
    model=policy, critic=critic, batch_size=batch, tau=0.005, discount=0.99, get_batch=windows,
    loss_fn=lambda s_hat, a_hat, r_hat, s, a, r: torch.mean((a_hat - a) ** 2), eta=1.0,
    ema_decay=0.995, step_start_ema=0, update_ema_every=1, lr=3e-4, weight_decay=1e-4,
    lr_decay=True, lr_maxt=100000, grad_norm=5.0, scale=10.0, k_rewards=True, use_discount=True)
log = {k: [] for k in ["bc_loss", "ql_loss", "actor_loss", "critic_loss", "target_q_mean"]}
with precision(args.precision, device):
    for _ in range(2):
        trainer.train_step(None, log)
    wait()
    start = time.perf_counter()
    for _ in range(args.steps):
        trainer.train_step(None, log)
    wait()
ms = (time.perf_counter() - start) * 1e3 / args.steps
name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
print(json.dumps({"anchor": "official-qt", "torch": torch.__version__, "config": args.config,
                  "device": name, "threads": args.threads, "precision": args.precision,
                  "ms_per_step": ms}))
