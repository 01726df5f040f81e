"""docker-compose.yml, Dockerfile and .dockerignore (issue 9 item 2), checked without docker.

The files are parsed, and what they would run is checked against the project's own contracts so that
they cannot drift: every service's command is parsed by `quav_sitl.tools.cli.subcommand_parser` and turned
into the process's config by `build_config` (as `quav NAME` would), with the compose variables at their
defaults and at other values; ports and vehicle numbering come from `quav_sitl.tools.options`; the zenoh image
follows the installed eclipse-zenoh; the entrypoint wrappers and healthchecks are run here (a stub
`quav`, real sockets). The compose file needs PyYAML: without it those tests are skipped.

The file must load on Compose v2 and on Compose 1.29 (Debian bookworm's `docker-compose`, issue 23 item 7):
its keys are held to those 1.29's schema accepts, and where `docker-compose` or `docker compose` is
installed, `config -q` is run on it. The end-to-end run in containers, tests/docker/compose_e2e.sh, runs
here only with Docker and QUAV_DOCKER_E2E=1.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.metadata
import io
import json
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tomllib
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import pytest
from packaging.specifiers import SpecifierSet

from quav_sitl.tools import options
from quav_sitl.tools.cli import subcommand_parser
from quav_sitl.tools.options import build_config
from quav_sitl.tools.zenoh_io import ZenohOptions

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = ROOT / "docker-compose.yml"
DOCKERFILE = ROOT / "Dockerfile"
DOCKERIGNORE = ROOT / ".dockerignore"
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))

ROUTER_PORT = int(ZenohOptions().connect[0].rsplit(":", 1)[1])  # the contract's 7447
ROUTER_ENDPOINT = f"tcp/zenoh:{ROUTER_PORT}"  # the router's service name inside the compose network
GCS_HOST = "host.docker.internal"
TORCH_VERSION = "2.13.0"
TORCH_INDEX = "https://download.pytorch.org/whl/cpu"

# The process config each subcommand's `run` builds from its arguments.
CONFIGS = {
    "plant": ("quav_sitl.lockstep.server", "PlantConfig"),
    "controller": ("firmware_bridge.controller", "ControllerConfig"),
    "predictor": ("predictor_service.service", "PredictorConfig"),
}

# Non-default values for every variable the compose file reads (unknown ones keep their defaults).
CUSTOM_ENV = {
    "QUAV_SCENARIO": "hover",
    "QUAV_SPEED": "max",
    "QUAV_STATE_SOURCE": "truth",
    "QUAV_DURATION": "30",
    "QUAV_REPEAT": "2",
    "QUAV_MODEL": "/models/mine",
    "QUAV_GCS_HOST": "192.0.2.7",
    "QUAV_LOG_LEVEL": "DEBUG",
    "QUAV_GCS_PORT": "24550",
    "QUAV_GCS_PORT_1": "24540",
    "QUAV_GCS_PORT_2": "24541",
    "QUAV_ZENOH_HOST_PORT": "17447",
}


# --- compose interpolation (the forms of the compose specification this file may use) -------------

_VARIABLE = re.compile(
    r"\$(?:(\$)|\{([A-Za-z_][A-Za-z0-9_]*)(?:(:?[-+?])([^}]*))?\}|([A-Za-z_][A-Za-z0-9_]*))"
)


def interpolate(text: str, env: Mapping[str, str]) -> str:
    """``text`` as compose interpolates it with the variables ``env`` (``$$`` is a literal ``$``)."""

    def substitute(match: re.Match[str]) -> str:
        if match[1]:
            return "$"
        name, op, arg = match[2] or match[5], match[3], match[4] or ""
        value = env.get(name)
        if op == ":-":
            return value if value else arg
        if op == "-":
            return arg if value is None else value
        if op == ":+":
            return arg if value else ""
        if op == "+":
            return "" if value is None else arg
        if op in (":?", "?") and (value is None or (op == ":?" and not value)):
            raise ValueError(f"required variable {name} is not set: {arg}")
        return value or ""

    return _VARIABLE.sub(substitute, text)


def variables(text: str) -> Iterator[tuple[str, str | None, str]]:
    """The variables ``text`` interpolates: (name, operator or None, its argument)."""
    for match in _VARIABLE.finditer(text):
        if not match[1]:
            yield match[2] or match[5], match[3], match[4] or ""


def resolve(node: Any, env: Mapping[str, str]) -> Any:
    if isinstance(node, str):
        return interpolate(node, env)
    if isinstance(node, list):
        return [resolve(item, env) for item in node]
    if isinstance(node, dict):
        return {key: resolve(value, env) for key, value in node.items()}
    return node


def strings(node: Any) -> Iterator[str]:
    if isinstance(node, str):
        yield node
    elif isinstance(node, list):
        for item in node:
            yield from strings(item)
    elif isinstance(node, dict):
        for key, value in node.items():
            yield str(key)
            yield from strings(value)


def header_comment(text: str) -> str:
    lines = []
    for line in text.splitlines():
        if line.strip() and not line.startswith("#"):
            break
        lines.append(line)
    return "\n".join(lines)


# --- fixtures --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def raw_compose() -> dict[str, Any]:
    yaml = pytest.importorskip("yaml", reason="PyYAML is not installed (it belongs in the dev extra)")
    document = yaml.safe_load(COMPOSE.read_text(encoding="utf-8"))
    assert isinstance(document, dict) and isinstance(document.get("services"), dict)
    return document


@pytest.fixture(scope="module")
def compose(raw_compose: dict[str, Any]) -> dict[str, Any]:
    """The compose file with every variable at its default."""
    return resolve(raw_compose, {})


@pytest.fixture(scope="module")
def stub_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A directory with a `quav` that prints its arguments as JSON, to run the entrypoint wrappers."""
    if not Path("/bin/sh").exists():
        pytest.skip("the entrypoint wrappers need /bin/sh")
    directory = tmp_path_factory.mktemp("stub")
    stub = directory / "quav"
    stub.write_text(
        f"#!{sys.executable}\nimport json, sys\nprint(json.dumps(sys.argv[1:]))\n", encoding="utf-8"
    )
    stub.chmod(0o755)
    return directory


