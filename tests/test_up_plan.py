"""`quav up`'s plan (quav_sitl.tools.up_plan): what it starts, as a pure function of its config."""

from __future__ import annotations

import sys

import pytest

from quav_sitl.tools import cli, up
from quav_sitl.tools.options import build_config
from quav_sitl.tools.up_plan import CHILD_KINDS, START_ORDER, ChildSpec, Readiness, plan

CLI = [sys.executable, "-m", "quav_sitl.tools.cli"]


def _plan(argv: list[str]) -> dict[str, ChildSpec]:
    config = build_config(up.UpConfig, cli.subcommand_parser("up").parse_args(argv))
    return {spec.name: spec for spec in plan(config)}


def _values(argv: tuple[str, ...], flag: str) -> list[str]:
    """Every value given to ``flag`` in ``argv``."""
    return [argv[k + 1] for k, a in enumerate(argv) if a == flag]


def test_two_vehicles_without_a_predictor_on_custom_ports() -> None:
    endpoint = "tcp/127.0.0.1:17010"
    specs = _plan(["--vehicles", "2", "--instance", "3", "--no-predictor", "--zenoh-listen", endpoint,
                   "--gcs", "udpout:10.0.0.5:14555", "--speed", "2", "--duration", "5"])  # fmt: skip
    assert list(specs) == ["router", "plant-4", "plant-5", "controller-4", "controller-5"]
    assert [s.kind for s in specs.values()] == ["router", "plant", "plant", "controller", "controller"]

    router = specs["router"]
    assert router.argv == (*CLI, "router", "--zenoh-listen", endpoint, "--log-level", "INFO")
    assert router.readiness == Readiness(port=("127.0.0.1", 17010))  # its TCP port accepts connections

    for instance, name in ((3, "plant-4"), (4, "plant-5")):
        argv = specs[name].argv
        assert argv[:4] == (*CLI, "plant")
        assert _values(argv, "--instance") == [str(instance)]  # TCP 4560 + instance
        assert _values(argv, "--speed") == ["2.0"] and _values(argv, "--duration") == ["5.0"]
        assert _values(argv, "--zenoh-connect") == [endpoint]
        assert specs[name].readiness == Readiness(line="plant listening on tcp")

    for instance, sysid in ((3, 4), (4, 5)):
        spec = specs[f"controller-{sysid}"]
        assert spec.argv[:4] == (*CLI, "controller")
        assert _values(spec.argv, "--instance") == [str(instance)]
        # the shared ground station, then its own 14540 + i
        assert _values(spec.argv, "--gcs") == [
            "udpout:10.0.0.5:14555",
            f"udpout:127.0.0.1:{14540 + instance}",
        ]
        assert _values(spec.argv, "--zenoh-connect") == [endpoint]
        # ready once connected to its plant and its liveliness token (sysid) is seen on zenoh
        assert spec.readiness == Readiness(
            line="connected to the plant", token=f"quav/{sysid}/alive/controller"
        )

    assert all(s.env == {} for s in specs.values())  # the children inherit our environment


def test_the_default_stack() -> None:
    specs = _plan([])
    assert list(specs) == ["router", "plant-1", "controller-1", "predictor"]
    assert specs["router"].readiness.port == ("127.0.0.1", 7447)
    assert _values(specs["controller-1"].argv, "--gcs") == [
        "udpout:127.0.0.1:14550",
        "udpout:127.0.0.1:14540",
    ]
    assert _values(specs["controller-1"].argv, "--state-source") == ["estimate"]
    assert _values(specs["plant-1"].argv, "--speed") == ["auto"]  # each plant resolves it from the scenario
    assert "--duration" not in specs["plant-1"].argv
    predictor = specs["predictor"]
    assert predictor.argv == (
        *CLI,
        "predictor",
        "--vehicles",  # its own stack's vehicles (--predictor-vehicles own)
        "1",
        "--zenoh-connect",
        "tcp/127.0.0.1:7447",
        "--log-level",
        "INFO",
    )
    assert predictor.readiness == Readiness(line="serving")


