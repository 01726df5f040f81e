"""`Predictor`: an artifact loaded once, forecasting batches of windows (the online service's model, an
`alerting.OnlineForecaster`).

``Predictor.load(dir).forecast(windows)`` takes raw windows ``(B, lookback, F)`` in the card's feature
order (or ``(B, lookback)`` when the model has one feature) and returns ``(B, horizon)`` float64 forecasts
of ``err_norm_m`` in metres, the i-th column ``(i + 1) * dt_s`` seconds after the window's last sample.
All vehicles go through one batched pass. Loading leaves torch's thread count alone: the process entry
points set it (`predictor_service.threads`, docs/design.md §8).

`Predictor.load_default()` loads the model shipped in the package (``predictor_service/models/default``,
produced by the command in ``predictor_service/README.md``).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from predictor_service.artifacts import CARD_FILE, Artifact, ArtifactError, load_artifact
from predictor_service.model import LstmNet

__all__ = ["Predictor", "default_model_dir"]


def default_model_dir() -> Path:
    """Where the shipped default model lives inside the installed package."""
    return Path(__file__).resolve().parent / "models" / "default"


@dataclass(frozen=True, eq=False)
class Predictor:
    net: LstmNet
    card: dict[str, Any]
    lookback: int
    features: tuple[str, ...]
    horizon: int
    dt_s: float

    @classmethod
    def load(cls, directory: str | os.PathLike[str]) -> Predictor:
        """Load and validate an artifact (raises `artifacts.ArtifactError`)."""
        artifact: Artifact = load_artifact(directory)
        hp = artifact.hyper_params
        return cls(
            artifact.net, artifact.card, hp.lookback, artifact.features, artifact.horizon, artifact.dt_s
        )

    @classmethod
    def load_default(cls) -> Predictor:
        """The shipped default model; ArtifactError if this install has none."""
        directory = default_model_dir()
        if not (directory / CARD_FILE).is_file():
            raise ArtifactError(
                f"{directory}: no default model is shipped in this install (train one with `quav train` and "
                "pass its model directory)"
            )
        return cls.load(directory)

    @property
    def name(self) -> str:
        return str(self.card["name"])

    @property
    def horizon_s(self) -> float:
        return self.horizon * self.dt_s

    def forecast(self, windows: np.ndarray) -> np.ndarray:
        """``(B, lookback, F)`` (or ``(B, lookback)`` for one feature) → ``(B, horizon)``, at least 0: the
        target is the norm ‖P − P_d‖ (docs/design.md §3 item 15), and a linear head can dip below it."""
        x = np.asarray(windows, dtype=np.float32)
        if x.ndim == 2 and len(self.features) == 1:
            x = x[:, :, None]
        expected = ("B", self.lookback, len(self.features))
        if x.ndim != 3 or x.shape[1:] != expected[1:]:
            raise ValueError(f"windows must have shape {expected}, got {windows.shape}")
        # one float64 sum instead of a mask: float32 values cannot overflow it, a NaN or an inf carries
        if not math.isfinite(np.sum(x, dtype=np.float64)):
            raise ValueError("windows must be finite (no NaN or inf)")
        with torch.inference_mode():
            out = self.net(torch.from_numpy(np.ascontiguousarray(x))).numpy().astype(np.float64)
        return np.maximum(out, 0.0)