def quav_services(compose: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {name: s for name, s in compose["services"].items() if "build" in s}


def container_argv(service: dict[str, Any], stub_path: Path) -> list[str]:
    """The arguments `quav` gets in the container: the command, through the service's entrypoint."""
    command = service["command"]
    assert isinstance(command, list) and all(isinstance(a, str) for a in command), command
    entrypoint = service.get("entrypoint")
    if entrypoint is None:
        return command  # the image's ENTRYPOINT ["quav"] (test_dockerfile_entrypoint_and_user)
    assert isinstance(entrypoint, list) and entrypoint[:2] == ["/bin/sh", "-c"], entrypoint
    assert re.match(r"exec quav \"\$@\"( |$)", entrypoint[2]), entrypoint[2]
    environment = service.get("environment", {})
    assert isinstance(environment, dict), "environment: a mapping"
    env = {"PATH": f"{stub_path}{os.pathsep}/usr/bin{os.pathsep}/bin", **environment}
    done = subprocess.run([*entrypoint, *command], env=env, capture_output=True, text=True, timeout=30)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def has_option(name: str, flag: str) -> bool:
    return any(flag in action.option_strings for action in subcommand_parser(name)._actions)


def parse(argv: list[str]) -> Any:
    """The process config `quav ARGV` builds (an unknown option or value fails the test)."""
    name = argv[0]
    parser = subcommand_parser(name)
    known = {flag for action in parser._actions for flag in action.option_strings}
    for word in argv[1:]:
        if word.startswith("--"):  # spelled out: argparse would also take an abbreviation
            assert word.partition("=")[0] in known, f"quav {name} has no option {word}"
    errors = io.StringIO()
    try:
        with contextlib.redirect_stderr(errors):
            args = parser.parse_args(argv[1:])
    except SystemExit:
        pytest.fail(f"quav {shlex.join(argv)}: {errors.getvalue().strip()}")
    module, cls = CONFIGS[name]
    config = build_config(getattr(importlib.import_module(module), cls), args)
    return config


def gcs_values(argv: list[str]) -> list[str]:
    return [argv[k + 1] for k, a in enumerate(argv) if a == "--gcs"]


def healthcheck(service: dict[str, Any]) -> list[str]:
    test = service["healthcheck"]["test"]
    assert isinstance(test, list) and test[0] in ("CMD", "CMD-SHELL"), test
    return test


# --- compose: the processes ------------------------------------------------------------------------


@pytest.mark.parametrize("env", [{}, CUSTOM_ENV], ids=["defaults", "custom"])
def test_every_service_command_parses(raw_compose: dict[str, Any], stub_path: Path, env: dict) -> None:
    compose = resolve(raw_compose, env)
    services = quav_services(compose)
    assert {argv[0] for argv in (s["command"] for s in services.values())} == set(CONFIGS)
    for name, service in services.items():
        argv = container_argv(service, stub_path)
        config = parse(argv)
        if argv[0] in ("plant", "controller"):
            assert config.scenario == env.get("QUAV_SCENARIO", "sitl-time-varying"), name
        assert config.log_level == env.get("QUAV_LOG_LEVEL", "INFO"), name
        assert config.zenoh.connect == (ROUTER_ENDPOINT,), name
        assert config.zenoh.mode == "client" and not config.zenoh.listen, name
        if argv[0] == "plant":
            assert config.speed == (1.0 if not env else env["QUAV_SPEED"]), name
            assert config.duration_s == (None if not env else float(env["QUAV_DURATION"])), name
            assert config.repeat == (0 if not env else int(env["QUAV_REPEAT"])), name
        elif argv[0] == "controller":
            assert config.state_source == env.get("QUAV_STATE_SOURCE", "estimate"), name
            assert config.duration_s is None, f"{name}: the plant ends the runs (QUAV_DURATION)"
        else:
            assert config.model_dir == env.get("QUAV_MODEL"), name


def test_the_empty_defaults_add_no_argument(compose: dict[str, Any], stub_path: Path) -> None:
    for name, service in quav_services(compose).items():
        assert container_argv(service, stub_path) == service["command"], name


def test_vehicles_plants_and_controllers(compose: dict[str, Any], stub_path: Path) -> None:
    services = quav_services(compose)
    plants: dict[str, Any] = {}
    controllers: dict[str, tuple[Any, list[str]]] = {}
    for name, service in services.items():
        argv = container_argv(service, stub_path)
        config = parse(argv)
        if argv[0] == "plant":
            plants[name] = config
        elif argv[0] == "controller":
            controllers[name] = (config, gcs_values(argv))
    assert "plant" in plants and "controller" in controllers
    tcp_check = compose["x-tcp-check"]
    instances = sorted(c.instance for c in plants.values())
    assert instances == list(range(len(plants))), "plants are instances 0, 1, 2 ..."
    assert sorted(c.instance for c, _ in controllers.values()) == instances, "one controller per plant"
    for name, config in plants.items():
        v = options.vehicle_id(config.instance)
        assert name == ("plant" if v == 1 else f"plant-{v}")
        assert config.host == "0.0.0.0", f"{name} listens inside the compose network"
        assert config.port is None and config.tcp_port == options.PLANT_BASE_PORT + config.instance
        assert "ports" not in services[name], f"{name}: the plant is not published"
        assert healthcheck(services[name]) == [
            "CMD",
            "python",
            "-c",
            tcp_check,
            "listen",
            str(config.tcp_port),
        ]
    for name, (config, gcs) in controllers.items():
        v = options.vehicle_id(config.instance)
        assert name == ("controller" if v == 1 else f"controller-{v}")
        plant_name = "plant" if v == 1 else f"plant-{v}"
        assert config.host == plant_name and plants[plant_name].instance == config.instance
        assert config.port is None and config.tcp_port == plants[plant_name].tcp_port
        depends = services[name]["depends_on"]
        assert depends[plant_name] == {"condition": "service_healthy"}
        check = healthcheck(services[name])
        assert check == ["CMD", "python", "-c", tcp_check, "connected", str(config.tcp_port)]
        assert gcs == [
            f"udpout:{GCS_HOST}:{options.GCS_PORT}",
            f"udpout:{GCS_HOST}:{options.GCS_INSTANCE_BASE_PORT + config.instance}",
        ], name
        assert f"{GCS_HOST}:host-gateway" in services[name]["extra_hosts"], name


def test_the_controller_takes_gcs(compose: dict[str, Any], stub_path: Path) -> None:
    assert has_option("controller", "--gcs"), "quav controller has no --gcs option"
    controllers = 0
    for name, service in quav_services(compose).items():
        argv = container_argv(service, stub_path)
        if argv[0] != "controller":
            continue
        controllers += 1
        gcs = gcs_values(argv)
        assert gcs, f"{name}: no --gcs in {argv}"
        config = parse(argv)
        assert list(config.gcs) == gcs and list(config.gcs_urls) == gcs, name
    assert controllers >= 1, "no controller service"


def test_extra_vehicles_are_behind_a_profile(compose: dict[str, Any]) -> None:
    for name, service in quav_services(compose).items():
        if name in ("plant", "controller", "predictor"):
            assert "profiles" not in service, f"{name} runs by default"
        else:
            assert service.get("profiles"), f"{name}: an extra vehicle is opt-in (a profile)"


def test_the_predictor(compose: dict[str, Any]) -> None:
    predictor = compose["services"]["predictor"]
    check = ["CMD", "python", "-c", compose["x-tcp-check"], "connected", str(ROUTER_PORT)]
    assert healthcheck(predictor) == check
    assert predictor["depends_on"]["zenoh"] == {"condition": "service_healthy"}


def test_quav_services_share_the_dockerfile_image(raw_compose: dict[str, Any]) -> None:
    services = raw_compose["services"]
    for name, service in services.items():
        if name == "zenoh":
            continue
        assert service.get("build") == {"context": ".", "dockerfile": "Dockerfile"}, name
        assert service["image"] == services["plant"]["image"], name
        assert service.get("init") is True, f"{name}: an init reaps and forwards signals"


# --- compose: the router ---------------------------------------------------------------------------


def _version(text: str) -> tuple[int, ...]:
    return tuple(int(part) for part in text.split("."))


def test_zenoh_router_image_and_endpoints(compose: dict[str, Any]) -> None:
    zenoh = compose["services"]["zenoh"]
    match = re.fullmatch(r"eclipse/zenoh:(\d+\.\d+\.\d+)", zenoh["image"])
    assert match, f"pin the router image to a release: {zenoh['image']}"
    installed = importlib.metadata.version("eclipse-zenoh")
    assert _version(match[1])[:2] == _version(installed)[:2], f"router {match[1]}, Python package {installed}"
    assert _version(match[1])[0] == 1
    pin = re.search(r"eclipse-zenoh==(\S+?)[\"']", DOCKERFILE.read_text(encoding="utf-8"))
    assert pin and pin[1] == match[1], "the image's Python package is the router's release"
    command = zenoh["command"]
    assert command[command.index("--listen") + 1] == f"tcp/0.0.0.0:{ROUTER_PORT}"
    assert "--no-multicast-scouting" in command
    assert zenoh["ports"] == [f"127.0.0.1:{ROUTER_PORT}:{ROUTER_PORT}"], (
        "published on the host's loopback only"
    )


def test_zenoh_healthcheck_names_the_router_port(compose: dict[str, Any]) -> None:
    test = healthcheck(compose["services"]["zenoh"])
    assert test[0] == "CMD-SHELL" and len(test) == 2
    ports = re.findall(r"':([0-9A-F]{4}) ", test[1])
    assert [int(p, 16) for p in ports] == [ROUTER_PORT]


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux's /proc/net/tcp")
def test_zenoh_healthcheck_runs(compose: dict[str, Any]) -> None:
    test = healthcheck(compose["services"]["zenoh"])[1]
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(1)
        port = server.getsockname()[1]
        command = test.replace(f":{ROUTER_PORT:04X} ", f":{port:04X} ")
        assert subprocess.run(["/bin/sh", "-c", command], timeout=10).returncode == 0
    assert subprocess.run(["/bin/sh", "-c", command], timeout=10).returncode != 0


# --- compose: healthchecks, order, restarts, variables ---------------------------------------------


def _run_tcp_check(check: str, *args: str) -> int:
    return subprocess.run([sys.executable, "-c", check, *args], timeout=30).returncode


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux's /proc/net/tcp")
def test_the_tcp_healthcheck_runs(compose: dict[str, Any]) -> None:
    check = compose["x-tcp-check"]
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(1)
        port = server.getsockname()[1]
        assert _run_tcp_check(check, "listen", str(port)) == 0
        assert _run_tcp_check(check, "connected", str(port)) != 0
        with socket.create_connection(("127.0.0.1", port)):
            assert _run_tcp_check(check, "connected", str(port)) == 0
    assert _run_tcp_check(check, "listen", str(port)) != 0


def test_every_service_has_a_healthcheck_and_waits_for_healthy_ones(compose: dict[str, Any]) -> None:
    services = compose["services"]
    for name, service in services.items():
        check = service["healthcheck"]
        healthcheck(service)
        assert {"interval", "timeout", "retries"} <= set(check), name
        for dependency, condition in service.get("depends_on", {}).items():
            assert condition == {"condition": "service_healthy"}, f"{name} -> {dependency}"
            assert "healthcheck" in services[dependency], f"{name} -> {dependency}"
        if name != "zenoh":
            assert services[name]["depends_on"]["zenoh"] == {"condition": "service_healthy"}, name
        assert service["restart"] in ("unless-stopped", "on-failure"), name
    # as `quav up`: the predictor is serving before a controller starts the flight
    for name, service in quav_services(compose).items():
        if service["command"][0] == "controller":
            assert service["depends_on"]["predictor"] == {"condition": "service_healthy"}, name


def test_every_variable_is_documented_with_its_default(raw_compose: dict[str, Any]) -> None:
    defaults: dict[str, set[str]] = {}
    for text in strings(raw_compose):
        for name, op, arg in variables(text):
            assert op == ":-", f"${{{name}}}: give every variable a default with :-"
            defaults.setdefault(name, set()).add(arg)
    assert set(CUSTOM_ENV) >= set(defaults), "a new variable: add it to CUSTOM_ENV in this test"
    header = header_comment(COMPOSE.read_text(encoding="utf-8"))
    for name, values in defaults.items():
        assert len(values) == 1, f"{name} has several defaults: {values}"
        (default,) = values
        assert re.search(rf"^#\s+{name}={re.escape(default)}(\s|$)", header, re.M), (
            f"document {name}={default}"
        )
    documented = set(re.findall(r"^#\s+(QUAV_[A-Z0-9_]+)=", header, re.M))
    assert documented == set(defaults), "the header documents exactly the variables in use"


def test_the_header_shows_how_to_run_several_vehicles(compose: dict[str, Any]) -> None:
    header = header_comment(COMPOSE.read_text(encoding="utf-8"))
    profiles = {p for s in compose["services"].values() for p in s.get("profiles", [])}
    for profile in profiles:
        assert f"--profile {profile}" in header
    second = options.PLANT_BASE_PORT + 1, options.GCS_INSTANCE_BASE_PORT + 1
    for word in ("--instance 1", f"TCP {second[0]}", "sysid 2", f"{second[1]}"):
        assert word in header, word


# --- Dockerfile ------------------------------------------------------------------------------------


def dockerfile_instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) per instruction, continuation lines joined, comments dropped."""
    instructions: list[tuple[str, str]] = []
    pending = ""
    for line in DOCKERFILE.read_text(encoding="utf-8").splitlines():
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue  # also inside a continued instruction, as docker does
        if stripped.endswith("\\"):
            pending += stripped[:-1] + " "
            continue
        text = pending + stripped
        pending = ""
        keyword, _, rest = text.partition(" ")
        instructions.append((keyword.upper(), rest.strip()))
    assert not pending, "the Dockerfile ends inside a continued line"
    return instructions


def _pip_installs(run: str) -> list[list[str]]:
    """The argument lists of the `pip install` commands in a RUN (shell form)."""
    lexer = shlex.shlex(run, posix=True, punctuation_chars=True)
    lexer.whitespace_split = True
    commands: list[list[str]] = [[]]
    for token in lexer:
        if token in ("&&", "||", ";", "|", "&"):
            commands.append([])
        else:
            commands[-1].append(token)
    installs = []
    for words in commands:
        if words[:2] == ["pip", "install"] or words[:4] == ["python", "-m", "pip", "install"]:
            installs.append(words[words.index("install") + 1 :])
    return installs


def test_dockerfile_base_image_is_a_pinned_python() -> None:
    instructions = dockerfile_instructions()
    assert instructions[0][0] == "FROM" and [i for i, _ in instructions].count("FROM") == 1
    image = instructions[0][1]
    match = re.fullmatch(r"python:(3\.\d+)(\.\d+)?-slim(-[a-z]+)?(@sha256:[0-9a-f]{64})?", image)
    assert match, f"a pinned python slim image, got {image}"
    assert SpecifierSet(PYPROJECT["project"]["requires-python"]).contains(match[1] + ".0")


def test_dockerfile_installs_cpu_torch_before_the_project() -> None:
    runs = [(k, args) for k, (kind, args) in enumerate(dockerfile_instructions()) if kind == "RUN"]
    installs = [(k, words) for k, run in runs for words in _pip_installs(run)]
    assert installs, "no pip install in the Dockerfile"
    first_k, first = installs[0]
    assert first[:1] == [f"torch=={TORCH_VERSION}"], f"torch first, got pip install {shlex.join(first)}"
    assert first[first.index("--index-url") + 1] == TORCH_INDEX
    torch_range = next(d for d in PYPROJECT["project"]["dependencies"] if d.startswith("torch"))
    assert SpecifierSet(torch_range.removeprefix("torch")).contains(TORCH_VERSION)
    project = [(k, words) for k, words in installs if "." in words]
    assert len(project) == 1, "the project is installed once, with `pip install .`"
    assert project[0][0] > first_k
    for _, words in installs:
        assert not any("[dev" in w for w in words), "no dev extra in the image"
        assert not any(w in ("-e", "--editable") for w in words), "a real install, not editable"


def test_dockerfile_copies_what_setuptools_needs_before_installing() -> None:
    instructions = dockerfile_instructions()
    install_at = next(
        k
        for k, (kind, args) in enumerate(instructions)
        if kind == "RUN" and any("." in words for words in _pip_installs(args))
    )
    copied = set()
    for kind, args in instructions[:install_at]:
        if kind == "COPY":
            copied.update(shlex.split(args)[:-1])
    packages = {p.rstrip("*") for p in PYPROJECT["tool"]["setuptools"]["packages"]["find"]["include"]}
    needed = {"pyproject.toml", PYPROJECT["project"]["readme"], *packages}
    assert needed <= copied, f"not copied before `pip install .`: {needed - copied}"
    assert "." not in copied, "copy the parts, not the whole context (cache)"


def test_dockerfile_environment_entrypoint_and_user() -> None:
    instructions = dockerfile_instructions()
    env = " ".join(args for kind, args in instructions if kind == "ENV")
    assert re.search(r"(^|\s)PYTHONUNBUFFERED=1(\s|$)", env)
    kinds = [kind for kind, _ in instructions]
    assert "quav" in PYPROJECT["project"]["scripts"]
    entrypoints = [json.loads(args) for kind, args in instructions if kind == "ENTRYPOINT"]
    assert entrypoints == [["quav"]]
    users = [k for k, kind in enumerate(kinds) if kind == "USER"]
    assert users, "run as a non-root user"
    user = instructions[users[-1]][1]
    assert user.split(":")[0] not in ("root", "0")
    last_run = max(k for k, kind in enumerate(kinds) if kind == "RUN")
    assert users[-1] > last_run and users[-1] < kinds.index("ENTRYPOINT")


# --- .dockerignore ---------------------------------------------------------------------------------


def _ignore_regex(pattern: str) -> re.Pattern[str]:
    out, k = "", 0
    while k < len(pattern):
        if pattern.startswith("**/", k):
            out, k = out + "(?:.*/)?", k + 3
        elif pattern.startswith("**", k):
            out, k = out + ".*", k + 2
        elif pattern[k] == "*":
            out, k = out + "[^/]*", k + 1
        elif pattern[k] == "?":
            out, k = out + "[^/]", k + 1
        elif pattern[k] == "[":
            end = pattern.index("]", k)
            body = pattern[k + 1 : end]
            out, k = out + "[" + ("^" + body[1:] if body.startswith("!") else body) + "]", end + 1
        else:
            out, k = out + re.escape(pattern[k]), k + 1
    return re.compile(out + r"\Z")


def dockerignore() -> list[tuple[bool, re.Pattern[str]]]:
    rules = []
    for line in DOCKERIGNORE.read_text(encoding="utf-8").splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        negate = line.startswith("!")
        pattern = os.path.normpath(line.removeprefix("!")).lstrip("/")
        rules.append((negate, _ignore_regex(pattern)))
    return rules


def ignored(path: str, rules: list[tuple[bool, re.Pattern[str]]]) -> bool:
    """As docker's builder: the last matching rule wins; a rule matching a parent directory matches."""
    parts = path.split("/")
    result = False
    for negate, regex in rules:
        if any(regex.match("/".join(parts[:n])) for n in range(1, len(parts) + 1)):
            result = not negate
    return result


