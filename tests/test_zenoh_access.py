"""Zenoh access control, switched on from the config file (issue 10, deliverable 4; SECURITY.md).

`examples/zenoh/acl/` holds a router config (user-password authentication plus zenoh 1.x
`access_control` with `default_permission: "deny"`) and one TOML file per role. `quav router --config
examples/zenoh/acl/router.toml` turns it on; each client takes its role's TOML (its `[zenoh]` table names
the role's credentials file) through the same `build_config` as every `quav` process. Here a real router
runs that example on a free loopback port: the controller's telemetry reaches the predictor; the
observer (a read-only role: forecasts and alerts) can neither publish telemetry nor subscribe to it; a
client without credentials cannot connect; `quav up`'s own identity sees liveliness tokens only. With the
router's config off, everything reaches everyone.
"""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import samples

from quav_sitl.contracts import schema
from quav_sitl.contracts.recording import read_csv_recording
from quav_sitl.tools import zenoh_io
from quav_sitl.tools.options import build_config
from quav_sitl.tools.recorder import RecordConfig

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "zenoh" / "acl"
WAIT_S = 30.0
ROUNDS = 20


_free_port = samples.free_port


def _wait_until(condition: Callable[[], bool], what: str, timeout_s: float = WAIT_S) -> None:
    samples.wait_until(condition, what, timeout_s)


@pytest.fixture
def in_root(monkeypatch: pytest.MonkeyPatch) -> None:
    """The example's paths are relative to the repository root, as the README's commands run."""
    monkeypatch.chdir(ROOT)


def _router(tmp_path: Path, *, access_control: bool) -> Iterator[str]:
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    argv = [sys.executable, "-m", "quav_sitl.tools.cli", "router", "--zenoh-listen", endpoint]
    if access_control:
        argv += ["--config", str(EXAMPLE / "router.toml")]
    with open(tmp_path / "router.err", "wb") as err:
        router = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=err, cwd=ROOT)
    try:

        def listening() -> bool:
            assert router.poll() is None, (tmp_path / "router.err").read_text()
            with socket.socket() as s:
                return s.connect_ex(("127.0.0.1", port)) == 0

        _wait_until(listening, "the router to listen")
        yield endpoint
    finally:
        router.terminate()
        try:
            assert router.wait(timeout=10) == 0
        finally:
            if router.poll() is None:
                router.kill()
                router.wait()


@pytest.fixture
def acl_router(tmp_path: Path, in_root: None) -> Iterator[str]:
    yield from _router(tmp_path, access_control=True)


@pytest.fixture
def open_router(tmp_path: Path, in_root: None) -> Iterator[str]:
    yield from _router(tmp_path, access_control=False)


def _options(role: str | None, endpoint: str) -> zenoh_io.ZenohOptions:
    """A client's zenoh options as a `quav` process builds them: ``--config <role>.toml`` (None: no
    config file) and ``--zenoh-connect endpoint``."""
    config = None if role is None else str(EXAMPLE / f"{role}.toml")
    args = argparse.Namespace(config=config, overrides=[], zenoh_connect=[endpoint])
    return build_config(RecordConfig, args).zenoh


