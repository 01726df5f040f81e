"""Scale-out over zenoh (issue 22 item 3, docs/scale-out.md): two stacks, two meshed routers, one subscriber.

Two routers, A (`quav router --zenoh-listen A`) and B (`quav router --zenoh-listen B --zenoh-connect A`,
meshed with A), and two stacks without routers of their own on instances that do not clash: one joins A
(`quav up --no-router --zenoh-connect A --instance i`), the other B. Each stack's predictor serves its own
vehicles (`--vehicles`, from `--predictor-vehicles own`). This test's one session, on router A, hears every
vehicle's forecasts and alerts and finds nothing lost or doubled: each stack's predictor logs how many
forecasts it published and every alert, and exactly those arrive, each forecast once; each vehicle's
forecasts follow its 50 Hz telemetry to the end of its flight.

The routers are the test's, not a stack's: a stack stops its own router when its flights end, and the
other stack's samples then have nowhere to go (seen here: the last 0.4 s of the second stack's forecasts
lost when the first stack, which owned router A, ended first). docs/scale-out.md says so.
"""

from __future__ import annotations

import itertools
import json
import random
import re
import socket
import subprocess
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

import orjson
import pytest
import samples

from quav_sitl.tools import zenoh_io
from quav_sitl.tools.zenoh_io import ZenohOptions

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "quav_sitl.tools.cli"]
VEHICLES_PER_STACK = 2
DURATION_S = 14.0  # sim seconds each vehicle flies, at real time
TELEMETRY_DT_US = 20_000  # 50 Hz
# the predictor's last line, and each alert it publishes (predictor_service/service.py)
_PUBLISHED_RE = re.compile(r"^\[predictor\] .*predictor stopped after .*?; (\d+) forecasts in ", re.M)
_ALERT_RE = re.compile(r"^\[predictor\] .*vehicle (\d+): (warning|critical|clear) at t=(\d+\.\d\d) s: ", re.M)


def _plant_port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _free_instances(count: int, *, taken: set[int]) -> int:
    """The first of ``count`` instances whose plant ports (4560 + i) are free, away from the low instances
    other tests use."""
    rng = random.Random()
    for _ in range(200):
        first = rng.randrange(100, 250 - count)
        block = set(range(first, first + count))
        if not block & taken and all(_plant_port_free(4560 + i) for i in block):
            return first
    pytest.fail(f"no {count} consecutive instances with free plant ports")


def _ramp_scenario(tmp_path: Path) -> Path:
    """`alert-ramp` made short: the lateral force starts at 2 s and passes the vehicle's authority at
    about 8 s, so that every vehicle's predictor alerts within a 14 s flight."""
    text = (ROOT / "quav_sitl" / "data" / "scenarios" / "alert-ramp.toml").read_text()
    for old, new in (('name = "alert-ramp"', 'name = "scale-out-ramp"'), ("duration_s = 60.0", f"duration_s = {DURATION_S}"),
                     ("start_s = 10.0", "start_s = 2.0"), ("stop_s = 40.0", "stop_s = 12.0"),
                     ("rate_per_s = [0.6, 0.0, 0.0]", "rate_per_s = [2.0, 0.0, 0.0]")):  # fmt: skip
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "scale-out-ramp.toml"
    path.write_text(text)
    return path


def _summary(times: list[int]) -> str:
    """A vehicle's forecasts: how many, over which sample times, and the gaps between them."""
    if not times:
        return "none"
    ordered = sorted(times)
    gaps = Counter(b - a for a, b in itertools.pairwise(ordered) if b - a != TELEMETRY_DT_US)
    return f"{len(times)} from t={ordered[0] / 1e6:.2f} s to t={ordered[-1] / 1e6:.2f} s, other steps (us) {dict(gaps)}"


