"""torch's thread count, set in one place by the process entry points (`quav predictor`, `quav train`).

One thread (docs/design.md §8): the service forecasts every vehicle in one small batched pass, where
more threads cost more in synchronisation than they gain, and training stays reproducible and leaves
the other cores to the stack. torch is imported here only when called (`quav predictor --help` does not
load it).
"""

from __future__ import annotations

__all__ = ["configure_torch_threads"]


def configure_torch_threads(n: int = 1) -> None:
    """Make torch run its operators on ``n`` threads in this process."""
    import torch

    torch.set_num_threads(n)
