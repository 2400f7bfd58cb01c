"""How far the opt-in bf16 hidden layers move the critic and its gradients (no timing).

``python -m bench.bf16_error [--seeds 3]``

At the paper's sizes (N=5 critics of 3x512, M=25, batch 256, Hopper-v5 dimensions), the
same initial weights run once with fp32 and once with ``hidden_dtype=torch.bfloat16``
on the same random batch. Printed per seed: the largest atom error relative to the
largest atom, and the cosine similarity between the two critic-loss gradients (all
critic parameters, and the worst single layer).
"""

from __future__ import annotations

import argparse

import torch
from torch import nn

from tqc_rl.modules import QuantileCriticEnsemble
from tqc_rl.objectives.functional import quantile_huber_loss, truncate_atoms

OBS_DIM, ACT_DIM, BATCH, N_CRITICS, N_QUANTILES = 11, 3, 256, 5, 25


def compare(seed: int) -> tuple[float, float, float]:
    torch.manual_seed(seed)
    kwargs = {"n_critics": N_CRITICS, "n_quantiles": N_QUANTILES, "num_cells": (512, 512, 512)}
    exact = QuantileCriticEnsemble(OBS_DIM + ACT_DIM, **kwargs)
    fast = QuantileCriticEnsemble(OBS_DIM + ACT_DIM, hidden_dtype=torch.bfloat16, **kwargs)
    fast.load_state_dict(exact.state_dict())
    inputs = torch.randn(BATCH, OBS_DIM + ACT_DIM)
    targets = truncate_atoms(torch.randn(BATCH, N_CRITICS, N_QUANTILES) + 1.0, 2)
    gradients = []
    for critic in (exact, fast):
        atoms = critic(inputs)
        quantile_huber_loss(atoms, targets).backward()
        gradients.append([p.grad.flatten().double() for p in critic.parameters()])
    with torch.no_grad():
        reference = exact(inputs)
        atom_error = (fast(inputs) - reference).abs().max() / reference.abs().max()
    cosine = nn.functional.cosine_similarity
    total = float(cosine(torch.cat(gradients[0]), torch.cat(gradients[1]), dim=0))
    worst = min(float(cosine(a, b, dim=0)) for a, b in zip(*gradients))
    return float(atom_error), total, worst


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args()
    print(
        f"{'seed':>4} {'max atom error / max atom':>26} {'gradient cosine':>16} {'worst layer':>12}"
    )
    for seed in range(args.seeds):
        atom_error, total, worst = compare(seed)
        print(f"{seed:>4} {atom_error:>26.2e} {total:>16.6f} {worst:>12.6f}")


if __name__ == "__main__":
    main()