def test_dockerignore_keeps_what_the_image_needs() -> None:
    rules = dockerignore()
    packages = [p.rstrip("*") for p in PYPROJECT["tool"]["setuptools"]["packages"]["find"]["include"]]
    needed = ["pyproject.toml", PYPROJECT["project"]["readme"]]
    for package in packages:
        for path in (ROOT / package).rglob("*"):
            if path.is_file() and "__pycache__" not in path.parts and path.suffix != ".pyc":
                needed.append(path.relative_to(ROOT).as_posix())
    assert any(p.endswith(".toml") and "/data/" in p for p in needed)  # the package data is seen
    assert any("/models/" in p for p in needed)
    excluded = [p for p in needed if ignored(p, rules)]
    assert not excluded, f".dockerignore excludes files the image needs: {excluded[:5]}"


@pytest.mark.parametrize(
    "path",
    [
        ".venv/bin/python",
        ".git/HEAD",
        "quav_sitl/__pycache__/cli.cpython-311.pyc",
        "quav_sitl.egg-info/PKG-INFO",
        "build/lib/quav_sitl/cli.py",
        "dist/quav_sitl-0.1.0.tar.gz",
        ".pytest_cache/README.md",
        ".ruff_cache/CACHEDIR.TAG",
        ".hypothesis/examples/x",
        "tests/test_cli.py",
        "run.npz",
        "out/flight.npz",
        "data.csv",
        "model/model.safetensors",
        ".env",
    ],
)
def test_dockerignore_excludes(path: str) -> None:
    assert ignored(path, dockerignore())


