"""Anchor: milliseconds per `ContinuousCQL.train` of CORL's `algorithms/offline/cql.py` (PyTorch).

The shapes are those of `bench train`'s `cql` row: batch 256, 3x256 actor and critics with CORL's
orthogonal initialisation, state 17 and action 6 (walker2d-like), 10 sampled actions per state,
importance sampling, no Lagrange multiplier, automatic entropy tuning.

    python cql_step.py --corl CORL_CLONE --threads 1 [--steps 20] [--device cuda:0]

CORL's module imports d4rl, gym, pyrallis and wandb at the top, unused by the training step:
they are stood in for (corl_module.py).
It also times PyTorch's own GEMM on the critics' dominant shape, [7936, 256] x [256, 256] (the
31 actions per state of batch 256 through a hidden layer), best of 5, the same measurement as
`bench`'s "GEMM peak" for burn, so the two kernels are compared in the same run.
On a GPU the networks and batches live on the device and the clock waits for its queue
(torch.cuda.synchronize) at both ends of each timing.
Prints one JSON line: {"anchor": "corl-cql", "threads": ..., "ms_per_step": ..., "gemm_gflops": ...}.
"""
import argparse
import json
import time

parser = argparse.ArgumentParser()
parser.add_argument("--corl", required=True, help="a checkout of tinkoff-ai/CORL")
parser.add_argument("--threads", type=int, default=1)
parser.add_argument("--steps", type=int, default=20)
parser.add_argument("--device", default="cpu", help="cpu, or cuda[:N]")
parser.add_argument("--precision", choices=["f32", "bf16"], default="f32",
                    help="bf16: the step under PyTorch's bf16 autocast (step_clock.precision)")
args = parser.parse_args()

import numpy as np  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(args.threads)
torch.manual_seed(0)
from step_clock import ms_per_step, wait  # noqa: E402
from corl_module import import_corl_cql  # noqa: E402

cql = import_corl_cql(args.corl)

state_dim, action_dim, batch = 17, 6, 256
device = torch.device(args.device)
q1 = cql.FullyConnectedQFunction(state_dim, action_dim, True, 3).to(device)
q2 = cql.FullyConnectedQFunction(state_dim, action_dim, True, 3).to(device)
actor = cql.TanhGaussianPolicy(state_dim, action_dim, 1.0, orthogonal_init=True).to(device)
learner = cql.ContinuousCQL(
    critic_1=q1, critic_1_optimizer=torch.optim.Adam(q1.parameters(), 3e-4),
    critic_2=q2, critic_2_optimizer=torch.optim.Adam(q2.parameters(), 3e-4),
    actor=actor, actor_optimizer=torch.optim.Adam(actor.parameters(), 3e-5),
    target_entropy=-float(action_dim), discount=0.99, alpha_multiplier=1.0,
    use_automatic_entropy_tuning=True, backup_entropy=False, policy_lr=3e-5, qf_lr=3e-4,
    soft_target_update_rate=5e-3, bc_steps=0, target_update_period=1, cql_n_actions=10,
    cql_importance_sample=True, cql_lagrange=False, cql_target_action_gap=-1.0, cql_temp=1.0,
    cql_alpha=10.0, cql_max_target_backup=False, cql_clip_diff_min=-np.inf,
    cql_clip_diff_max=np.inf, device=str(device))

ms = ms_per_step(learner, device, (batch, state_dim, action_dim), args.steps, warmup=3,
                 precision_name=args.precision)

m, k, n = 31 * batch, 256, 256
x, w = torch.ones(m, k, device=device), torch.ones(k, n, device=device)
best = float("inf")
with torch.no_grad():
    for _ in range(5):
        wait(device)
        start = time.perf_counter()
        for _ in range(10):
            x @ w
        wait(device)
        best = min(best, (time.perf_counter() - start) / 10)
name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
print(json.dumps({"anchor": "corl-cql", "torch": torch.__version__, "device": name,
                  "threads": args.threads, "precision": args.precision,
                  "ms_per_step": ms, "gemm_gflops": 2 * m * k * n / best / 1e9}))
