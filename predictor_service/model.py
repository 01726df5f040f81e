"""The forecasting model: ``torch.nn.LSTM`` (eqs. 12–17) and a linear head over the next H samples.

`LstmNet` maps raw input windows ``(B, L, F)`` (feature 0 is the target, ‖P − P_d‖) to forecasts
``(B, H)`` in metres. The normalisation is part of the module, as buffers computed from the training
part only: inputs are standardised per feature, and the head predicts the change from the last observed
target in units of the target's training standard deviation (a residual on persistence, so an untrained
head forecasts persistence). With ``HyperParams.highway``, a linear autoregressive highway on the
window's targets is added to the head (LSTNet-style; see `LstmNet`). `train_lstm` is the pure training
loop (Adam on the MSE, gradient clipping, a seeded ``torch.Generator`` for the initial weights and a
seeded NumPy generator for the batches); a training time limit needs a clock passed in.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
import torch
from torch import nn

from predictor_service.data import FEATURE_SETS, WindowSet

__all__ = [
    "BOUNDS",
    "HyperParams",
    "LstmNet",
    "TrainResult",
    "fit_highway",
    "make_net",
    "predict",
    "train_lstm",
]

# docs/design.md §8's search bounds (inclusive); learning rate and epochs are this module's choice.
BOUNDS: Mapping[str, tuple[float, float]] = MappingProxyType(
    {
        "hidden_size": (8, 64),
        "num_layers": (1, 2),
        "lookback": (10, 100),
        "learning_rate": (1e-4, 3e-2),
        "epochs": (1, 100),
    }
)


@dataclass(frozen=True)
class HyperParams:
    """The LSTM's hyper-parameters. The defaults are the "plain LSTM" baseline.

    An epoch is ``windows_per_epoch`` windows drawn at random without replacement (all of them when
    there are fewer), so the cost of an epoch does not grow with the dataset.
    """

    hidden_size: int = 32
    num_layers: int = 1
    lookback: int = 50
    learning_rate: float = 1e-3
    epochs: int = 10
    features: str = "err_norm"
    batch_size: int = 64
    windows_per_epoch: int = 2048
    # a linear autoregressive highway over the lookback window's targets, added to the head (see LstmNet);
    # False (the paper's plain LSTM, and every card written before the field existed) has none
    highway: bool = False

    def __post_init__(self) -> None:
        for name, (low, high) in BOUNDS.items():
            value = getattr(self, name)
            if name == "learning_rate":
                if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                    raise ValueError(f"{name} must be a finite number, got {value!r}")
            elif isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"{name} must be an integer, got {value!r}")
            if not low <= value <= high:
                raise ValueError(f"{name} must be in [{low:g}, {high:g}], got {value!r}")
        if self.features not in FEATURE_SETS:
            raise ValueError(f"features must be one of {', '.join(FEATURE_SETS)}, got {self.features!r}")
        if self.batch_size < 1 or self.windows_per_epoch < 1:
            raise ValueError("batch_size and windows_per_epoch must be >= 1")
        if not isinstance(self.highway, bool):
            raise ValueError(f"highway must be true or false, got {self.highway!r}")

    @property
    def feature_columns(self) -> tuple[str, ...]:
        return FEATURE_SETS[self.features]


class LstmNet(nn.Module):
    """Standardise → LSTM (eqs. 12–17) → linear head on the last hidden state → last target + Δ.

    With ``ar_order`` p > 0, Δ also has a linear autoregressive "highway" (LSTNet-style): a linear map of
    the last p standardised target samples (with a bias) added to the head's output, so the net holds
    the linear AR fit as a special case. `train_lstm` sets it to the least-squares fit and keeps it
    fixed, and starts the head at zero: training starts from the linear fit and the LSTM learns what
    the linear fit misses.
    """

    def __init__(
        self, *, n_features: int, hidden_size: int, num_layers: int, horizon: int, ar_order: int = 0
    ) -> None:
        super().__init__()
        # nn.LSTM computes, per layer and step, with [h_{t-1}, x_t] the concatenated input:
        #   f_t = σ(W_f·[h_{t-1}, x_t] + b_f)            (eq. 12)  forget gate
        #   i_t = σ(W_i·[h_{t-1}, x_t] + b_i)            (eq. 13)  input gate
        #   c̃_t = tanh(W_c·[h_{t-1}, x_t] + b_c)         (eq. 14)  candidate
        #   c_t = f_t ⊙ c_{t-1} + i_t ⊙ c̃_t               (eq. 15)  cell state
        #   o_t = σ(W_o·[h_{t-1}, x_t] + b_o)            (eq. 16)  output gate
        #   h_t = o_t ⊙ tanh(c_t)                         (eq. 17)  hidden state
        self.lstm = nn.LSTM(n_features, hidden_size, num_layers=num_layers, batch_first=True)
        self.head = nn.Linear(hidden_size, horizon)
        self.ar_order = ar_order
        self.highway = nn.Linear(ar_order, horizon) if ar_order > 0 else None
        self.register_buffer("feature_mean", torch.zeros(n_features))
        self.register_buffer("feature_std", torch.ones(n_features))
        self.register_buffer("target_scale", torch.ones(()))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        last = x[:, -1, 0:1]
        z = (x - self.feature_mean) / self.feature_std
        out, _ = self.lstm(z)
        delta = self.head(out[:, -1, :])
        if self.highway is not None:
            delta = delta + self.highway(z[:, -self.ar_order :, 0])
        return last + delta * self.target_scale

    def set_normalisation(self, mean: np.ndarray, std: np.ndarray, target_scale: float) -> None:
        with torch.no_grad():
            self.feature_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
            self.feature_std.copy_(torch.as_tensor(std, dtype=torch.float32))
            self.target_scale.fill_(float(target_scale))


def make_net(hp: HyperParams, *, horizon: int, generator: torch.Generator | None = None) -> LstmNet:
    """A fresh net; with a generator, its initial weights are U(−1/√n, 1/√n) drawn from it."""
    net = LstmNet(
        n_features=len(hp.feature_columns),
        hidden_size=hp.hidden_size,
        num_layers=hp.num_layers,
        horizon=horizon,
        ar_order=hp.lookback if hp.highway else 0,
    )
    if generator is not None:
        with torch.no_grad():
            for name, param in net.named_parameters():
                fan = hp.hidden_size if name.startswith("lstm") else param.shape[-1]
                bound = 1.0 / math.sqrt(fan)
                param.copy_(torch.rand(param.shape, generator=generator) * 2 * bound - bound)
    return net


def _normalisation(windows: WindowSet) -> tuple[np.ndarray, np.ndarray, float]:
    """Per-feature mean and std, and the target's std, over the rows the windows were built from."""
    feats = windows.features.astype(np.float64)
    mean = feats.mean(axis=0)
    std = feats.std(axis=0)
    std = np.where(std > 1e-9, std, 1.0)
    scale = float(np.std(windows.target))
    return mean, std, scale if scale > 1e-9 else 1.0


