"""Anchor: milliseconds per step of CORL's TD3+BC (`TD3_BC.train` of algorithms/offline/td3_bc.py)
or IQL (`ImplicitQLearning.train` of algorithms/offline/iql.py), PyTorch.

The shapes are those of `bench train`'s `td3bc` and `iql` rows: CORL's defaults, batch 256, 2x256
networks, state 17 and action 6 (walker2d-like); IQL with its Gaussian actor. An even number of
steps covers whole TD3+BC cycles (its actor and targets update every 2nd step).

    python markovian_step.py --corl CORL_CLONE --method td3bc|iql --threads 1 [--steps 20]

CORL's modules import d4rl, gym, pyrallis and wandb at the top, unused by the training step:
they are stood in for (corl_module.py). On a GPU the networks and batches live on the device and
the clock waits for its queue at both ends.
Prints one JSON line: {"anchor": "corl-td3bc" or "corl-iql", "threads": ..., "ms_per_step": ...}.
"""
import argparse
import json

parser = argparse.ArgumentParser()
parser.add_argument("--corl", required=True, help="a checkout of tinkoff-ai/CORL")
parser.add_argument("--method", required=True, choices=["td3bc", "iql"])
parser.add_argument("--threads", type=int, default=1)
parser.add_argument("--steps", type=int, default=20)
parser.add_argument("--device", default="cpu", help="cpu, or cuda[:N]")
parser.add_argument("--precision", choices=["f32", "bf16"], default="f32",
                    help="bf16: the step under PyTorch's bf16 autocast (step_clock.precision)")
args = parser.parse_args()

import torch  # noqa: E402

torch.set_num_threads(args.threads)
torch.manual_seed(0)
from step_clock import ms_per_step  # noqa: E402
from corl_module import import_corl  # noqa: E402

state_dim, action_dim, batch = 17, 6, 256
device = torch.device(args.device)
steps = args.steps + args.steps % 2
if args.method == "td3bc":
    td3_bc = import_corl(args.corl, "td3_bc")
    actor = td3_bc.Actor(state_dim, action_dim, 1.0).to(device)
    q1 = td3_bc.Critic(state_dim, action_dim).to(device)
    q2 = td3_bc.Critic(state_dim, action_dim).to(device)
    learner = td3_bc.TD3_BC(
        max_action=1.0, actor=actor, actor_optimizer=torch.optim.Adam(actor.parameters(), 3e-4),
        critic_1=q1, critic_1_optimizer=torch.optim.Adam(q1.parameters(), 3e-4),
        critic_2=q2, critic_2_optimizer=torch.optim.Adam(q2.parameters(), 3e-4),
        discount=0.99, tau=5e-3, policy_noise=0.2, noise_clip=0.5, policy_freq=2, alpha=2.5,
        device=str(device))
else:
    iql = import_corl(args.corl, "iql")
    q_network = iql.TwinQ(state_dim, action_dim).to(device)
    v_network = iql.ValueFunction(state_dim).to(device)
    actor = iql.GaussianPolicy(state_dim, action_dim, 1.0).to(device)
    learner = iql.ImplicitQLearning(
        max_action=1.0, actor=actor, actor_optimizer=torch.optim.Adam(actor.parameters(), 3e-4),
        q_network=q_network, q_optimizer=torch.optim.Adam(q_network.parameters(), 3e-4),
        v_network=v_network, v_optimizer=torch.optim.Adam(v_network.parameters(), 3e-4),
        iql_tau=0.7, beta=3.0, max_steps=1_000_000, discount=0.99, tau=5e-3,
        device=str(device))

ms = ms_per_step(learner, device, (batch, state_dim, action_dim), steps, warmup=4,
                 precision_name=args.precision)
name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
print(json.dumps({"anchor": f"corl-{args.method}", "torch": torch.__version__, "device": name,
                  "threads": args.threads, "precision": args.precision, "ms_per_step": ms}))
