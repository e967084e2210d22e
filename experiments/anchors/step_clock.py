"""What the training-step anchors (qt_step.py, cql_step.py, markovian_step.py) share: batches
shaped as CORL's replay buffer returns them, a clock that waits for a GPU's queue at both ends, so
it measures the work and not its launch, and PyTorch's bf16 autocast for `--precision bf16`."""
import contextlib
import time

import torch


def random_transitions(batch, state_dim, action_dim, device):
    """(s, a, r, s', done) as CORL's replay buffer returns them."""
    tensors = [torch.randn(batch, state_dim), torch.rand(batch, action_dim) * 2 - 1,
               torch.rand(batch, 1), torch.randn(batch, state_dim), torch.zeros(batch, 1)]
    return [t.to(device) for t in tensors]


def wait(device):
    """Waits for the GPU's queue (nothing on a CPU)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def precision(name, device):
    """The context a step runs in: f32 as written, or PyTorch's bf16 autocast (matrix products
    and the ops autocast lists in bf16, the rest, the parameters and the optimiser f32). The
    whole step runs inside it, backward included: the reference code's step is one call."""
    if name == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


def ms_per_step(learner, device, shape, steps, warmup, precision_name="f32"):
    """Milliseconds per `learner.train(batch)` over `steps` fresh batches of `shape`
    (batch, state_dim, action_dim), after `warmup` untimed steps, at `precision_name`."""
    with precision(precision_name, device):
        for _ in range(warmup):
            learner.train(random_transitions(*shape, device))
        batches = [random_transitions(*shape, device) for _ in range(steps)]
        wait(device)
        start = time.perf_counter()
        for b in batches:
            learner.train(b)
        wait(device)
    return (time.perf_counter() - start) * 1e3 / steps