def test_dockerfile_compiles_the_kernels_at_build_time_for_any_cpu() -> None:
    """numba keys its cache on the CPU: the image's cache is built for a generic CPU, and the containers
    ask for the same, so that no container compiles on a first start."""
    instructions = dockerfile_instructions()
    env = " ".join(args for kind, args in instructions if kind == "ENV")
    assert re.search(r"(^|\s)NUMBA_CPU_NAME=generic(\s|$)", env)
    cache = re.search(r"(^|\s)NUMBA_CACHE_DIR=(\S+)", env)
    assert cache and not cache[2].startswith("/tmp"), "the cache lives where a tmpfs does not hide it"
    kinds = [kind for kind, _ in instructions]
    install_at = next(
        k for k, (kind, args) in enumerate(instructions)
        if kind == "RUN" and any("." in words for words in _pip_installs(args))
    )  # fmt: skip
    warm = [k for k, (kind, args) in enumerate(instructions) if kind == "RUN" and "quav simulate" in args]
    assert warm and warm[0] > install_at, "the kernels compile after the project is installed"
    flights = instructions[warm[0]][1]
    assert "paper-time-varying" in flights and "sitl-time-varying" in flights, "paper and realistic kernels"
    assert "chmod -R a+rwX" in flights, "the container's user may add to the cache"
    assert kinds.index("USER") > warm[0]


