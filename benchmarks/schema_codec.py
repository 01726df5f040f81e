"""Benchmark: telemetry payload encode/decode and CSV recording throughput; prints one JSON object.

    python benchmarks/schema_codec.py [--iter N] [--rows N]

``json_loads_us_median`` (plain ``json.loads`` of the same payload) is the floor that decoding adds its
checks to, for comparing machines.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from quav_sitl.contracts import schema
from quav_sitl.contracts.recording import CsvRecordingWriter


def _telemetry(seq: int) -> schema.Telemetry:
    t_us = seq * 20_000
    return schema.Telemetry(
        vehicle=1,
        run_id=42,
        seq=seq,
        t_s=t_us / 1e6,
        t_us=t_us,
        pos_enu_m=(1.234567, -0.5, 10.0 + seq / 7),
        vel_enu_mps=(0.1, 0.2, -0.3),
        ref_enu_m=(1.2, -0.5, 10.0),
        err_enu_m=(0.034567, 0.0, seq / 7),
        err_norm_m=0.0345 + seq / 7,
        euler_rad=(0.01, -0.02, 1.5707963),
        euler_cmd_rad=(0.011, -0.019, 1.5707963),
        u1_n=14.715,
        u2_nm=(0.001, -0.002, 0.0003),
        mass_hat_kg=1.49,
        d_hat_f_n=(0.1, -0.05, 0.2),
        sigma1=(0.01, 0.02, 0.03),
        sigma2=(0.1, 0.2, 0.3),
        motor_cmd=(0.51, 0.49, 0.5, 0.52),
        armed=True,
        mode="offboard",
        state_source="estimate",
    )


def _median_us(call: Callable[[], Any], *, iterations: int, batch: int = 50) -> float:
    """The median over batches of the mean time per call, in µs."""
    samples = []
    for _ in range(max(1, iterations // batch)):
        start = time.perf_counter_ns()
        for _ in range(batch):
            call()
        samples.append((time.perf_counter_ns() - start) / batch / 1e3)
    return statistics.median(samples)


def main(*, iterations: int = 20_000, rows: int = 20_000) -> dict[str, Any]:
    """Run the benchmark and return its results (also printed by the script)."""
    record = _telemetry(3)
    payload = schema.encode(record)
    assert schema.decode(payload) == record
    encode_us = _median_us(lambda: schema.encode(record), iterations=iterations)
    decode_us = _median_us(lambda: schema.decode(payload), iterations=iterations)
    loads_us = _median_us(lambda: json.loads(payload), iterations=iterations)
    records = [_telemetry(seq) for seq in range(rows)]
    with tempfile.TemporaryDirectory() as directory:
        path = Path(directory) / "telemetry.csv"
        start = time.perf_counter()
        with CsvRecordingWriter(path, schema.columns(schema.Telemetry), metadata={"run_id": 42}) as writer:
            for item in records:
                writer.write_row(schema.flatten(item))
        elapsed_s = time.perf_counter() - start
    return {
        "telemetry_encode_us_median": round(encode_us, 2),
        "telemetry_decode_us_median": round(decode_us, 2),
        "json_loads_us_median": round(loads_us, 2),
        "telemetry_payload_bytes": len(payload),
        "csv_rows_per_s": round(rows / elapsed_s),
        "python": f"{platform.python_implementation()} {platform.python_version()}",
        "machine": f"{platform.platform()} ({platform.processor() or platform.machine()})",
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iter", type=int, default=20_000, help="encode/decode calls per measurement")
    parser.add_argument("--rows", type=int, default=20_000, help="telemetry rows written to the CSV")
    args = parser.parse_args()
    print(json.dumps(main(iterations=args.iter, rows=args.rows)))