def test_no_router_no_gcs_a_model_and_truth() -> None:
    specs = _plan(["--no-router", "--zenoh-connect", "tcp/10.0.0.1:7447", "--no-gcs", "--model", "m",
                   "--state-source", "truth", "--log-level", "DEBUG"])  # fmt: skip
    assert list(specs) == ["plant-1", "controller-1", "predictor"]
    controller = specs["controller-1"].argv
    assert "--no-gcs" in controller and "--gcs" not in controller
    assert _values(controller, "--state-source") == ["truth"]
    assert _values(specs["predictor"].argv, "--model") == ["m"]
    for spec in specs.values():
        assert _values(spec.argv, "--zenoh-connect") == ["tcp/10.0.0.1:7447"]
        assert _values(spec.argv, "--log-level") == ["DEBUG"]


def test_an_ipv6_router_endpoint_is_awaited_on_its_address() -> None:
    specs = _plan(["--zenoh-listen", "tcp/[::1]:17011", "--no-predictor"])
    assert specs["router"].readiness == Readiness(port=("::1", 17011))
    assert _values(specs["plant-1"].argv, "--zenoh-connect") == ["tcp/[::1]:17011"]


def test_the_plan_is_pure_and_the_start_order_covers_every_kind() -> None:
    config = build_config(up.UpConfig, cli.subcommand_parser("up").parse_args(["--vehicles", "3"]))
    first, second = plan(config), plan(config)
    assert first == second and len(set(first)) == 8  # the same specs each time, frozen (hashable)
    with pytest.raises(AttributeError):
        first[0].argv = ()  # type: ignore[misc]
    assert sorted(START_ORDER) == sorted(CHILD_KINDS)
    # the router first, the predictor before the plants (it sees each flight from its start), the
    # controllers last (at --speed max a run starts as soon as its controller connects)
    assert START_ORDER == ("router", "predictor", "plant", "controller")
    # `up.plan` makes the supervisor's children of the same specs
    children = up.plan(config)
    assert [(c.name, c.kind, tuple(c.argv), c.ready_line, c.ready_port, c.ready_token) for c in children] == [
        (s.name, s.kind, s.argv, s.readiness.line, s.readiness.port, s.readiness.token) for s in first
    ]


# Scale-out (docs/scale-out.md): two stacks on one zenoh network, each flying its own vehicles.


def test_two_stacks_side_by_side_share_nothing_but_the_network() -> None:
    router = "tcp/127.0.0.1:17020"
    first = _plan(["--vehicles", "2", "--zenoh-listen", router])
    second = _plan(["--vehicles", "2", "--instance", "10", "--no-router", "--zenoh-connect", router])
    assert list(first) == ["router", "plant-1", "plant-2", "controller-1", "controller-2", "predictor"]
    assert list(second) == ["plant-11", "plant-12", "controller-11", "controller-12", "predictor"]
    # plants on TCP 4560+i and controllers with sysid i+1: instances 0, 1 and 10, 11
    for specs, instances in ((first, ["0", "1"]), (second, ["10", "11"])):
        for kind in ("plant", "controller"):
            assert [_values(s.argv, "--instance")[0] for s in specs.values() if s.kind == kind] == instances
    # the shared 14550 hears every vehicle of both stacks; instance 10's own port 14540+10 is 14550
    # too, which it is not sent twice
    assert _values(second["controller-11"].argv, "--gcs") == ["udpout:127.0.0.1:14550"]
    assert _values(second["controller-12"].argv, "--gcs") == [
        "udpout:127.0.0.1:14550",
        "udpout:127.0.0.1:14551",
    ]
    # each predictor serves its own stack's vehicles: no vehicle is forecast twice
    assert _values(first["predictor"].argv, "--vehicles") == ["1,2"]
    assert _values(second["predictor"].argv, "--vehicles") == ["11,12"]
    assert "--zenoh-connect" not in first["router"].argv  # a router of its own, meshed with nobody