# --- compose: host ports ---------------------------------------------------------------------------


def test_the_host_ports_are_variables_defaulting_to_the_contract(
    raw_compose: dict[str, Any], stub_path: Path
) -> None:
    """Host-side ports can be moved (e.g. by tests/docker/compose_e2e.sh, beside other users of 14550,
    14540 and 7447 on one machine); their defaults are the contract's ports."""
    zenoh = raw_compose["services"]["zenoh"]
    assert zenoh["ports"] == [f"127.0.0.1:${{QUAV_ZENOH_HOST_PORT:-{ROUTER_PORT}}}:{ROUTER_PORT}"]
    host = f"${{QUAV_GCS_HOST:-{GCS_HOST}}}"
    custom = resolve(raw_compose, CUSTOM_ENV)
    assert custom["services"]["zenoh"]["ports"] == [
        f"127.0.0.1:{CUSTOM_ENV['QUAV_ZENOH_HOST_PORT']}:{ROUTER_PORT}"
    ]
    controllers = 0
    for name, service in quav_services(raw_compose).items():
        if service["command"][0] != "controller":
            continue
        controllers += 1
        instance = int(service["command"][service["command"].index("--instance") + 1])
        v = options.vehicle_id(instance)
        own = f"QUAV_GCS_PORT_{v}"
        assert gcs_values(service["command"]) == [
            f"udpout:{host}:${{QUAV_GCS_PORT:-{options.GCS_PORT}}}",
            f"udpout:{host}:${{{own}:-{options.GCS_INSTANCE_BASE_PORT + instance}}}",
        ], name
        argv = container_argv(custom["services"][name], stub_path)
        assert list(parse(argv).gcs) == [
            f"udpout:{CUSTOM_ENV['QUAV_GCS_HOST']}:{CUSTOM_ENV['QUAV_GCS_PORT']}",
            f"udpout:{CUSTOM_ENV['QUAV_GCS_HOST']}:{CUSTOM_ENV[own]}",
        ], name
    assert controllers >= 2, "vehicle 1 and the profile's vehicle 2"