def _up(argv: list[str], log: Path) -> subprocess.Popen[bytes]:
    with log.open("wb") as out:
        return subprocess.Popen([*CLI, "up", *argv], stdout=out, stderr=subprocess.STDOUT)


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_two_stacks_on_two_meshed_routers_reach_one_subscriber_with_nothing_lost(tmp_path: Path) -> None:
    router_a = f"tcp/127.0.0.1:{samples.free_port()}"
    router_b = f"tcp/127.0.0.1:{samples.free_port()}"
    first = _free_instances(VEHICLES_PER_STACK, taken=set())
    second = _free_instances(VEHICLES_PER_STACK, taken=set(range(first, first + VEHICLES_PER_STACK)))
    vehicles = {
        "one": [first + k + 1 for k in range(VEHICLES_PER_STACK)],
        "two": [second + k + 1 for k in range(VEHICLES_PER_STACK)],
    }
    scenario = _ramp_scenario(tmp_path)
    common = ["--vehicles", str(VEHICLES_PER_STACK), "--scenario", str(scenario), "--speed", "1.0",
              "--duration", str(DURATION_S), "--no-gcs", "--ready-timeout", "60"]  # fmt: skip
    logs = {name: tmp_path / f"{name}.log" for name in ("a", "b", "one", "two")}
    procs: dict[str, subprocess.Popen[bytes]] = {}
    forecasts: dict[int, list[int]] = defaultdict(list)
    alerts: list[tuple[int, str, str]] = []
    try:
        # B first: a router retries its mesh links in the background until the other listens
        for name, argv in (("b", ["--zenoh-listen", router_b, "--zenoh-connect", router_a]),
                           ("a", ["--zenoh-listen", router_a])):  # fmt: skip
            with logs[name].open("wb") as out:
                procs[name] = subprocess.Popen(
                    [*CLI, "router", *argv, "--max-runtime", "110"], stdout=out, stderr=subprocess.STDOUT
                )
        with (
            zenoh_io.open_session(ZenohOptions(connect=(router_a,))) as session,
            zenoh_io.open_session(ZenohOptions(connect=(router_b,))) as probe,
        ):
            assert session.wait_open(timeout_s=30.0), f"router A never accepted:\n{logs['a'].read_text()}"
            sub = zenoh_io.declare_subscriber_channels(
                session, ["quav/*/forecast", "quav/*/alerts"], capacity=65536
            )
            # the mesh is up (and our subscription known on B) once a token declared on B is seen on A
            assert probe.wait_open(timeout_s=30.0), f"router B never accepted:\n{logs['b'].read_text()}"
            token = zenoh_io.declare_liveliness_token(probe, "quav/mesh/alive/probe")
            samples.wait_until(
                lambda: "quav/mesh/alive/probe" in zenoh_io.alive_keys(session, timeout_s=0.5),
                "router B's token on router A (the mesh)", 30.0,
            )  # fmt: skip
            token.undeclare()
            for stack, instance, router in (("one", first, router_a), ("two", second, router_b)):
                argv = [*common, "--instance", str(instance), "--no-router", "--zenoh-connect", router]
                procs[stack] = _up(argv, logs[stack])
            deadline = time.monotonic() + 100.0
            stopped = False
            while time.monotonic() < deadline:
                # once both stacks have stopped, read on until nothing more comes for a second
                stopped = stopped or all(procs[s].poll() is not None for s in ("one", "two"))
                sample = sub.recv(timeout_s=1.0 if stopped else 0.1)
                if sample is None:
                    if stopped:
                        break
                    continue
                key = str(sample.key_expr)
                payload = orjson.loads(sample.payload.to_bytes())
                if key.endswith("/forecast"):
                    forecasts[payload["vehicle"]].append(payload["t_us"])
                else:
                    alerts.append((payload["vehicle"], payload["level"], f"{payload['t_s']:.2f}"))
            assert stopped, "the stacks did not stop within 100 s"
            assert sub.dropped == 0, "this test's own queue overflowed"
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.terminate()
        for proc in procs.values():
            try:
                proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    text = {stack: logs[stack].read_text() for stack in ("one", "two")}
    for stack in ("one", "two"):
        assert procs[stack].returncode == 0, f"stack {stack}:\n{text[stack][-4000:]}"
    # every vehicle of both stacks was forecast and alerted, through one session on router A
    assert sorted(forecasts) == sorted(vehicles["one"] + vehicles["two"]), sorted(forecasts)
    assert {v for v, _, _ in alerts} == set(forecasts), alerts
    for stack in ("one", "two"):
        published = [int(n) for n in _PUBLISHED_RE.findall(text[stack])]
        assert len(published) == 1, text[stack][-4000:]  # one predictor per stack
        heard = sum(len(forecasts[v]) for v in vehicles[stack])
        assert heard == published[0], (
            f"stack {stack}: {heard} forecasts heard, {published[0]} published; heard: "
            + "; ".join(f"vehicle {v}: {_summary(forecasts[v])}" for v in vehicles[stack])
        )
        logged = sorted((int(v), level, t) for v, level, t in _ALERT_RE.findall(text[stack]))
        assert sorted(a for a in alerts if a[0] in vehicles[stack]) == logged
    print(  # the figures, with -s
        "scale-out:", {v: len(t) for v, t in sorted(forecasts.items())}, "forecasts;", len(alerts), "alerts"
    )
    for vehicle, times in forecasts.items():
        # each forecast once (two predictors serving every vehicle would send each twice) ...
        assert len(set(times)) == len(times), f"vehicle {vehicle}: {len(times) - len(set(times))} duplicates"
        # ... and one for each 50 Hz telemetry sample, from the first (a full window) to the last. A gap
        # here is no loss (heard == published above): a predictor that falls behind forecasts only each
        # vehicle's newest sample (seen at load 6.6 on 2 cores: 14 of 638 steps longer than 20 ms)
        steps = Counter(b - a for a, b in itertools.pairwise(sorted(times)))
        assert steps[TELEMETRY_DT_US] >= 0.9 * (len(times) - 1), (
            f"vehicle {vehicle}: steps {steps.most_common(5)}"
        )
        assert max(times) >= (DURATION_S - 0.1) * 1e6, f"vehicle {vehicle}: {_summary(times)}"


