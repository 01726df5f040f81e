"""Benchmark: the default `quav train` wall time, forecast latency and held-out skill; prints one JSON
object.

    python benchmarks/predictor.py [--data FILE ...] [--heldout FILE ...] [--seeds K] [--budget-s S]
                                   [--skip-train] [--report report.json] [--iter N] [--keep DIR]

Without ``--data`` it trains on a synthetic dataset (`predictor_service.synthetic`: 10 flights of 60 s
at 50 Hz). ``train_wall_s`` is the wall time of
``quav train`` with its defaults (and ``--budget-s`` if given). Forecast latencies are measured on one
thread with ``Predictor.forecast``: for the trained model (``forecast_ms_*``) and for the largest model
within docs/design.md §8's bounds (hidden 64, 2 layers, lookback 100, 7 features: ``largest_*``), at batch 1
(one vehicle) and batch 100. With ``--skip-train`` only the largest model is measured and the headline
``forecast_ms_*`` keys report it. ``--keep DIR`` keeps the training run (artifact, report, plots) there.
With ``--report``, ``forecast_ms_*`` measure the model beside that report.

Held-out skill (issue 19): ``heldout_rmse_ratio_to_persistence`` is the PSO-LSTM's test RMSE on the
held-out split (pooled over every horizon step) over persistence's, the mean over the evaluation seeds;
``heldout_rmse_ratio_to_persistence_last_step`` the same at the last horizon step (below 1 beats
persistence); ``heldout_rmse_ratio_to_persistence_by_model`` gives every model's. They come from the
training run (``--seeds K`` seeds, ``--heldout FILE`` the fixed held-out set), or, with ``--report``, from
a `quav train` report.json already written (e.g. the 5-seed evaluation of the shipped model's data; no
training then).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np


def _latencies_ms(predictor: Any, *, batch: int, iterations: int) -> list[float]:
    rng = np.random.default_rng(0)
    x = rng.random((batch, predictor.lookback, len(predictor.features))).astype(np.float32)
    for _ in range(20):
        predictor.forecast(x)
    samples = []
    for _ in range(iterations):
        start = time.perf_counter_ns()
        predictor.forecast(x)
        samples.append((time.perf_counter_ns() - start) / 1e6)
    return samples


def _measure(directory: Path, *, iterations: int) -> dict[str, float]:
    from predictor_service.predictor import Predictor

    predictor = Predictor.load(directory)
    one = _latencies_ms(predictor, batch=1, iterations=iterations)
    hundred = _latencies_ms(predictor, batch=100, iterations=max(20, iterations // 10))
    return {
        "ms_p50": float(np.percentile(one, 50)),
        "ms_p99": float(np.percentile(one, 99)),
        "batch100_ms_p50": float(np.percentile(hundred, 50)),
        "lookback": predictor.lookback,
        "features": len(predictor.features),
        "hidden_size": predictor.card["hyper_parameters"]["hidden_size"],
        "num_layers": predictor.card["hyper_parameters"]["num_layers"],
    }


def _largest(directory: Path) -> Path:
    import torch

    from predictor_service.artifacts import save_artifact
    from predictor_service.model import HyperParams, make_net

    hp = HyperParams(hidden_size=64, num_layers=2, lookback=100, features="err_vel")
    net = make_net(hp, horizon=50, generator=torch.Generator().manual_seed(0))
    save_artifact(
        directory, net, hyper_params=hp, horizon=50, dt_s=0.02, name="largest", dataset={}, metrics={}
    )
    return directory


def heldout_ratios(report: dict[str, Any]) -> dict[str, Any]:
    """The held-out split's RMSE ratios to persistence (mean over the report's seeds)."""
    evaluation = report.get("evaluation", {}).get("held-out")
    if evaluation is None:
        return {
            "heldout_rmse_ratio_to_persistence": None,
            "heldout_rmse_ratio_to_persistence_last_step": None,
        }
    models = evaluation["models"]
    return {
        "heldout_rmse_ratio_to_persistence": models["pso-lstm"]["rmse_ratio_to_persistence"]["mean"],
        "heldout_rmse_ratio_to_persistence_last_step": models["pso-lstm"][
            "rmse_ratio_to_persistence_last_step"
        ]["mean"],
        "heldout_rmse_ratio_to_persistence_by_model": {
            name: {
                "pooled": m["rmse_ratio_to_persistence"]["mean"],
                "last_step": m["rmse_ratio_to_persistence_last_step"]["mean"],
            }
            for name, m in models.items()
        },
        "heldout_seeds": evaluation["seeds"],
    }


def main(
    *,
    data: list[str],
    budget_s: float | None,
    skip_train: bool,
    iterations: int,
    keep: str | None = None,
    heldout: list[str] | None = None,
    seeds: int = 1,
    report_path: str | None = None,
) -> dict[str, Any]:
    import torch

    from predictor_service import train
    from predictor_service.synthetic import write_synthetic_dataset

    torch.set_num_threads(1)
    result: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        largest = _measure(_largest(root / "largest"), iterations=iterations)
        result.update({f"largest_{k}": v for k, v in largest.items()})
        if report_path is not None:
            result.update(heldout_ratios(json.loads(Path(report_path).read_text())))
            result["heldout_from"] = str(report_path)
            beside = Path(report_path).parent  # the model `quav train` wrote beside its report
            measured = _measure(beside, iterations=iterations) if (beside / "card.json").exists() else largest
            result.update({f"forecast_{k}": v for k, v in measured.items()})
        elif not skip_train:
            run_dir = Path(keep) if keep else root / "run"
            files = data or [
                str(write_synthetic_dataset(root / "synthetic.csv", flights=10, duration_s=60.0))
            ]
            config = train.TrainConfig(
                data=tuple(files), heldout=tuple(heldout or ()), seeds=seeds, out=str(run_dir),
                progress=False, **({} if budget_s is None else {"budget_s": budget_s}),
            )  # fmt: skip
            start = time.monotonic()
            code = train.main(config)
            result["train_wall_s"] = time.monotonic() - start
            result["train_exit_code"] = code
            result["train_budget_s"] = config.budget_s
            result["train_dataset"] = "given" if data else "synthetic (10 flights x 60 s)"
            trained = _measure(run_dir, iterations=iterations)
            result.update({f"forecast_{k}": v for k, v in trained.items()})
            report = json.loads((run_dir / "report.json").read_text())
            paper = report["splits"][0]["models"]
            result["test_rmse_paper_split"] = {m["name"]: m["test"]["rmse"] for m in paper}
            result.update(heldout_ratios(report))
            result["weights_bytes"] = (run_dir / "model.safetensors").stat().st_size
        elif skip_train:
            result.update({f"forecast_{k}": v for k, v in largest.items()})
    result["machine"] = {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
    }
    return result


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", action="append", default=[], metavar="FILE")
    parser.add_argument(
        "--heldout", action="append", default=[], metavar="FILE", help="the fixed held-out set"
    )
    parser.add_argument(
        "--seeds", type=int, default=1, metavar="K", help="evaluation seeds of the training run"
    )
    parser.add_argument(
        "--report", default=None, metavar="FILE", help="held-out ratios from this report.json"
    )
    parser.add_argument("--budget-s", type=float, default=None)
    parser.add_argument("--skip-train", action="store_true")
    parser.add_argument("--iter", dest="iterations", type=int, default=1000)
    parser.add_argument("--keep", metavar="DIR", default=None, help="keep the training run in DIR")
    ns = parser.parse_args()
    print(
        json.dumps(
            main(
                data=ns.data,
                budget_s=ns.budget_s,
                skip_train=ns.skip_train,
                iterations=ns.iterations,
                keep=ns.keep,
                heldout=ns.heldout,
                seeds=ns.seeds,
                report_path=ns.report,
            )
        )
    )