# --- compose: Compose v2 and Compose 1.29 ----------------------------------------------------------

# What Compose 1.29.2's schema (compose/config/compose_spec.json, the one it applies to a file without
# `version:`) accepts; anything else, e.g. the top-level `name:` of Compose v2, it refuses with
# "'name' does not match any of the regexes: '^x-'". Extension keys (x-...) are allowed at each level.
COMPOSE_1_29_TOP_LEVEL = {"version", "services", "networks", "volumes", "secrets", "configs"}
COMPOSE_1_29_SERVICE = {
    "blkio_config", "build", "cap_add", "cap_drop", "cgroup_parent", "command", "configs",
    "container_name", "cpu_count", "cpu_percent", "cpu_period", "cpu_quota", "cpu_rt_period",
    "cpu_rt_runtime", "cpu_shares", "cpus", "cpuset", "credential_spec", "depends_on", "deploy",
    "device_cgroup_rules", "devices", "dns", "dns_opt", "dns_search", "domainname", "entrypoint",
    "env_file", "environment", "expose", "extends", "external_links", "extra_hosts", "group_add",
    "healthcheck", "hostname", "image", "init", "ipc", "isolation", "labels", "links", "logging",
    "mac_address", "mem_limit", "mem_reservation", "mem_swappiness", "memswap_limit", "network_mode",
    "networks", "oom_kill_disable", "oom_score_adj", "pid", "pids_limit", "platform", "ports",
    "privileged", "profiles", "pull_policy", "read_only", "restart", "runtime", "scale", "secrets",
    "security_opt", "shm_size", "stdin_open", "stop_grace_period", "stop_signal", "storage_opt",
    "sysctls", "tmpfs", "tty", "ulimits", "user", "userns_mode", "volumes", "volumes_from",
    "working_dir",
}  # fmt: skip
COMPOSE_1_29_BUILD = {
    "context", "dockerfile", "args", "labels", "cache_from", "network", "target", "shm_size",
    "extra_hosts", "isolation",
}  # fmt: skip
COMPOSE_1_29_HEALTHCHECK = {"disable", "interval", "retries", "start_period", "test", "timeout"}
COMPOSE_1_29_CONDITIONS = {"service_started", "service_healthy", "service_completed_successfully"}