def fit_highway(net: LstmNet, windows: WindowSet, *, ridge: float = 1e-6) -> None:
    """Set the highway to the least-squares fit of the change ``(y[t+h] − y[t]) / target_scale`` on the
    last ``ar_order`` standardised targets and a bias, over ``windows`` (the training windows; a tiny
    ridge keeps it well posed): the linear AR baseline's fit, in the net's units."""
    if net.highway is None:
        raise ValueError("the net has no highway (ar_order = 0)")
    p = net.ar_order
    mean, std = float(net.feature_mean[0]), float(net.feature_std[0])
    lags = (windows.target[windows.input_rows()[:, -p:]] - mean) / std
    change = (windows.y() - windows.target[windows.origins][:, None]) / float(net.target_scale)
    a = np.concatenate([lags, np.ones((len(lags), 1))], axis=1)
    coef = np.linalg.solve(a.T @ a + ridge * len(a) * np.eye(p + 1), a.T @ change)
    with torch.no_grad():
        net.highway.weight.copy_(torch.as_tensor(coef[:-1].T, dtype=torch.float32))
        net.highway.bias.copy_(torch.as_tensor(coef[-1], dtype=torch.float32))


@dataclass(frozen=True, eq=False)
class TrainResult:
    net: LstmNet
    hyper_params: HyperParams
    horizon: int
    losses: tuple[float, ...]  # mean training loss (normalised MSE) per epoch
    truncated: bool  # stopped by the time limit before its epochs were done