def _acl_router_files(tmp_path: Path) -> tuple[Path, Path]:
    """Router A and router B of a mesh under access control (docs/scale-out.md, "Access control"):
    each the example's router (examples/zenoh/acl/router.json5, its users and roles) plus a subject for
    the other router, which may forward every key the stack uses. B connects to A and authenticates as
    the user ``bridge``; A accepted the link and presents no user name to B, so B knows A by its zenoh id."""
    acl = ROOT / "examples" / "zenoh" / "acl"
    users = tmp_path / "users.txt"
    users.write_text((acl / "users.txt").read_text() + "bridge:bridge-example-password\n")
    text = (
        (acl / "router.json5").read_text().replace('"examples/zenoh/acl/users.txt"', json.dumps(str(users)))
    )
    rules = ", ".join(json.dumps(r) for r in re.findall(r'\{ id: "([^"]+)", permission', text))
    a_zid = "a1a1a1a1a1a1a1a1a1a1a1a1a1a1a1a1"
    files = []
    for name, own, subject in (
        ("a", f'id: "{a_zid}",\n  ', '{ id: "router", usernames: ["bridge"] },'),
        ("b", "", f'{{ id: "router", zids: ["{a_zid}"] }},'),
    ):
        body = text.replace("subjects: [\n", f"subjects: [\n      {subject}\n", 1).replace(
            "policies: [\n",
            f'policies: [\n      {{ id: "the other router forwards", subjects: ["router"], rules: [{rules}] }},\n',
            1,
        )
        if name == "b":
            body = body.replace(
                f"dictionary_file: {json.dumps(str(users))},",
                f'dictionary_file: {json.dumps(str(users))},\n        user: "bridge", password: "bridge-example-password",',
            )
        body = body.replace("{\n  transport:", "{\n  " + own + "transport:", 1)
        path = tmp_path / f"router-{name}.json5"
        path.write_text(body)
        files.append(path)
    return files[0], files[1]


def test_two_routers_under_access_control_mesh_and_keep_each_role_to_its_keys(tmp_path: Path) -> None:
    """Both routers enforce the example's roles for their own clients, and forward to each other: a
    controller's telemetry on B reaches a predictor on A, whose forecasts reach an observer on B; an
    observer on A still hears no telemetry, and liveliness crosses the mesh."""
    file_a, file_b = _acl_router_files(tmp_path)
    router_a = f"tcp/127.0.0.1:{samples.free_port()}"
    router_b = f"tcp/127.0.0.1:{samples.free_port()}"
    acl = ROOT / "examples" / "zenoh" / "acl"
    procs = [
        subprocess.Popen([*CLI, "router", "--zenoh-config", str(file_a), "--zenoh-listen", router_a,
                          "--max-runtime", "60"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
        subprocess.Popen([*CLI, "router", "--zenoh-config", str(file_b), "--zenoh-listen", router_b,
                          "--zenoh-connect", router_a, "--max-runtime", "60"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
    ]  # fmt: skip

    def client(role: str, router: str) -> zenoh_io.ZenohSession:
        return zenoh_io.open_session(ZenohOptions(connect=(router,), config_file=str(acl / f"{role}.json5")))

    try:
        with (
            client("controller", router_b) as controller,
            client("predictor", router_a) as predictor,
            client("observer", router_b) as observer_b,
            client("observer", router_a) as observer_a,
        ):
            for name, s in (("controller", controller), ("predictor", predictor), ("observers", observer_b),
                            ("observers", observer_a)):  # fmt: skip
                assert s.wait_open(timeout_s=30.0), f"the {name} could not join"
            telemetry_at_a = zenoh_io.declare_subscriber_channel(predictor, "quav/*/telemetry")
            denied_at_a = zenoh_io.declare_subscriber_channel(observer_a, "quav/*/telemetry")
            forecasts_at_b = zenoh_io.declare_subscriber_channel(observer_b, "quav/*/forecast")
            zenoh_io.declare_liveliness_token(controller, zenoh_io.alive_key(7, "controller"))
            telemetry = zenoh_io.declare_publisher(controller, zenoh_io.telemetry_key(7))
            forecast = zenoh_io.declare_publisher(predictor, zenoh_io.forecast_key(7))
            heard: dict[str, int] = Counter()

            def both_ways() -> bool:
                telemetry.put(b"telemetry")
                forecast.put(b"forecast")
                time.sleep(0.02)
                heard["telemetry"] += len(telemetry_at_a.drain())
                heard["forecast"] += len(forecasts_at_b.drain())
                return heard["telemetry"] > 0 and heard["forecast"] > 0

            samples.wait_until(both_ways, "telemetry B → A and forecasts A → B", 20.0)
            assert zenoh_io.alive_keys(predictor, timeout_s=1.0) == ["quav/7/alive/controller"]
            assert denied_at_a.drain() == []  # the observer's role still has no telemetry
    finally:
        for proc in procs:
            proc.terminate()
        for proc in procs:
            proc.wait(timeout=10.0)