def _unknown(mapping: dict[str, Any], allowed: set[str]) -> set[str]:
    return {key for key in mapping if key not in allowed and not str(key).startswith("x-")}


def test_the_file_uses_only_what_compose_1_29_accepts(raw_compose: dict[str, Any]) -> None:
    assert not _unknown(raw_compose, COMPOSE_1_29_TOP_LEVEL), (
        "Compose 1.29 refuses these top-level keys (no `name:`: use -p or COMPOSE_PROJECT_NAME)"
    )
    assert "version" not in raw_compose, "no `version:`: 1.29 and v2 then both read the Compose Spec"
    for name, service in raw_compose["services"].items():
        assert not _unknown(service, COMPOSE_1_29_SERVICE), name
        if isinstance(service.get("build"), dict):
            assert not _unknown(service["build"], COMPOSE_1_29_BUILD), name
        assert not _unknown(service.get("healthcheck", {}), COMPOSE_1_29_HEALTHCHECK), name
        depends = service.get("depends_on", {})
        if isinstance(depends, dict):
            for dependency, entry in depends.items():
                # v2's `required:` and `restart:` are refused by 1.29: only `condition`
                assert set(entry) == {"condition"}, f"{name} -> {dependency}"
                assert entry["condition"] in COMPOSE_1_29_CONDITIONS, f"{name} -> {dependency}"
    for text in strings(raw_compose):
        for variable, op, _ in variables(text):
            # 1.29 interpolates ${V}, ${V:-x}, ${V-x}, ${V:?x}, ${V?x}, not v2's ${V:+x} / ${V+x}
            assert op in (None, ":-", "-", ":?", "?"), f"${{{variable}{op}...}}"


