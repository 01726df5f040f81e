"""zenoh_io and quav router against real zenoh sessions and processes, on loopback only.

Every session disables multicast scouting (build_config always does) and uses an explicit endpoint on a
free port; only the test of the defaults uses 7447, as `quav router` does. Waits are conditions with monotonic deadlines, never fixed sleeps.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import samples
import zenoh

from quav_sitl.tools import router
from quav_sitl.tools.zenoh_io import (
    ZenohOptions,
    alerts_key,
    alive_key,
    alive_keys,
    build_config,
    declare_liveliness_token,
    declare_publisher,
    declare_subscriber_channel,
    forecast_key,
    open_session,
    telemetry_key,
    truth_key,
    vehicle_from_key,
)

REPO = Path(__file__).resolve().parents[1]


# -- helpers and fixtures -------------------------------------------------------------------------


free_port = samples.free_port


def port_of(endpoint: str) -> int:
    return int(endpoint.rsplit(":", 1)[1])


wait_until = samples.wait_until


def accepts_tcp(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
    except OSError:
        return False
    return True


def child_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("RUST_LOG", "ZENOH_CONFIG")}
    env["PYTHONUNBUFFERED"] = "1"
    return env


def spawn(args: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, *args],
        cwd=REPO,
        env=child_env(),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def stop_process(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=3)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=3)
    for stream in (proc.stdout, proc.stderr):
        if stream is not None:
            stream.close()


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def processes() -> Iterator[list[subprocess.Popen[str]]]:
    """Processes started by a test; each is stopped (SIGINT, then SIGKILL) at teardown."""
    started: list[subprocess.Popen[str]] = []
    yield started
    for proc in started:
        stop_process(proc)


@pytest.fixture
def start_router(processes: list[subprocess.Popen[str]]) -> Callable[[str], subprocess.Popen[str]]:
    """Start `python -m quav_sitl.tools.router --listen EP` and wait until its port accepts TCP connections."""

    def start(endpoint: str) -> subprocess.Popen[str]:
        proc = spawn(["-m", "quav_sitl.tools.router", "--listen", endpoint])
        processes.append(proc)
        wait_until(
            lambda: proc.poll() is not None or accepts_tcp(port_of(endpoint)),
            timeout_s=10,
            what=f"the router to listen on {endpoint}",
        )
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        return proc

    return start


# Client processes for the cross-process test: both use only client options pointing at the router.
PUBLISHER_SCRIPT = textwrap.dedent(
    """
    import sys, time
    from quav_sitl.tools import zenoh_io as z
    options = z.ZenohOptions() if sys.argv[1] == "default" else z.ZenohOptions(connect=(sys.argv[1],))
    with z.open_session(options) as session:
        token = z.declare_liveliness_token(session, z.alive_key(1, "plant"))
        publisher = z.declare_publisher(session, z.telemetry_key(1))
        deadline = time.monotonic() + 20.0  # the test stops us long before this
        seq = 0
        while time.monotonic() < deadline:
            publisher.put('{"schema": "quav.telemetry/1", "seq": %d}' % seq)
            seq += 1
            time.sleep(0.02)  # a 50 Hz publishing rate, not synchronisation
    """
)
SUBSCRIBER_SCRIPT = textwrap.dedent(
    """
    import sys, time
    from quav_sitl.tools import zenoh_io as z
    options = z.ZenohOptions() if sys.argv[1] == "default" else z.ZenohOptions(connect=(sys.argv[1],))
    with z.open_session(options) as session:
        subscriber = z.declare_subscriber_channel(session, "quav/*/telemetry")
        sample = subscriber.recv(timeout_s=15.0)
        if sample is None:
            sys.exit("no telemetry received")
        key = str(sample.key_expr)
        print("received", z.vehicle_from_key(key), key, sample.payload.to_string(), flush=True)
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline:
            keys = z.alive_keys(session, "quav/*/alive/*", timeout_s=0.5)
            if keys:
                print("alive", *keys, flush=True)
                sys.exit(0)
        sys.exit("no liveliness token seen")
    """
)


# -- 1. the router routes between client processes ------------------------------------------------


def test_router_routes_between_two_client_processes(
    endpoint: str,
    start_router: Callable[[str], subprocess.Popen[str]],
    processes: list[subprocess.Popen[str]],
) -> None:
    start_router(endpoint)
    subscriber = spawn(["-c", SUBSCRIBER_SCRIPT, endpoint])
    publisher = spawn(["-c", PUBLISHER_SCRIPT, endpoint])
    processes.extend([subscriber, publisher])

    out, err = subscriber.communicate(timeout=30)

    assert subscriber.returncode == 0, err
    received, alive = out.splitlines()
    word, vehicle, key, payload = received.split(" ", 3)
    assert (word, vehicle, key) == ("received", "1", "quav/1/telemetry")
    assert json.loads(payload)["schema"] == "quav.telemetry/1"
    assert alive == "alive quav/1/alive/plant"
    assert publisher.poll() is None  # it was still publishing: the stop was ours


def test_default_options_meet_at_quav_router_on_7447(processes: list[subprocess.Popen[str]]) -> None:
    """The issue's case exactly: `quav router` and two processes, none given any zenoh option."""
    assert ZenohOptions().connect == router.RouterConfig().listen == ("tcp/127.0.0.1:7447",)
    assert not accepts_tcp(7447), "something already listens on 127.0.0.1:7447; stop it to run this test"
    proc = spawn(["-m", "quav_sitl.tools.cli", "router"])
    processes.append(proc)
    wait_until(lambda: proc.poll() is not None or accepts_tcp(7447), timeout_s=10, what="quav router on 7447")
    assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
    subscriber = spawn(["-c", SUBSCRIBER_SCRIPT, "default"])
    publisher = spawn(["-c", PUBLISHER_SCRIPT, "default"])
    processes.extend([subscriber, publisher])
    out, err = subscriber.communicate(timeout=30)
    assert subscriber.returncode == 0, err
    assert out.splitlines()[0].startswith("received 1 quav/1/telemetry ")