def train_lstm(
    windows: WindowSet,
    hp: HyperParams,
    *,
    seed: int,
    time_limit_s: float | None = None,
    clock: Callable[[], float] | None = None,
    deadline: float | None = None,
) -> TrainResult:
    """Train a fresh net on ``windows`` (built with ``hp``'s lookback and features).

    ``time_limit_s`` (this training's wall time) and ``deadline`` (a time on ``clock``: a run's safety
    stop) truncate it, checked between batches; neither is checked without a clock."""
    if windows.lookback != hp.lookback or windows.feature_names != hp.feature_columns:
        raise ValueError(
            "the windows were built with another lookback or feature set than the hyper-parameters"
        )
    if len(windows) == 0:
        raise ValueError(f"no training windows (lookback {hp.lookback}, horizon {windows.horizon})")
    generator = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    net = make_net(hp, horizon=windows.horizon, generator=generator)
    mean, std, scale = _normalisation(windows)
    net.set_normalisation(mean, std, scale)
    if hp.highway:  # start as the linear AR fit, held fixed; the LSTM learns what it misses
        fit_highway(net, windows)
        net.highway.requires_grad_(False)
        with torch.no_grad():
            net.head.weight.zero_()
            net.head.bias.zero_()
    trained = [p for p in net.parameters() if p.requires_grad]
    optimiser = torch.optim.Adam(trained, lr=hp.learning_rate)
    start = clock() if clock is not None else 0.0
    losses: list[float] = []
    truncated = False
    net.train()

    def out_of_time() -> bool:
        if clock is None:
            return False
        now = clock()
        return (time_limit_s is not None and now - start > time_limit_s) or (
            deadline is not None and now >= deadline
        )

    for _ in range(hp.epochs):
        n = min(len(windows), hp.windows_per_epoch)
        picked = rng.permutation(len(windows))[:n]
        total = 0.0
        done = 0
        for b in range(0, n, hp.batch_size):
            if b > 0 and out_of_time():
                break
            index = picked[b : b + hp.batch_size]
            x = torch.from_numpy(windows.x(index))
            y = torch.from_numpy(windows.y(index).astype(np.float32))
            loss = torch.mean(((net(x) - y) / net.target_scale) ** 2)
            optimiser.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(trained, 1.0)
            optimiser.step()
            total += float(loss.detach()) * len(index)
            done += len(index)
        losses.append(total / done)
        if out_of_time():
            truncated = len(losses) < hp.epochs or done < n
            break
    net.eval()
    return TrainResult(net, hp, windows.horizon, tuple(losses), truncated)


def predict(net: LstmNet, x: np.ndarray, *, batch_size: int = 4096) -> np.ndarray:
    """Forecasts ``(N, H)`` float64 for raw windows ``(N, L, F)``, in batches, without gradients."""
    net.eval()
    out = []
    with torch.inference_mode():
        for b in range(0, len(x), batch_size):
            out.append(net(torch.from_numpy(np.ascontiguousarray(x[b : b + batch_size], dtype=np.float32))))
    if not out:
        return np.zeros((0, net.head.out_features))
    return torch.cat(out).numpy().astype(np.float64)
