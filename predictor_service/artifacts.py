"""Model artifacts: a directory with ``model.safetensors`` (weights) and ``card.json`` (everything else).

The card (format ``quav.predictor/1``) holds: ``name``, ``hyper_parameters`` (`model.HyperParams`),
``features`` (column names, feature 0 the target), ``horizon`` (samples), ``dt_s``, ``normalisation``
(the buffers of the net, also in the weights, computed on the training part only), ``dataset``
(file names and sha256), ``metrics``, ``versions`` and ``weights`` (file name, sha256, tensor shapes).
Loading checks, in order: the card exists and is JSON of this format with every key; the
hyper-parameters are valid; the features are the hyper-parameters' set; the weights file exists and its
sha256 is the card's; it is a safetensors file; its tensors are exactly the net's, with the net's shapes;
its normalisation buffers equal the card's. Each failure raises `ArtifactError` with a message naming
the file. safetensors holds raw tensors only, so loading never unpickles.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import platform
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from predictor_service.model import HyperParams, LstmNet, make_net

__all__ = [
    "CARD_FILE",
    "FORMAT",
    "WEIGHTS_FILE",
    "Artifact",
    "ArtifactError",
    "load_artifact",
    "save_artifact",
]

FORMAT = "quav.predictor/1"
CARD_FILE = "card.json"
MAX_HORIZON = 10_000  # samples: 200 s at 50 Hz
MAX_DT_S = 3600.0
WEIGHTS_FILE = "model.safetensors"
_CARD_KEYS = (
    "format", "name", "hyper_parameters", "features", "horizon", "dt_s", "normalisation", "dataset",
    "metrics", "versions", "weights",
)  # fmt: skip


class ArtifactError(ValueError):
    """A model artifact is missing, corrupted or does not match its card."""


@dataclass(frozen=True, eq=False)
class Artifact:
    net: LstmNet
    card: dict[str, Any]

    @property
    def hyper_params(self) -> HyperParams:
        return HyperParams(**self.card["hyper_parameters"])

    @property
    def horizon(self) -> int:
        return int(self.card["horizon"])

    @property
    def dt_s(self) -> float:
        return float(self.card["dt_s"])

    @property
    def features(self) -> tuple[str, ...]:
        return tuple(self.card["features"])


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _versions() -> dict[str, str]:
    import safetensors

    from quav_sitl import __version__

    return {
        "quav": __version__,
        "torch": torch.__version__,
        "numpy": np.__version__,
        "safetensors": safetensors.__version__,
        "python": platform.python_version(),
    }


def _normalisation(net: LstmNet) -> dict[str, Any]:
    return {
        "feature_mean": [float(v) for v in net.feature_mean],
        "feature_std": [float(v) for v in net.feature_std],
        "target_scale": float(net.target_scale),
    }


def save_artifact(
    directory: str | os.PathLike[str],
    net: LstmNet,
    *,
    hyper_params: HyperParams,
    horizon: int,
    dt_s: float,
    name: str,
    dataset: Mapping[str, Any],
    metrics: Mapping[str, Any],
) -> Path:
    """Write the weights and the card into ``directory`` (created); returns the card's path."""
    from safetensors.torch import save_file

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    weights = out / WEIGHTS_FILE
    tensors = {k: v.detach().contiguous().clone() for k, v in net.state_dict().items()}
    save_file(tensors, str(weights), metadata={"format": FORMAT})
    card = {
        "format": FORMAT,
        "name": name,
        "hyper_parameters": dataclasses.asdict(hyper_params),
        "features": list(hyper_params.feature_columns),
        "horizon": horizon,
        "dt_s": dt_s,
        "normalisation": _normalisation(net),
        "dataset": dict(dataset),
        "metrics": dict(metrics),
        "versions": _versions(),
        "weights": {
            "file": WEIGHTS_FILE,
            "sha256": _sha256(weights),
            "tensors": {k: list(v.shape) for k, v in tensors.items()},
        },
    }
    path = out / CARD_FILE
    tmp = out / f".{CARD_FILE}.tmp-{os.getpid()}"
    tmp.write_text(json.dumps(card, indent=2, allow_nan=True) + "\n", encoding="utf-8")
    tmp.replace(path)
    return path