# -- 2. no router yet: nothing blocks, and the session connects when the router comes -------------


def test_client_opens_at_once_without_router_then_connects(
    endpoint: str, start_router: Callable[[str], subprocess.Popen[str]]
) -> None:
    options = ZenohOptions(mode="client", connect=(endpoint,))
    t0 = time.monotonic()
    session = open_session(options)
    open_s = time.monotonic() - t0
    with session:
        assert open_s < 1.0
        assert not session.is_open
        publisher = declare_publisher(session, telemetry_key(2))
        token = declare_liveliness_token(session, alive_key(2, "controller"))

        t0 = time.monotonic()
        sent = [publisher.put(b'{"seq": 0}') for _ in range(1000)]
        assert time.monotonic() - t0 < 1.0
        assert not any(sent)  # dropped: there is no session yet

        start_router(endpoint)
        assert session.wait_open(timeout_s=5.0)
        with open_session(options) as listener:
            assert listener.is_open  # the router is up: the first attempt succeeds
            subscriber = declare_subscriber_channel(listener, "quav/2/*")

            def got_one() -> bool:
                publisher.put(b'{"seq": 1}')
                return subscriber.recv(timeout_s=0.02) is not None

            wait_until(got_one, timeout_s=5.0, what="a message from the late-connected session")
            assert alive_keys(listener, timeout_s=2.0) == [token.key_expr]


def test_peer_opens_at_once_and_zenoh_connects_it_in_the_background(
    endpoint: str, start_router: Callable[[str], subprocess.Popen[str]]
) -> None:
    t0 = time.monotonic()
    with open_session(ZenohOptions(mode="peer", connect=(endpoint,))) as peer:
        assert time.monotonic() - t0 < 1.0
        assert peer.is_open and not peer.is_connected()
        start_router(endpoint)
        wait_until(peer.is_connected, timeout_s=5.0, what="the peer to reach the late router")


