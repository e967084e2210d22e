"""CORL's algorithms/offline/cql.py, td3_bc.py and iql.py as modules, for the anchor harnesses.

CORL's modules import d4rl, gym, pyrallis and wandb at the top; none is used by its trainer,
so empty stand-ins are installed before the import (the harness runs without them installed).
"""
import importlib
import sys
import types


def import_corl(corl_checkout, module):
    for name in ("d4rl", "gym", "pyrallis", "wandb"):
        sys.modules.setdefault(name, types.ModuleType(name))
    sys.modules["gym"].Env = object
    sys.modules["pyrallis"].wrap = lambda *a, **k: (lambda f: f)
    sys.path.insert(0, corl_checkout + "/algorithms/offline")
    return importlib.import_module(module)


def import_corl_cql(corl_checkout):
    return import_corl(corl_checkout, "cql")


def load_transitions(data_dir):
    """A qtbench dataset as `train` trains a Markovian method on it, with the critic probe's
    Monte-Carlo returns: a namespace of float32-ready arrays.

    States are normalised by their mean and standard deviation (qtbench's ε 1e-6, DT's; CORL's
    scripts add 1e-3); `done` is the true terminal and, for delayed-reward data, every episode
    end (which carries the return). `mc` is the behaviour's discounted return (γ 0.99) to the
    end of its trajectory, split at goal switches on maze2d as qtbench splits them, and
    `ends_terminal` whether that trajectory ends in a terminal state.
    """
    import json

    import numpy as np

    data = np.load(f"{data_dir}/data.npz")
    with open(f"{data_dir}/manifest.json") as f:
        manifest = json.load(f)
    delayed = manifest.get("reward_relabel") == "delayed" or manifest["env_id"].endswith("-delayed")
    maze = manifest["env_id"].startswith("maze2d-")
    obs, rew = data["observations"], data["rewards"].astype(np.float64)
    terminals, timeouts = data["terminals"].astype(bool), data["timeouts"].astype(bool)
    mean, std = obs.mean(0), obs.std(0) + 1e-6
    ends = terminals | timeouts
    if maze and not delayed:
        ends = ends | data["goal_switches"].astype(bool)
    ends[-1] = True
    mc = np.zeros(len(rew))
    ends_terminal = np.zeros(len(rew), dtype=bool)
    running, terminal = 0.0, False
    for t in reversed(range(len(rew))):
        if ends[t]:
            running, terminal = 0.0, bool(terminals[t] or (delayed and timeouts[t]))
        running = rew[t] + 0.99 * running
        mc[t], ends_terminal[t] = running, terminal
    return types.SimpleNamespace(
        states=(obs - mean) / std,
        next_states=(data["next_observations"] - mean) / std,
        actions=data["actions"],
        rewards=rew,
        dones=terminals | timeouts if delayed else terminals,
        mc=mc,
        ends_terminal=ends_terminal,
        state_dim=obs.shape[1],
        action_dim=data["actions"].shape[1],
    )


class resized_linear:
    """Inside `with resized_linear(hidden):`, torch's 256-wide Linear layers are `hidden` wide,
    so CORL's own network classes build at qtbench's small preset's width."""

    def __init__(self, hidden):
        self.hidden = hidden

    def __enter__(self):
        import torch

        self.linear = linear = torch.nn.Linear
        hidden = self.hidden

        class Resized(linear):
            def __init__(self, d_in, d_out, *rest, **kw):
                def width(d):
                    return hidden if d == 256 else d

                super().__init__(width(d_in), width(d_out), *rest, **kw)

        torch.nn.Linear = Resized

    def __exit__(self, *exc):
        import torch

        torch.nn.Linear = self.linear