def _read_card(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ArtifactError(f"{path.parent}: no model card ({CARD_FILE})")
    try:
        card = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ArtifactError(f"{path}: not UTF-8 text") from None
    except json.JSONDecodeError as error:
        raise ArtifactError(f"{path}: not valid JSON ({error.msg} at line {error.lineno})") from None
    except RecursionError:
        raise ArtifactError(f"{path}: not valid JSON (nested too deeply)") from None
    if not isinstance(card, dict):
        raise ArtifactError(f"{path}: the card must be a JSON object")
    if card.get("format") != FORMAT:
        raise ArtifactError(f"{path}: format is {card.get('format')!r}, expected {FORMAT!r}")
    for key in _CARD_KEYS:
        if key not in card:
            raise ArtifactError(f"{path}: missing key '{key}'")
    return card


def load_artifact(directory: str | os.PathLike[str]) -> Artifact:
    """Load and validate an artifact directory (see the module doc); raises ArtifactError."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    root = Path(directory)
    card_path = root / CARD_FILE
    card = _read_card(card_path)
    hp_data = card["hyper_parameters"]
    if not isinstance(hp_data, dict):
        raise ArtifactError(f"{card_path}: hyper_parameters must be an object")
    fields = {f.name for f in dataclasses.fields(HyperParams)}
    unknown = sorted(set(hp_data) - fields)
    if unknown:
        raise ArtifactError(f"{card_path}: hyper_parameters: unknown key '{unknown[0]}'")
    try:
        hp = HyperParams(**hp_data)
    except (TypeError, ValueError) as error:
        raise ArtifactError(f"{card_path}: hyper_parameters: {error}") from None
    if card["features"] != list(hp.feature_columns):
        raise ArtifactError(
            f"{card_path}: features {card['features']} are not the hyper-parameters' set {hp.features!r}"
        )
    if not isinstance(card.get("name", ""), str):
        raise ArtifactError(f"{card_path}: name must be a string, got {card['name']!r}")
    horizon = card["horizon"]
    if isinstance(horizon, bool) or not isinstance(horizon, int) or not 1 <= horizon <= MAX_HORIZON:
        # bounded before the net is built: a huge horizon would allocate gigabytes
        raise ArtifactError(f"{card_path}: horizon must be an integer in 1..{MAX_HORIZON}, got {horizon!r}")
    dt_s = card["dt_s"]
    if isinstance(dt_s, bool) or not isinstance(dt_s, int | float) or not 0 < dt_s <= MAX_DT_S:
        raise ArtifactError(f"{card_path}: dt_s must be a number in (0, {MAX_DT_S:g}] s, got {dt_s!r}")
    weights_card = card["weights"]
    if not isinstance(weights_card, dict) or not isinstance(weights_card.get("sha256"), str):
        raise ArtifactError(f"{card_path}: weights must be an object with a sha256")
    weights = root / WEIGHTS_FILE
    if not weights.is_file():
        raise ArtifactError(f"{root}: no weights file ({WEIGHTS_FILE})")
    if _sha256(weights) != weights_card["sha256"]:
        raise ArtifactError(
            f"{weights}: sha256 differs from the card's (the weights are corrupted or belong to another card)"
        )
    try:
        tensors = load_file(str(weights))
    except (SafetensorError, OSError, ValueError) as error:
        raise ArtifactError(f"{weights}: not a safetensors file ({error})") from None
    net = make_net(hp, horizon=horizon)
    expected = net.state_dict()
    missing = sorted(set(expected) - set(tensors))
    extra = sorted(set(tensors) - set(expected))
    if missing or extra:
        parts = []
        if missing:
            parts.append("missing " + ", ".join(missing))
        if extra:
            parts.append("unexpected " + ", ".join(extra))
        raise ArtifactError(f"{weights}: tensors do not match the card's model: {'; '.join(parts)}")
    for key, tensor in expected.items():
        if tuple(tensors[key].shape) != tuple(tensor.shape):
            raise ArtifactError(
                f"{weights}: tensor '{key}' has shape {tuple(tensors[key].shape)}, "
                f"the card's model needs {tuple(tensor.shape)}"
            )
        if tensors[key].dtype != tensor.dtype:
            raise ArtifactError(f"{weights}: tensor '{key}' is {tensors[key].dtype}, expected {tensor.dtype}")
    for key, tensor in tensors.items():
        if not bool(torch.isfinite(tensor).all()):  # a NaN weight forecasts NaN for every window
            raise ArtifactError(f"{weights}: tensor '{key}' holds a NaN or an infinity")
    if not bool((tensors["feature_std"] > 0).all()) or not float(tensors["target_scale"]) > 0:
        raise ArtifactError(f"{weights}: the normalisation's scales must be > 0")
    net.load_state_dict(tensors, strict=True)
    net.eval()
    if _normalisation(net) != card["normalisation"]:
        raise ArtifactError(f"{card_path}: normalisation differs from the weights' buffers")
    return Artifact(net, card)