def test_client_reconnects_after_router_restart_and_drop_never_blocks(
    endpoint: str, start_router: Callable[[str], subprocess.Popen[str]]
) -> None:
    options = ZenohOptions(mode="client", connect=(endpoint,))
    first = start_router(endpoint)
    with open_session(options) as talker, open_session(options) as listener:
        publisher = declare_publisher(talker, truth_key(3))
        subscriber = declare_subscriber_channel(listener, truth_key(3))

        def delivered(payload: bytes) -> Callable[[], bool]:
            def check() -> bool:
                publisher.put(payload)
                sample = subscriber.recv(timeout_s=0.02)
                return sample is not None and sample.payload.to_bytes() == payload

            return check

        wait_until(delivered(b"before"), timeout_s=5.0, what="delivery through the first router")

        first.kill()
        first.wait(timeout=5)
        wait_until(lambda: not talker.is_connected(), timeout_s=5.0, what="the link to drop")
        t0 = time.monotonic()
        for _ in range(1000):
            publisher.put(b"x" * 1000)
        assert time.monotonic() - t0 < 1.0

        start_router(endpoint)
        wait_until(delivered(b"after"), timeout_s=10.0, what="delivery through the restarted router")


# -- 3. the router process: signals and a taken port ----------------------------------------------


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_router_exits_zero_within_two_seconds_of_a_signal(
    endpoint: str, start_router: Callable[[str], subprocess.Popen[str]], signum: int
) -> None:
    proc = start_router(endpoint)
    with open_session(ZenohOptions(connect=(endpoint,))) as client:
        assert client.is_open  # a connected client must not delay the router's exit
        t0 = time.monotonic()
        proc.send_signal(signum)
        assert proc.wait(timeout=5) == 0
        assert time.monotonic() - t0 < 2.0
    assert f"zenoh router listening on {endpoint}" in (proc.stderr.read() if proc.stderr else "")


def test_second_router_on_a_taken_port_exits_one_with_a_clear_message(
    endpoint: str,
    start_router: Callable[[str], subprocess.Popen[str]],
    processes: list[subprocess.Popen[str]],
) -> None:
    start_router(endpoint)
    second = spawn(["-m", "quav_sitl.tools.router", "--listen", endpoint])
    processes.append(second)
    _, err = second.communicate(timeout=10)
    assert second.returncode == 1
    assert f"cannot listen on {endpoint}: Address already in use (os error 98)" in err
    assert "Traceback" not in err


def test_router_main_in_a_thread_stops_on_event_and_on_max_runtime(endpoint: str) -> None:
    stop = threading.Event()
    result: list[int] = []
    thread = threading.Thread(
        target=lambda: result.append(router.main(router.RouterConfig(listen=(endpoint,)), stop=stop))
    )
    thread.start()
    try:
        wait_until(lambda: accepts_tcp(port_of(endpoint)), timeout_s=5.0, what="the in-process router")
        with (
            open_session(ZenohOptions(connect=(endpoint,))) as a,
            open_session(ZenohOptions(connect=(endpoint,))) as b,
        ):
            publisher = declare_publisher(a, forecast_key(4), express=True)
            subscriber = declare_subscriber_channel(b, forecast_key(4), capacity=8)

            def got_one() -> bool:
                publisher.put("f")
                return subscriber.recv(timeout_s=0.02) is not None

            wait_until(got_one, timeout_s=5.0, what="routing through an in-process router")
    finally:
        stop.set()
        thread.join(timeout=5)
    assert result == [0]

    t0 = time.monotonic()
    assert router.main(router.RouterConfig(listen=(f"tcp/127.0.0.1:{free_port()}",), max_runtime_s=0.3)) == 0
    assert time.monotonic() - t0 < 2.0


def test_router_main_returns_one_on_a_taken_port() -> None:
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        taken = f"tcp/127.0.0.1:{holder.getsockname()[1]}"
        assert router.main(router.RouterConfig(listen=(taken,), max_runtime_s=5.0)) == 1