def _compose_commands() -> list[tuple[str, list[str]]]:
    found: list[tuple[str, list[str]]] = []
    if shutil.which("docker-compose"):
        found.append(("docker-compose", ["docker-compose"]))
    if shutil.which("docker"):
        try:
            done = subprocess.run(["docker", "compose", "version"], capture_output=True, timeout=30)
        except (OSError, subprocess.TimeoutExpired):
            done = None
        if done is not None and done.returncode == 0:
            found.append(("docker compose", ["docker", "compose"]))
    return found


@pytest.mark.parametrize("env", [{}, CUSTOM_ENV], ids=["defaults", "custom"])
@pytest.mark.parametrize("profile", [[], ["--profile", "vehicle2"]], ids=["default", "vehicle2"])
def test_the_installed_compose_accepts_the_file(env: dict, profile: list[str]) -> None:
    """`config -q` of each installed Compose (docker-compose 1.29 and/or the v2 plugin) passes."""
    commands = _compose_commands()
    if not commands:
        pytest.skip("neither docker-compose nor the docker compose plugin is installed")
    environment = {k: v for k, v in os.environ.items() if not k.startswith(("QUAV_", "COMPOSE_"))}
    environment.update(env)
    for label, command in commands:
        done = subprocess.run(
            [*command, "-f", str(COMPOSE), *profile, "config", "-q"],
            cwd=ROOT,
            env=environment,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert done.returncode == 0, f"{label} refuses docker-compose.yml: {done.stderr.strip()}"


# --- the end-to-end script (opt-in) ----------------------------------------------------------------

E2E_SCRIPT = ROOT / "tests" / "docker" / "compose_e2e.sh"


def test_the_e2e_script_is_opt_in_and_uses_free_ports() -> None:
    text = E2E_SCRIPT.read_text(encoding="utf-8")
    assert text.startswith("#!/usr/bin/env bash\n")
    bash = shutil.which("bash")
    if bash is not None:
        assert subprocess.run([bash, "-n", str(E2E_SCRIPT)], timeout=30).returncode == 0
    for name in ("QUAV_ZENOH_HOST_PORT", "QUAV_GCS_PORT", "QUAV_GCS_PORT_1"):
        match = re.search(rf"^export {name}=\$\{{{name}:-(\d+)\}}$", text, re.M)
        assert match, f"the script sets {name}"
        assert int(match[1]) not in (ROUTER_PORT, options.GCS_PORT, options.GCS_INSTANCE_BASE_PORT), name
    assert re.search(r"^trap .* EXIT$", text, re.M), "the stack comes down however the script ends"


@pytest.mark.skipif(os.environ.get("QUAV_DOCKER_E2E") != "1", reason="opt-in: QUAV_DOCKER_E2E=1")
@pytest.mark.skipif(shutil.which("docker") is None, reason="needs docker")
@pytest.mark.timeout(2400)  # a build after a source edit re-runs the numba warm-up: minutes on 2 cores
def test_compose_e2e() -> None:
    """Build, start, see heartbeats and forecasts on the host, stop (tests/docker/compose_e2e.sh)."""
    script = subprocess.Popen(["bash", str(E2E_SCRIPT)], cwd=ROOT, start_new_session=True)
    try:
        returncode = script.wait(timeout=2100)
    except subprocess.TimeoutExpired:
        os.killpg(script.pid, signal.SIGTERM)  # the script and its compose; its trap brings the stack down
        try:
            script.wait(timeout=180)
        except subprocess.TimeoutExpired:
            os.killpg(script.pid, signal.SIGKILL)
            script.wait()
        pytest.fail("tests/docker/compose_e2e.sh did not finish in 2100 s")
    assert returncode == 0