def test_a_router_meshed_with_another_and_a_predictor_for_every_vehicle() -> None:
    specs = _plan(["--zenoh-listen", "tcp/127.0.0.1:17021", "--router-connect", "tcp/10.0.0.2:7447",
                   "--router-connect", "tcp/10.0.0.3:7447", "--predictor-vehicles", "all"])  # fmt: skip
    assert specs["router"].argv == (*CLI, "router", "--zenoh-listen", "tcp/127.0.0.1:17021",
                                    "--zenoh-connect", "tcp/10.0.0.2:7447", "--zenoh-connect",
                                    "tcp/10.0.0.3:7447", "--log-level", "INFO")  # fmt: skip
    # the children still connect to their own router only
    for name in ("plant-1", "controller-1", "predictor"):
        assert _values(specs[name].argv, "--zenoh-connect") == ["tcp/127.0.0.1:17021"]
    assert "--vehicles" not in specs["predictor"].argv  # quav/*/telemetry: every vehicle on the network


def test_the_status_table_names_the_mesh_and_what_the_predictor_forecasts() -> None:
    def table(argv: list[str]) -> list[str]:
        config = build_config(up.UpConfig, cli.subcommand_parser("up").parse_args(argv))
        return [line for line in up.status_table(config, []).splitlines() if ":" in line]

    meshed = table(["--vehicles", "2", "--instance", "4", "--zenoh-listen", "tcp/127.0.0.1:17022",
                    "--router-connect", "tcp/10.0.0.2:7447"])  # fmt: skip
    assert (
        "  zenoh:          tcp/127.0.0.1:17022 (this stack's router, meshed with tcp/10.0.0.2:7447)" in meshed
    )
    assert "  forecasts:      vehicles 5, 6 (quav/{v}/forecast, quav/{v}/alerts)" in meshed
    every = table(["--predictor-vehicles", "all"])
    assert "  zenoh:          tcp/127.0.0.1:7447" in every
    assert (
        "  forecasts:      every vehicle on the zenoh network (quav/{v}/forecast, quav/{v}/alerts)" in every
    )
    assert not any(line.lstrip().startswith("forecasts:") for line in table(["--no-predictor"]))


REAL_TIME = (
    "1.0 (real time: scenario interactive waits on the ground for a ground station or an external firmware "
    "to fly it; --speed max to run flat out)"
)


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (["--scenario", "interactive"], REAL_TIME),
        (["--scenario", "hover"], "max (as fast as the controller answers: scenario hover flies itself, a "
                                  "batch run; --speed 1.0 for real time)"),
        (["--scenario", "interactive", "--speed", "max"], "max (as fast as the controller answers, as given)"),
        (["--speed", "0.5"], "0.5 (0.5x real time, as given)"),
    ],
)  # fmt: skip
def test_the_status_table_says_which_speed_the_plants_run_at_and_why(argv: list[str], line: str) -> None:
    config = build_config(up.UpConfig, cli.subcommand_parser("up").parse_args(argv))
    table = up.status_table(config, [], speed=config.pacing()).splitlines()
    assert f"  speed:          {line}" in table
    # and each plant resolves the same from the same scenario: --speed goes to it as given
    plant = next(s for s in plan(config) if s.kind == "plant")
    assert _values(plant.argv, "--speed") == [str(config.speed)]


def test_an_unknown_scenario_is_a_config_error_before_any_child_starts() -> None:
    from quav_sitl.contracts.config import ConfigError

    config = build_config(up.UpConfig, cli.subcommand_parser("up").parse_args(["--scenario", "hoover"]))
    with pytest.raises(ConfigError) as info:
        up.main(config)
    assert str(info.value).startswith("unknown scenario 'hoover' (shipped: alert-ramp, external, hover,")