# -- 4. validation and key names ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"mode": "x"}, "zenoh mode must be one of client, peer, router, got 'x'"),
        ({"connect": ("foo",)}, "zenoh endpoint 'foo' must look like tcp/127.0.0.1:7447"),
        (
            {"listen": ("127.0.0.1:7447",)},
            "zenoh endpoint '127.0.0.1:7447' must look like tcp/127.0.0.1:7447",
        ),
        ({"connect": ("tcp/",)}, "zenoh endpoint 'tcp/' must look like tcp/127.0.0.1:7447"),
        (
            {"connect": "tcp/127.0.0.1:7447"},
            "zenoh connect must be a sequence of endpoints, got the string 'tcp/127.0.0.1:7447'",
        ),
        ({"connect": ()}, "zenoh client mode needs at least one connect endpoint"),
    ],
)
def test_zenoh_options_validation_messages(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError) as info:
        ZenohOptions(**kwargs)  # type: ignore[arg-type]
    assert str(info.value) == message


def test_zenoh_options_defaults_and_lists_become_tuples() -> None:
    assert ZenohOptions() == ZenohOptions(mode="client", connect=("tcp/127.0.0.1:7447",), listen=())
    options = ZenohOptions(mode="peer", connect=["tcp/[::1]:7447"], listen=["unixsock-stream//tmp/q.sock"])  # type: ignore[arg-type]
    assert options.connect == ("tcp/[::1]:7447",)
    assert options.listen == ("unixsock-stream//tmp/q.sock",)


@pytest.mark.parametrize(
    ("key", "vehicle"),
    [
        ("quav/1/telemetry", 1),
        ("quav/12/alive/plant", 12),
        ("quav/3/forecast", 3),
        ("quav/x/telemetry", None),
        ("quav/0/telemetry", None),
        ("quav/01/telemetry", None),
        ("quav/-1/telemetry", None),
        ("quav/1", None),
        ("quav/1/", None),
        ("quav//telemetry", None),
        ("other/1/telemetry", None),
        ("quav/*/telemetry", None),
        ("", None),
    ],
)
def test_vehicle_from_key(key: str, vehicle: int | None) -> None:
    assert vehicle_from_key(key) == vehicle


def test_key_helpers() -> None:
    assert telemetry_key(1) == "quav/1/telemetry"
    assert truth_key(2) == "quav/2/truth"
    assert forecast_key(3) == "quav/3/forecast"
    assert alerts_key(4) == "quav/4/alerts"
    assert alive_key(5, "predictor") == "quav/5/alive/predictor"
    assert vehicle_from_key(alive_key(7, "plant")) == 7
    for bad in (0, -1, True, 1.0):
        with pytest.raises(ValueError, match="vehicle must be a positive integer, got"):
            telemetry_key(bad)  # type: ignore[arg-type]
    for bad_component in ("", "a/b", "*", "x$"):
        with pytest.raises(ValueError, match="component must be a non-empty name"):
            alive_key(1, bad_component)


def test_build_config_keys(tmp_path: Path) -> None:
    client = build_config(ZenohOptions(connect=("tcp/127.0.0.1:1",)))
    assert json.loads(client.get_json("mode")) == "client"
    assert json.loads(client.get_json("scouting/multicast/enabled")) is False
    assert json.loads(client.get_json("scouting/gossip/enabled")) is False
    assert json.loads(client.get_json("connect/endpoints")) == ["tcp/127.0.0.1:1"]
    assert json.loads(client.get_json("listen/endpoints")) == []
    assert json.loads(client.get_json("connect/timeout_ms")) == 0

    peer = build_config(ZenohOptions(mode="peer", connect=(), listen=("tcp/127.0.0.1:2",)))
    assert json.loads(peer.get_json("listen/endpoints")) == ["tcp/127.0.0.1:2"]
    assert json.loads(peer.get_json("connect/timeout_ms")) == -1
    assert json.loads(peer.get_json("connect/exit_on_failure")) is False
    assert json.loads(peer.get_json("scouting/multicast/enabled")) is False

    config_file = tmp_path / "zenoh.json5"
    config_file.write_text(
        '{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:3"] }, queries_default_timeout: 1234 }'
    )
    layered = build_config(ZenohOptions(connect=("tcp/127.0.0.1:4",), config_file=str(config_file)))
    assert json.loads(layered.get_json("mode")) == "client"  # the options win
    assert json.loads(layered.get_json("connect/endpoints")) == ["tcp/127.0.0.1:4"]
    assert json.loads(layered.get_json("listen/endpoints")) == ["tcp/127.0.0.1:3"]  # empty: the file's stays
    assert json.loads(layered.get_json("queries_default_timeout")) == 1234

    missing = str(tmp_path / "missing.json5")
    with pytest.raises(ValueError, match=f"cannot load zenoh config file '{missing}'"):
        build_config(ZenohOptions(config_file=missing))


