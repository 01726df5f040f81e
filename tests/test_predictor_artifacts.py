"""Artifacts: save → load → forecast is identical; corrupted or mismatched artifacts fail with exact messages."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from predictor_service.artifacts import ArtifactError, load_artifact, save_artifact
from predictor_service.data import Series, WindowSet
from predictor_service.model import HyperParams, predict, train_lstm
from predictor_service.predictor import Predictor

torch.set_num_threads(1)
HP = HyperParams(hidden_size=8, num_layers=2, lookback=12, epochs=2, windows_per_epoch=64, features="err")


@pytest.fixture(scope="module")
def trained() -> tuple:
    rng = np.random.default_rng(0)
    y = np.abs(np.sin(np.arange(300) * 0.05)) + rng.normal(0, 0.01, 300)
    cols = {
        "err_norm_m": y,
        "err_enu_m_0": y * 0.6,
        "err_enu_m_1": y * 0.8,
        "err_enu_m_2": rng.normal(0, 0.01, 300),
    }
    windows = WindowSet.build([Series((1, 1, 0), cols)], features=HP.feature_columns, lookback=12, horizon=6)
    return train_lstm(windows, HP, seed=0), windows


@pytest.fixture
def artifact(tmp_path: Path, trained: tuple) -> Path:
    result, _ = trained
    save_artifact(
        tmp_path / "model", result.net, hyper_params=HP, horizon=6, dt_s=0.02, name="pso-lstm",
        dataset={"files": ["x.csv"], "sha256": "00"}, metrics={"test": {"rmse": 0.1}},
    )  # fmt: skip
    return tmp_path / "model"


def test_save_load_forecast_identical(artifact: Path, trained: tuple) -> None:
    result, windows = trained
    x = windows.x()[:50]
    expected = np.maximum(predict(result.net, x), 0.0)  # forecasts are clipped at 0: the target is a norm
    predictor = Predictor.load(artifact)
    assert (predictor.lookback, predictor.features, predictor.horizon, predictor.dt_s) == (
        12, HP.feature_columns, 6, 0.02,
    )  # fmt: skip
    np.testing.assert_array_equal(predictor.forecast(x), expected)
    np.testing.assert_array_equal(predictor.forecast(x[:1]), expected[:1])
    card = json.loads((artifact / "card.json").read_text())
    assert card["hyper_parameters"]["hidden_size"] == 8 and card["dataset"]["sha256"] == "00"
    assert set(card["versions"]) == {"quav", "torch", "numpy", "safetensors", "python"}
    assert (artifact / "model.safetensors").stat().st_size < 1_000_000


def test_a_highway_model_saves_loads_and_forecasts_identically(tmp_path: Path, trained: tuple) -> None:
    _, windows = trained
    hp = HyperParams(hidden_size=8, lookback=12, epochs=1, windows_per_epoch=64, features="err", highway=True)
    result = train_lstm(windows, hp, seed=0)
    save_artifact(
        tmp_path / "hw", result.net, hyper_params=hp, horizon=6, dt_s=0.02, name="pso-lstm", dataset={},
        metrics={},
    )  # fmt: skip
    card = json.loads((tmp_path / "hw" / "card.json").read_text())
    assert card["hyper_parameters"]["highway"] is True
    assert card["weights"]["tensors"]["highway.weight"] == [6, 12]
    x = windows.x()[:40]
    predictor = Predictor.load(tmp_path / "hw")
    assert predictor.lookback == 12 and predictor.net.ar_order == 12
    np.testing.assert_array_equal(predictor.forecast(x), predict(result.net, x))


def test_a_card_from_before_the_highway_loads_as_before(artifact: Path, trained: tuple) -> None:
    """Cards written before ``highway`` existed have no such key: no highway, the same forecasts."""
    _edit_card(artifact, lambda c: c["hyper_parameters"].pop("highway"))
    loaded = load_artifact(artifact)
    assert loaded.net.highway is None and loaded.hyper_params.highway is False
    result, windows = trained
    x = windows.x()[:20]
    np.testing.assert_array_equal(predict(loaded.net, x), predict(result.net, x))


def test_a_card_claiming_a_highway_its_weights_lack(artifact: Path) -> None:
    _edit_card(artifact, lambda c: c["hyper_parameters"].__setitem__("highway", True))
    with pytest.raises(ArtifactError) as info:
        load_artifact(artifact)
    assert str(info.value) == (
        f"{artifact / 'model.safetensors'}: tensors do not match the card's model: missing highway.bias, "
        "highway.weight"
    )


def test_forecast_rejects_bad_windows(artifact: Path) -> None:
    predictor = Predictor.load(artifact)
    with pytest.raises(ValueError) as info:
        predictor.forecast(np.zeros((2, 11, 4)))
    assert str(info.value) == "windows must have shape ('B', 12, 4), got (2, 11, 4)"
    with pytest.raises(ValueError) as info:
        predictor.forecast(np.full((1, 12, 4), np.nan))
    assert str(info.value) == "windows must be finite (no NaN or inf)"


def _edit_card(path: Path, edit) -> None:
    card = json.loads((path / "card.json").read_text())
    edit(card)
    (path / "card.json").write_text(json.dumps(card))


def _match_weights_hash(path: Path) -> None:
    import hashlib

    digest = hashlib.sha256((path / "model.safetensors").read_bytes()).hexdigest()
    _edit_card(path, lambda c: c["weights"].__setitem__("sha256", digest))


def test_missing_card(tmp_path: Path) -> None:
    with pytest.raises(ArtifactError) as info:
        load_artifact(tmp_path)
    assert str(info.value) == f"{tmp_path}: no model card (card.json)"


def test_card_not_json(artifact: Path) -> None:
    (artifact / "card.json").write_text("{ nope")
    with pytest.raises(ArtifactError) as info:
        load_artifact(artifact)
    assert (
        str(info.value)
        == f"{artifact / 'card.json'}: not valid JSON (Expecting property name enclosed in double quotes at line 1)"
    )


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda c: c.__setitem__("format", "other/9"), "format is 'other/9', expected 'quav.predictor/1'"),
        (lambda c: c.pop("horizon"), "missing key 'horizon'"),
        (
            lambda c: c["hyper_parameters"].__setitem__("lookback", 500),
            "hyper_parameters: lookback must be in [10, 100], got 500",
        ),
        (
            lambda c: c["hyper_parameters"].__setitem__("dropout", 0.1),
            "hyper_parameters: unknown key 'dropout'",
        ),
        (
            lambda c: c["hyper_parameters"].__setitem__("highway", "yes"),
            "hyper_parameters: highway must be true or false, got 'yes'",
        ),
        (
            lambda c: c.__setitem__("features", ["err_norm_m"]),
            "features ['err_norm_m'] are not the hyper-parameters' set 'err'",
        ),
        (lambda c: c.__setitem__("horizon", 0), "horizon must be an integer in 1..10000, got 0"),
        (lambda c: c.__setitem__("dt_s", -1), "dt_s must be a number in (0, 3600] s, got -1"),
        (
            lambda c: c["normalisation"].__setitem__("target_scale", 9.0),
            "normalisation differs from the weights' buffers",
        ),
    ],
)
def test_bad_card(artifact: Path, edit, message: str) -> None:
    _edit_card(artifact, edit)
    with pytest.raises(ArtifactError) as info:
        load_artifact(artifact)
    assert str(info.value) == f"{artifact / 'card.json'}: {message}"


def test_corrupted_weights(artifact: Path) -> None:
    weights = artifact / "model.safetensors"
    raw = bytearray(weights.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    weights.write_bytes(bytes(raw))
    with pytest.raises(ArtifactError) as info:
        load_artifact(artifact)
    assert (
        str(info.value)
        == f"{weights}: sha256 differs from the card's (the weights are corrupted or belong to another card)"
    )


def test_truncated_weights_with_a_matching_hash(artifact: Path) -> None:
    weights = artifact / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:40])
    _match_weights_hash(artifact)
    with pytest.raises(ArtifactError) as info:
        load_artifact(artifact)
    assert str(info.value).startswith(f"{weights}: not a safetensors file (")


def test_missing_weights(artifact: Path) -> None:
    (artifact / "model.safetensors").unlink()
    with pytest.raises(ArtifactError) as info:
        load_artifact(artifact)
    assert str(info.value) == f"{artifact}: no weights file (model.safetensors)"


def test_weights_of_another_model(artifact: Path, tmp_path: Path, trained: tuple) -> None:
    other_hp = HyperParams(
        hidden_size=16, num_layers=2, lookback=12, epochs=1, windows_per_epoch=32, features="err"
    )
    _, windows = trained
    other = train_lstm(windows, other_hp, seed=0)
    save_artifact(
        tmp_path / "other",
        other.net,
        hyper_params=other_hp,
        horizon=6,
        dt_s=0.02,
        name="x",
        dataset={},
        metrics={},
    )
    shutil.copy(tmp_path / "other" / "model.safetensors", artifact / "model.safetensors")
    _match_weights_hash(artifact)
    with pytest.raises(ArtifactError) as info:
        load_artifact(artifact)
    assert str(info.value) == (
        f"{artifact / 'model.safetensors'}: tensor 'lstm.weight_ih_l0' has shape (64, 4), the card's model needs (32, 4)"
    )
    one_layer = HyperParams(
        hidden_size=8, num_layers=1, lookback=12, epochs=1, windows_per_epoch=32, features="err"
    )
    net = train_lstm(windows, one_layer, seed=0).net
    save_artifact(
        tmp_path / "one", net, hyper_params=one_layer, horizon=6, dt_s=0.02, name="x", dataset={}, metrics={}
    )
    shutil.copy(tmp_path / "one" / "model.safetensors", artifact / "model.safetensors")
    _match_weights_hash(artifact)
    with pytest.raises(ArtifactError) as info:
        load_artifact(artifact)
    assert str(info.value) == (
        f"{artifact / 'model.safetensors'}: tensors do not match the card's model: missing lstm.bias_hh_l1, "
        "lstm.bias_ih_l1, lstm.weight_hh_l1, lstm.weight_ih_l1"
    )


def test_the_default_model_ships_small_and_forecasts_out_of_the_box() -> None:
    """Issue 7 item 6: a fresh install forecasts with the packaged model (well under 1 MB)."""
    import numpy as np

    from predictor_service.predictor import default_model_dir

    folder = default_model_dir()
    size = sum(p.stat().st_size for p in folder.iterdir())
    assert size < 1_000_000
    predictor = Predictor.load_default()
    assert (predictor.horizon, predictor.dt_s) == (75, 0.02)  # 1.5 s at 50 Hz (models/default/README.md)
    windows = np.zeros((3, predictor.lookback, len(predictor.features)), dtype=np.float32)
    windows[:, :, 0] = 0.05  # a steady 5 cm error
    out = predictor.forecast(windows)
    assert out.shape == (3, 75) and np.all(np.isfinite(out))
    assert np.allclose(out[0], out[1])  # batched: the same window gives the same forecast