def _exchange(endpoint: str, roles: dict[str, str | None], *, acl: bool) -> dict[str, list[bytes]]:
    """The controller and the observer each publish ROUNDS telemetry samples and the predictor one alert
    a round; returns what the predictor's and the observer's subscribers received, by subscriber, once
    everything that ``acl`` (the router's access control on or off) lets through has arrived."""
    sessions = {name: zenoh_io.open_session(_options(role, endpoint)) for name, role in roles.items()}
    try:
        for name, session in sessions.items():
            assert session.wait_open(timeout_s=WAIT_S), f"{name} could not connect"
        predictor_hears = zenoh_io.declare_subscriber_channel(sessions["predictor"], "quav/*/telemetry")
        observer_hears = zenoh_io.declare_subscriber_channel(sessions["observer"], "quav/*/telemetry")
        observer_alerts = zenoh_io.declare_subscriber_channel(sessions["observer"], "quav/*/alerts")
        controller = zenoh_io.declare_publisher(sessions["controller"], zenoh_io.telemetry_key(1))
        observer = zenoh_io.declare_publisher(sessions["observer"], zenoh_io.telemetry_key(1))
        alerts = zenoh_io.declare_publisher(sessions["predictor"], zenoh_io.alerts_key(1))
        got: dict[str, list[bytes]] = {"predictor": [], "observer": [], "observer alerts": []}

        def take() -> None:
            for name, sub in (("predictor", predictor_hears), ("observer", observer_hears),
                              ("observer alerts", observer_alerts)):  # fmt: skip
                got[name] += [sample.payload.to_bytes() for sample in sub.drain()]

        # readiness: the subscriptions have reached the router once the controller's warm-up arrives
        def ready() -> bool:
            controller.put(b"warm-up")
            alerts.put(b"warm-up")
            time.sleep(0.02)  # (the poll interval of this wait)
            take()
            return b"warm-up" in got["predictor"] and b"warm-up" in got["observer alerts"]

        _wait_until(ready, "the predictor's subscription to reach the router")
        for k in range(ROUNDS):
            observer.put(f"observer {k}".encode())
            controller.put(f"controller {k}".encode())
            alerts.put(f"alert {k}".encode())
            time.sleep(0.01)  # deliberate: the pace of the rounds, not a wait
        last = f"controller {ROUNDS - 1}".encode()
        _wait_until(lambda: take() or last in got["predictor"], "the controller's last sample")
        # a sentinel alert, sent once the controller's last sample has passed the router: a controller
        # sample the router let through to the observer went down the observer's link before it
        alerts.put(b"sentinel")

        def delivered() -> bool:
            take()
            want = [
                (got["observer alerts"].count(b"sentinel"), 1),
                (len(_of(got["observer"], "observer ")), ROUNDS),
            ]
            if not acl:  # and what access control would deny
                want += [
                    (len(_of(got["predictor"], "observer ")), ROUNDS),
                    (len(_of(got["observer"], "controller ")), ROUNDS),
                ]
            return all(n >= expected for n, expected in want)

        _wait_until(delivered, "the sentinel alert and the observer's samples")
        # liveliness (readiness in `quav up`): the controller's token, as the predictor and observer see it
        zenoh_io.declare_liveliness_token(sessions["controller"], zenoh_io.alive_key(1, "controller"))
        alive = {"predictor": [], "observer": []}

        def seen() -> bool:
            alive["predictor"] = zenoh_io.alive_keys(sessions["predictor"], timeout_s=0.5)
            return bool(alive["predictor"])

        _wait_until(seen, "the controller's liveliness token")
        alive["observer"] = zenoh_io.alive_keys(sessions["observer"], timeout_s=0.5)
        got["alive"] = [key.encode() for key in alive["predictor"]]
        got["observer alive"] = [key.encode() for key in alive["observer"]]
        return got
    finally:
        for session in sessions.values():
            session.close()


def _of(got: list[bytes], who: str) -> list[bytes]:
    return [payload for payload in got if payload.startswith(who.encode())]


ROLES = {"controller": "controller", "predictor": "predictor", "observer": "observer"}


def test_access_control_lets_each_role_through_only_what_it_needs(acl_router: str) -> None:
    got = _exchange(acl_router, ROLES, acl=True)
    assert len(_of(got["predictor"], "controller ")) == ROUNDS  # allowed: controller → predictor
    assert _of(got["predictor"], "observer ") == []  # denied: the observer's publication
    # denied: the observer's subscription to telemetry (it hears only its own samples, which zenoh
    # delivers inside its session without the router)
    assert _of(got["observer"], "controller ") == [] and len(_of(got["observer"], "observer ")) == ROUNDS
    assert len(_of(got["observer alerts"], "alert ")) == ROUNDS  # allowed: its own role (alerts)
    assert got["alive"] == [b"quav/1/alive/controller"]  # the stack's liveliness passes
    assert got["observer alive"] == []  # not to the observer


def test_access_control_refuses_a_client_without_credentials(acl_router: str) -> None:
    with zenoh_io.open_session(_options(None, acl_router)) as anonymous:
        assert not anonymous.wait_open(timeout_s=2.0)  # still retrying in the background: refused
    with zenoh_io.open_session(_options("observer", acl_router)) as observer:
        assert observer.wait_open(timeout_s=WAIT_S)  # the same router takes a client with them


def test_without_the_router_config_everything_reaches_everyone(open_router: str) -> None:
    got = _exchange(open_router, {name: None for name in ROLES}, acl=False)
    assert len(_of(got["predictor"], "controller ")) == ROUNDS
    assert len(_of(got["predictor"], "observer ")) == ROUNDS
    assert len(_of(got["observer"], "controller ")) == ROUNDS
    assert len(_of(got["observer alerts"], "alert ")) == ROUNDS
    assert got["alive"] == got["observer alive"] == [b"quav/1/alive/controller"]


def test_clients_and_router_switch_together(open_router: str) -> None:
    # zenoh 1.10: a client that sends credentials cannot join a router that has no authentication
    with zenoh_io.open_session(_options("controller", open_router)) as controller:
        assert not controller.wait_open(timeout_s=2.0)


