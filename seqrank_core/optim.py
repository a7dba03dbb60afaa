"""The one optimiser constructor the DQN and the reward model share.

``adam`` is ``torch.optim.Adam`` with torch's fused kernel where the build has one for the
parameters' device (CPU kernels since torch 2.4): one kernel for all parameters instead of a
Python loop of seven tensor ops per parameter. The same algorithm; the results agree with the
plain loop to float rounding (about 1e-8 in the weights after 50 DQN steps). Timed against the
plain loop by ``python tests/benchmarks/bench_optim.py``.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch

__all__ = ["adam", "load_state_keeping_kernel"]


def adam(params: Iterable[torch.nn.Parameter], lr: float, weight_decay: float = 0.0) -> torch.optim.Adam:
    """Adam over ``params``, fused where torch supports it, the plain loop otherwise."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, weight_decay=weight_decay, fused=True)
    except (RuntimeError, TypeError, ValueError):  # a build or device without the fused kernel
        return torch.optim.Adam(params, lr=lr, weight_decay=weight_decay)


def load_state_keeping_kernel(optimizer: torch.optim.Optimizer, state: dict) -> None:
    """``optimizer.load_state_dict(state)``, keeping the kernel ``optimizer`` was built with.
    ``load_state_dict`` takes the saved groups' options, ``fused`` among them, so without this an
    older checkpoint saved by the plain loop would switch a fused optimiser back to it."""
    fused = optimizer.param_groups[0].get("fused")
    optimizer.load_state_dict(state)
    for group in optimizer.param_groups:
        if "fused" in group:
            group["fused"] = fused