def test_entities_lifetime_and_validation(endpoint: str) -> None:
    session = open_session(ZenohOptions(connect=(endpoint,)))
    with pytest.raises(ValueError, match="subscriber capacity must be a positive integer, got 0"):
        declare_subscriber_channel(session, "quav/*/alerts", capacity=0)
    with pytest.raises(ValueError, match="zenoh key expression must be non-empty"):
        declare_publisher(session, "quav//alerts")
    publisher = declare_publisher(session, alerts_key(1))
    subscriber = declare_subscriber_channel(session, "quav/*/alerts")
    assert subscriber.try_recv() is None
    assert subscriber.recv(timeout_s=0.01) is None
    assert subscriber.drain() == []
    assert alive_keys(session) == []  # not open: nothing to ask
    t0 = time.monotonic()
    session.close()
    session.close()  # idempotent
    assert time.monotonic() - t0 < 1.0
    assert session.is_closed and not session.is_open and not session.is_connected()
    with pytest.raises(RuntimeError, match="publisher on 'quav/1/alerts' is undeclared"):
        publisher.put(b"late")
    with pytest.raises(RuntimeError, match="zenoh session is closed"):
        declare_publisher(session, alerts_key(1))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"listen": ("foo",)}, "zenoh endpoint 'foo' must look like tcp/127.0.0.1:7447"),
        ({"listen": ()}, "router needs at least one listen endpoint"),
        ({"max_runtime_s": 0.0}, "max_runtime_s must be positive or None, got 0.0"),
        ({"log_level": "LOUD"}, "log_level must be one of DEBUG, INFO, WARNING, ERROR, CRITICAL, got 'LOUD'"),
    ],
)
def test_router_config_validation_messages(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError) as info:
        router.RouterConfig(**kwargs)  # type: ignore[arg-type]
    assert str(info.value) == message


def test_zenoh_error_type_is_what_open_raises() -> None:
    """router.main catches zenoh.ZError: make sure that is what a failed listen raises."""
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        taken = f"tcp/127.0.0.1:{holder.getsockname()[1]}"
        with pytest.raises(zenoh.ZError):
            open_session(ZenohOptions(mode="router", connect=(), listen=(taken,)))


def test_joined_subscribers_share_one_queue_and_a_full_queue_drops_the_newest(
    endpoint: str, start_router: Callable[[str], subprocess.Popen[str]]
) -> None:
    from quav_sitl.tools.zenoh_io import declare_subscriber_channels

    start_router(endpoint)
    options = ZenohOptions(connect=(endpoint,))
    with open_session(options) as reader_session, open_session(options) as writer_session:
        assert reader_session.wait_open(timeout_s=10) and writer_session.wait_open(timeout_s=10)
        reader = declare_subscriber_channels(reader_session, [telemetry_key(1), truth_key(1)], capacity=4)
        tel = declare_publisher(writer_session, telemetry_key(1))
        tru = declare_publisher(writer_session, truth_key(1))
        got: set[str] = set()
        deadline = time.monotonic() + 10
        while got != {telemetry_key(1), truth_key(1)} and time.monotonic() < deadline:
            tel.put(b"t")
            tru.put(b"r")
            sample = reader.recv(timeout_s=0.05)  # one queue: either key wakes the reader
            if sample is not None:
                got.add(str(sample.key_expr))
        assert got == {telemetry_key(1), truth_key(1)}
        reader.drain()
        for _ in range(20):  # nobody reads: four wait, the rest are dropped and counted
            tel.put(b"x")
        wait_until(lambda: reader.dropped + reader._queue.qsize() >= 20, timeout_s=10, what="20 samples")
        assert reader._queue.qsize() == 4 and reader.dropped >= 16
        reader.undeclare()
