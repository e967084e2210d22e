#!/usr/bin/env python3
"""Where a `train` run's CPU time goes, from `perf script -F comm,tid,ip,sym` output of a
`perf record --call-graph dwarf` of it: each sample is put in the first phase whose marker
frame its stack holds (so the order of PHASES matters) and, separately, in the kernel class of
its leaf frame. Prints two Markdown tables: each phase's share of the samples (and the share of
those in matrix multiplication), and each kernel class's.

    perf record -F 49 --call-graph dwarf,32768 -o run.data -- train ...
    perf script -i run.data -F comm,tid,ip,sym --no-inline | python3 experiments/profile/phases.py
"""
import re
import sys
from collections import Counter

# (phase, frame substrings, any of which marks it), most specific first.
PHASES = [
    ("evaluation: policy forward", ["rollout::evaluate_actor", "rollout::evaluate"], ["Ctp::act", "StatePolicy"]),
    ("evaluation: environment and the rest", ["rollout::evaluate_actor", "rollout::evaluate"], []),
    ("critic probe", ["CriticProbe::"], []),
    ("QT step: Bellman targets (EMA policy and target critics forward)", ["qt::bootstrap_values"], []),
    ("QT step: critic update (forward, backward, Adam)", ["qt::critic_step"], []),
    ("QT step: policy forward (with dropout)", ["BatchTensors::forward_with"], []),
    # The next three hold for every method; a QT step's backward is the policy's, with the Q
    # term through the critics.
    ("training step: optimiser (Adam) and gradient clipping", ["burn_optim::", "grad_clip::", "fused_adam::"], []),
    ("training step: target networks (EMA, Polyak)", ["soft_update::", "update_targets"], []),
    ("training step: backward passes", ["::backward"], []),
    ("QT step: policy copies per slice and graph set-up", ["QtTrainer::train_step"], []),
    ("data: batch sampling", ["WindowSampler::"], []),
    ("transition methods: CQL, TD3+BC, IQL step (forward passes and the rest)", ["CqlTrainer::", "Td3BcTrainer::", "IqlTrainer::"], []),
    ("start-up: dataset load and checks", ["qtbench_datasets::"], []),
    ("checkpoints and logs", ["checkpoint::", "driver::write", "serde_json"], []),
]

KERNELS = [
    ("matrix multiply (gemm, its operand packing and output clearing)", ["gemm"]),
    ("memory copy and fill (memmove, memset, tiled copies)", ["memmove", "memset", "memcpy", "copy_2d", "copy_"]),
    # Not "alloc::" alone: `Vec`'s `from_iter` lives there, with the loop it collects inlined.
    ("allocation (malloc, free)", ["malloc", "_int_free", "cfree", "__libc_free", "unlink_chunk", "calloc", "realloc", "__rust_alloc", "__rust_dealloc", "alloc::alloc::"]),
    ("exp, log, tanh and other libm", ["expf", "logf", "tanhf", "__exp", "__log", "libm", "powf"]),
    ("reductions and softmax", ["reduce", "softmax", "sum_dim", "max_dim", "mean_dim", "argmax"]),
    ("element-wise kernels (burn-flex unary, binary, scalar, zip; SIMD)", ["burn_flex::ops::unary", "burn_flex::ops::binary", "burn_flex::zip", "macerator", "burn_flex::ops::"]),
    ("autodiff graph bookkeeping", ["burn_autodiff::runtime", "burn_autodiff::graph", "hashbrown", "GraphLocator"]),
    ("random numbers (dropout masks, sampling)", ["rand_chacha", "DropoutRng", "rand::"]),
    ("physics (rapier)", ["rapier", "parry"]),
]


FUSED = [
    ("mish::", "the critics' Mish"),
    ("fused_adam::", "Adam's update"),
    ("layer_norm::", "layer norm"),
    ("attention_softmax::", "attention weights"),
    ("linear::", "linear layers' bias and its gradient"),
]


def samples(lines):
    stack = []
    for line in lines:
        line = line.rstrip("\n")
        if not line.strip():
            if stack:
                yield stack
            stack = []
            continue
        if line.startswith(("\t", " ")):
            parts = line.strip().split(None, 1)
            stack.append(parts[1] if len(parts) > 1 else "")
    if stack:
        yield stack


def classify(stack):
    text = "\n".join(stack)
    for name, markers, within in PHASES:
        if any(m in text for m in markers):
            if within and not any(w in text for w in within):
                continue
            return name
    return "other (unattributed stacks, threads idle in the pool, start-up)"


def kernel(stack):
    leaf = stack[0] if stack else ""
    # The gemm crate packs its operands into panels (memmove) and clears its output (memset)
    # inside burn-flex's matmul: that is matrix multiplication's own cost.
    if any(m in leaf for m in ("memmove", "memset", "memcpy")) and any(
        "ops::matmul::" in frame or "linear::gemm_into" in frame for frame in stack[1:6]
    ):
        return KERNELS[0][0]
    # qtbench's own fused loops, whatever std function (e.g. `Vec`'s `from_iter`) they inline
    # into; the GEMM the fused linear layer calls stays matrix multiplication.
    if "gemm" not in leaf:
        # A loop built for AVX2 is a `with_avx2` frame, under rayon's frames when it runs in
        # the pool: its kernel is the first qtbench frame above it.
        depth = 10 if "with_avx2" in leaf else 3
        for frame in stack[:depth]:
            for marker, name in FUSED:
                if marker in frame:
                    return "qtbench's fused kernels: " + name
    for name, markers in KERNELS:
        if any(m in leaf for m in markers):
            return name
    return "other: " + re.sub(r"<.*", "", leaf)[:60]


def table(title, counts, total, top=None):
    print(f"| {title} | samples | share |")
    print("|---|---|---|")
    items = counts.most_common(top)
    for name, n in items:
        print(f"| {name} | {n} | {100.0 * n / total:.1f} % |")
    rest = total - sum(n for _, n in items)
    if rest:
        print(f"| everything else | {rest} | {100.0 * rest / total:.1f} % |")
    print()


def main():
    phases, kernels, gemm = Counter(), Counter(), Counter()
    total = 0
    for stack in samples(sys.stdin):
        total += 1
        phase = classify(stack)
        phases[phase] += 1
        kind = kernel(stack)
        kernels[kind] += 1
        if kind == KERNELS[0][0]:
            gemm[phase] += 1
    if total == 0:
        sys.exit("no samples on stdin: pipe `perf script -F comm,tid,ip,sym` into this")
    print(f"{total} samples\n")
    print("| phase | samples | share | of which matrix multiply |")
    print("|---|---|---|---|")
    for name, n in phases.most_common():
        print(f"| {name} | {n} | {100.0 * n / total:.1f} % | {100.0 * gemm[name] / n:.0f} % |")
    print()
    table("kernel class (leaf frame)", kernels, total, top=14)


if __name__ == "__main__":
    main()
