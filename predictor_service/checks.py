"""`quav train`'s data checks (issue 23 item 5) and its fixed held-out split (issue 19 item 2).

- `data_checks`: every flight cut at ``max_error_m`` (a runaway: its peak and the samples excluded) is
  logged as a warning and listed; without ``max_error_m``, a flight whose error reaches `RUNAWAY_WARN_M`
  is reported as a likely runaway (and trained on as it is).
- `fixed_heldout`: the held-out split of the ``--heldout`` recordings, trained on every training flight
  whole; a held-out flight whose variant (scenario, variant, plant seed, overrides, from its file's
  metadata) is also a training flight's is refused.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["RUNAWAY_WARN_M", "data_checks", "fixed_heldout", "flight_names"]

# Without max_error_m, a flight whose error reaches this is reported as a likely runaway (not cut).
RUNAWAY_WARN_M = 5.0


def flight_names(flights: Sequence[Any]) -> list[str]:
    return list(dict.fromkeys(f.name for f in flights))


def data_checks(flights: Sequence[Any], *, max_error_m: float | None, log: logging.Logger) -> dict[str, Any]:
    """Report runaways: flights cut at ``max_error_m``, or, without it, flights reaching RUNAWAY_WARN_M."""
    seen: dict[str, Any] = {}
    for f in flights:
        seen.setdefault(f.name, f)
    cut = [
        {
            "flight": n,
            "source": Path(f.source).name,
            "peak_m": f.peak_target,
            "samples_excluded": f.cut_samples,
        }
        for n, f in seen.items()
        if f.cut_samples > 0
    ]
    runaways = [
        {"flight": n, "source": Path(f.source).name, "peak_m": f.peak_target}
        for n, f in seen.items()
        if max_error_m is None and f.peak_target >= RUNAWAY_WARN_M
    ]
    for entry in cut:
        log.warning(
            "%s (%s): err_norm_m exceeds max_error_m = %g m (peak %.4g m): its %d samples after that are "
            "excluded",
            entry["flight"], entry["source"], max_error_m, entry["peak_m"], entry["samples_excluded"],
        )  # fmt: skip
    for entry in runaways:
        log.warning(
            "%s (%s): err_norm_m reaches %.4g m, a likely runaway, and is trained on as it is; give "
            "--max-error-m M (config key max_error_m) to end flights where their error exceeds M",
            entry["flight"], entry["source"], entry["peak_m"],
        )  # fmt: skip
    return {
        "flights": len(seen),
        "max_error_m": max_error_m,
        "runaway_warn_m": RUNAWAY_WARN_M,
        "cut_at_max_error": cut,
        "runaways_not_cut": runaways,
        "peak_error_m": {n: f.peak_target for n, f in seen.items()},
    }


def fixed_heldout(
    train_flights: Sequence[Any], held_flights: Sequence[Any], files: Sequence[Path]
) -> tuple[Any, str]:
    """The held-out split of the fixed held-out recordings; refuses a flight also in the training data."""
    from predictor_service.data import Series, Split

    def whole(f: Any) -> Series:
        return Series(f.key, dict(f.columns), 0)

    trained = {}
    for f in train_flights:
        if f.variant is not None:
            trained.setdefault(json.dumps(f.variant, sort_keys=True), f.name)
    for f in held_flights:
        if f.variant is not None and json.dumps(f.variant, sort_keys=True) in trained:
            twin = trained[json.dumps(f.variant, sort_keys=True)]
            raise ValueError(
                f"held-out flight {f.name} ({Path(f.source).name}: {f.variant['scenario']} variant "
                f"{f.variant.get('variant')}, seed {f.variant.get('seed')}) is also in the training data "
                f"({twin}): a held-out set must be flights never trained on"
            )
    names = flight_names(held_flights)
    description = (
        f"the fixed held-out set: {len(names)} flights of {', '.join(p.name for p in files)} "
        f"({', '.join(names)}), never trained on; trained on all {len(flight_names(train_flights))} "
        "training flights, whole"
    )
    split = Split(
        "held-out",
        tuple(whole(f) for f in train_flights),
        tuple(whole(f) for f in held_flights),
        description,
    )
    scenarios = sorted({f.variant["scenario"] for f in held_flights if f.variant})
    seeds = sorted({f.variant["seed"] for f in held_flights if f.variant and "seed" in f.variant})
    return split, f"scenarios {', '.join(scenarios) or 'n/a'}; plant seeds {seeds}"
