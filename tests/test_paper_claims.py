"""`quav paper`'s claims.md (firmware_bridge/harness/claims.py) and the hand-over between its two steps
(quav_sitl/tools/paper.py): the closed-loop step's recording reaches the prediction step, whose metrics
decide the PSO-LSTM claim."""

from __future__ import annotations

import argparse
import json
import sys
import types
from pathlib import Path

import pytest

from firmware_bridge.harness.claims import Claim, Verdict, markdown, prediction_claim, tracking_claims
from firmware_bridge.harness.simulate import SimResult, simulate
from quav_sitl.tools import paper
from quav_sitl.tools.options import add_common_arguments


def _metrics(pso: float, lstm: float, *, pso_mae: float | None = None) -> dict[str, dict[str, float]]:
    def row(rmse: float, mae: float | None = None) -> dict[str, float]:
        return {"rmse": rmse, "mae": rmse if mae is None else mae, "mape": 100 * rmse}

    return {"pso-lstm": row(pso, pso_mae), "lstm": row(lstm), "persistence": row(0.001), "linear": row(0.002)}


def test_the_prediction_claim_follows_the_test_metrics() -> None:
    assert prediction_claim(_metrics(0.010, 0.020)).verdict is Verdict.HOLDS
    assert prediction_claim(_metrics(0.030, 0.020)).verdict is Verdict.DOES_NOT_HOLD
    assert prediction_claim(_metrics(0.030, 0.020, pso_mae=0.010)).verdict is Verdict.PARTLY
    assert prediction_claim(None).verdict is Verdict.NOT_RUN
    measured = prediction_claim(_metrics(0.010, 0.020)).measured
    assert "PSO-LSTM 10 mm, LSTM 20 mm" in measured
    assert "persistence 1 mm, linear 2 mm (persistence and linear beat PSO-LSTM)" in measured


def test_claims_md_keeps_its_table_whole() -> None:
    """A '|' inside a cell (|m̃|, |Θ − Θ_d|) must not split the row."""
    claim = Claim("c", "case", "Fig. 1", "|m̃| 0.1 kg", Verdict.HOLDS, "rule")
    rows = [line for line in markdown([claim], []).splitlines() if line.startswith("| c ")]
    assert rows == ["| c | case | Fig. 1 | \\|m̃\\| 0.1 kg | **holds** | rule |"]


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_common_arguments(parser, zenoh=False)
    paper.add_arguments(parser)
    return parser.parse_args(argv)


@pytest.fixture
def fake_prediction(monkeypatch: pytest.MonkeyPatch) -> list[tuple[Path, Path, int, bool]]:
    """A stand-in for predictor_service.paper_prediction that records its calls and writes fig17–21."""
    calls: list[tuple[Path, Path, int, bool]] = []

    def run_paper_prediction(
        recording: Path, out_dir: Path, *, seed: int = 0, quick: bool = False
    ) -> dict[str, dict[str, float]]:
        calls.append((recording, out_dir, seed, quick))
        assert SimResult.load(recording).metadata["scenario"] == "paper-time-varying"
        for n in range(17, 22):
            (out_dir / f"fig{n}.png").write_bytes(b"png")
        return _metrics(0.010, 0.020)

    module = types.ModuleType(paper.PREDICTION_STEP)
    module.run_paper_prediction = run_paper_prediction  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, paper.PREDICTION_STEP, module)
    return calls


def test_quav_paper_hands_the_smc_flight_to_the_prediction_step(tmp_path, fake_prediction) -> None:
    out = tmp_path / "paper"
    code = paper.run(_args("--out", str(out), "--scenarios", "paper-time-varying", "--controllers", "smc",
                           "--duration", "1", "--no-theory", "--quick", "--prediction-seed", "3"))  # fmt: skip
    assert code == 0
    assert fake_prediction == [(out / "paper-time-varying_smc.npz", out, 3, True)]
    text = (out / "claims.md").read_text(encoding="utf-8")
    assert "| PSO-LSTM predicts the position error better than LSTM" in text
    assert "PSO-LSTM 10 mm, LSTM 20 mm" in text and "**holds** |" in text
    assert "Flights shorter than the paper's 60 s: paper-time-varying (1.0 s)" in text
    verdicts = {c["claim"]: c["verdict"] for c in json.loads((out / "claims.json").read_text())["claims"]}
    assert verdicts["the attitude tracks its command accurately"] == "not run"  # 1 s: nothing after 5 s


def test_without_the_paper_flight_the_prediction_is_not_run_and_says_why(tmp_path, fake_prediction) -> None:
    out = tmp_path / "paper"
    code = paper.run(_args("--out", str(out), "--scenarios", "paper-constant", "--controllers", "pid",
                           "--duration", "0.2", "--no-theory"))  # fmt: skip
    assert code == 0
    assert fake_prediction == []
    text = (out / "claims.md").read_text(encoding="utf-8")
    assert "needs the paper-time-varying flight of the SMC" in text
    assert "the prediction step did not run | **not run**" in text


@pytest.mark.slow
def test_the_paper_claims_measured_on_the_paper_flights() -> None:
    """The verdicts `quav paper` reports for the SMC with the paper's gains (60 s, eqs. 60–63): the error
    jumps at each mass step and the attitude tracks; tracking is precise only between the steps (peaks
    of 24–29 cm); σ1 does not reach zero under eq. 62's time-varying force; m̂ settles 17 % high at
    0.9 kg."""
    runs = {s: {"smc": simulate(s, controller="smc")} for s in ("paper-time-varying", "paper-constant")}
    claims = tracking_claims(runs)
    verdict = {(c.claim, c.case.split()[0]): c.verdict for c in claims}
    for case in ("time-varying", "constant"):
        assert verdict[("the error jumps at each mass step, every 20 s", case)] is Verdict.HOLDS
        assert verdict[("the attitude tracks its command accurately", case)] is Verdict.HOLDS
        assert verdict[("precise position tracking", case)] is Verdict.PARTLY
        assert verdict[("m̂ estimates the mass through each step", case)] is Verdict.PARTLY
    sigma = "σ1 converges to zero while d̃_F and m̃ stay bounded and do not converge"
    assert verdict[(sigma, "time-varying")] is Verdict.PARTLY


@pytest.mark.slow
def test_quav_paper_quick_writes_figs_17_to_21_and_every_claim(tmp_path) -> None:
    """The real prediction step on the real paper flight, tiny budgets."""
    pytest.importorskip("torch")
    out = tmp_path / "paper"
    code = paper.run(_args("--out", str(out), "--scenarios", "paper-time-varying", "--controllers", "smc",
                           "--no-theory", "--quick"))  # fmt: skip
    assert code == 0
    for n in range(17, 22):
        assert (out / f"fig{n}.png").stat().st_size > 1000
    assert (out / "prediction_metrics.md").is_file()
    claims = json.loads((out / "claims.json").read_text(encoding="utf-8"))["claims"]
    pso = next(c for c in claims if c["claim"].startswith("PSO-LSTM"))
    assert pso["verdict"] in ("holds", "partly", "does not hold")
    assert all(c["verdict"] != "not run" for c in claims)