def test_the_up_identity_sees_liveliness_tokens_and_no_telemetry(acl_router: str) -> None:
    """`up.json5`, `quav up`'s own session: the controllers' liveliness tokens (its readiness check)."""
    up = zenoh_io.ZenohOptions(connect=(acl_router,), config_file=str(EXAMPLE / "up.json5"))
    with (
        zenoh_io.open_session(up) as session,
        zenoh_io.open_session(_options("controller", acl_router)) as controller,
        zenoh_io.open_session(_options("predictor", acl_router)) as predictor,
    ):
        for name, s in (("up", session), ("controller", controller), ("predictor", predictor)):
            assert s.wait_open(timeout_s=WAIT_S), f"{name} could not connect"
        up_hears = zenoh_io.declare_subscriber_channel(session, "quav/*/telemetry")
        predictor_hears = zenoh_io.declare_subscriber_channel(predictor, "quav/*/telemetry")
        zenoh_io.declare_liveliness_token(controller, zenoh_io.alive_key(1, "controller"))
        publisher = zenoh_io.declare_publisher(controller, zenoh_io.telemetry_key(1))
        _wait_until(lambda: zenoh_io.alive_keys(session, timeout_s=0.5) != [], "the controller's token")
        assert zenoh_io.alive_keys(session, timeout_s=0.5) == ["quav/1/alive/controller"]
        heard: list[bytes] = []

        def predictor_heard_the_last() -> bool:
            publisher.put(b"sample")
            time.sleep(0.02)  # (the poll interval of this wait)
            heard.extend(sample.payload.to_bytes() for sample in predictor_hears.drain())
            return len(heard) >= ROUNDS

        _wait_until(predictor_heard_the_last, f"{ROUNDS} samples at the predictor")
        assert up_hears.drain() == []  # denied: quav up subscribes to nothing


def test_the_router_keeps_loopback_when_the_config_table_names_no_listen_endpoint(
    in_root: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    from quav_sitl.tools import router

    started: list[router.RouterConfig] = []
    monkeypatch.setattr(router, "main", lambda config: started.append(config) or 0)
    assert router.run(argparse.Namespace(config=str(EXAMPLE / "router.toml"), overrides=[])) == 0
    # the TOML's [zenoh] table names only the config file, which names no listen endpoint: loopback,
    # not zenoh's own default for a router (tcp/[::]:7447, every interface)
    assert started[0].listen == ("tcp/127.0.0.1:7447",)
    assert started[0].config_file == "examples/zenoh/acl/router.json5"


def test_a_quav_process_joins_with_its_role_file(acl_router: str, tmp_path: Path) -> None:
    """`quav record --config examples/zenoh/acl/recorder.toml` records the controller's telemetry."""
    out = tmp_path / "rec"
    argv = [sys.executable, "-m", "quav_sitl.tools.cli", "record", "--config", str(EXAMPLE / "recorder.toml"),
            "--zenoh-connect", acl_router, "--out-dir", str(out), "--max-samples", "20"]  # fmt: skip
    with open(tmp_path / "record.err", "wb") as err:
        recorder = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=err, cwd=ROOT)
    try:
        with zenoh_io.open_session(_options("controller", acl_router)) as session:
            assert session.wait_open(timeout_s=WAIT_S)
            publisher = zenoh_io.declare_publisher(session, zenoh_io.telemetry_key(1))
            k = 0

            def recorded() -> bool:
                nonlocal k
                assert recorder.poll() in (None, 0), (tmp_path / "record.err").read_text()
                payload = schema.encode(_telemetry(k))
                publisher.put(payload)
                k += 1
                time.sleep(0.01)  # (the poll interval of this wait: one sample a poll)
                return recorder.poll() == 0

            _wait_until(recorded, "quav record to take 20 samples")
    finally:
        if recorder.poll() is None:
            recorder.kill()
        recorder.wait(timeout=10)
    rec = read_csv_recording(out / "v1-run5.csv")
    assert len(rec) == 20 and rec.metadata["writer"] == "quav record"


def _telemetry(k: int) -> schema.Telemetry:
    t_us = 20_000 * k
    return schema.Telemetry(
        vehicle=1, run_id=5, seq=k, t_s=t_us / 1e6, t_us=t_us, pos_enu_m=(0.0, 0.0, 2.0),
        vel_enu_mps=(0.0, 0.0, 0.0), ref_enu_m=(0.0, 0.0, 2.0), err_enu_m=(0.0, 0.0, 0.0), err_norm_m=0.0,
        euler_rad=(0.0, 0.0, 0.0), euler_cmd_rad=(0.0, 0.0, 0.0), u1_n=34.3, u2_nm=(0.0, 0.0, 0.0),
        mass_hat_kg=3.5, d_hat_f_n=(0.0, 0.0, 0.0), sigma1=None, sigma2=None,
        motor_cmd=(0.5, 0.5, 0.5, 0.5), armed=True, mode="AUTO.LOITER", state_source="estimate",
    )  # fmt: skip
