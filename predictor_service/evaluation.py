"""`quav train`'s evaluation (issue 19 item 3): metrics per horizon step, and the test metrics of every
model over the evaluation seeds (mean and std), pooled and per step, with the skill
1 − RMSE_h / RMSE_h,persistence and the RMSE over persistence's (pooled and at the last step)."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["MODEL_NAMES", "evaluation", "per_step", "targets"]

MODEL_NAMES = ("persistence", "linear-ar", "ridge", "lstm-default", "pso-lstm", "random-lstm")


def per_step(y_true: np.ndarray, y_pred: np.ndarray, *, scale: float, floor: float) -> dict[str, list]:
    """MAE, RMSE, MAPE and MASE at each horizon step (columns), as `metrics` pools them."""
    err = np.abs(y_pred - y_true)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(err == 0, 0.0, err / np.maximum(np.abs(y_true), floor))
    mae = err.mean(axis=0)
    return {
        "mae_by_step": mae.tolist(),  # (eq. 64) per step
        "rmse_by_step": np.sqrt(np.mean(err**2, axis=0)).tolist(),  # (eq. 66) per step
        "mape_by_step": (100.0 * ratio.mean(axis=0)).tolist(),  # (eq. 65) per step, guarded
        "mase_by_step": (mae / scale if scale > 0 else np.full_like(mae, np.nan)).tolist(),
    }


def evaluation(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Per split and model: test metrics pooled and per step, mean and std over the seeds; the skill."""
    out: dict[str, Any] = {}
    for k, split in enumerate(runs[0]["splits"]):
        models: dict[str, Any] = {}
        pers = np.array([
            next(m for m in r["splits"][k]["models"] if m["name"] == "persistence")["test"]["rmse_by_step"]
            for r in runs
        ])  # fmt: skip
        pers_pooled = np.array([
            next(m for m in r["splits"][k]["models"] if m["name"] == "persistence")["test"]["rmse"]
            for r in runs
        ])  # fmt: skip
        for name in MODEL_NAMES:
            tests = [next(m for m in r["splits"][k]["models"] if m["name"] == name)["test"] for r in runs]
            entry: dict[str, Any] = {}
            for metric in ("mae", "rmse", "mape", "mase"):
                pooled = np.array([t[metric] for t in tests], dtype=np.float64)
                by_step = np.array([t[f"{metric}_by_step"] for t in tests], dtype=np.float64)
                entry[metric] = {"mean": float(pooled.mean()), "std": float(pooled.std())}
                entry[f"{metric}_by_step"] = {"mean": by_step.mean(axis=0), "std": by_step.std(axis=0)}
            rmse = np.array([t["rmse"] for t in tests])
            rmse_step = np.array([t["rmse_by_step"] for t in tests])
            ratio = rmse / pers_pooled
            entry["rmse_ratio_to_persistence"] = {"mean": float(ratio.mean()), "std": float(ratio.std())}
            last = rmse_step[:, -1] / pers[:, -1]
            entry["rmse_ratio_to_persistence_last_step"] = {
                "mean": float(last.mean()),
                "std": float(last.std()),
            }
            skill = 1.0 - rmse_step / pers
            entry["skill_by_step"] = {"mean": skill.mean(axis=0), "std": skill.std(axis=0)}
            models[name] = entry
        out[split["name"]] = {"description": split["description"], "seeds": len(runs), "models": models}
    return out


def targets(split_reports: list[dict[str, Any]]) -> dict[str, dict[str, bool]]:
    """The issue's targets per split: PSO-LSTM's test RMSE below each baseline's."""
    targets: dict[str, dict[str, bool]] = {}
    for entry in split_reports:
        test_rmse = {m["name"]: m["test"]["rmse"] for m in entry["models"]}
        checks = {
            f"pso-lstm < {name}": bool(test_rmse["pso-lstm"] < test_rmse[name])
            for name in ("persistence", "linear-ar", "ridge", "lstm-default")
        }
        checks["pso-lstm < random-lstm (reported, not a target)"] = bool(
            test_rmse["pso-lstm"] < test_rmse["random-lstm"]
        )
        targets[entry["name"]] = checks
    return targets
