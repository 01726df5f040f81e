#!/usr/bin/env bash
# End-to-end check of docker-compose.yml in real containers (issue 23 item 7). Opt-in: run by hand, or by
# CI where Docker is there; pytest runs it (tests/test_compose.py::test_compose_e2e) only with docker
# installed and QUAV_DOCKER_E2E=1.
#
#   bash tests/docker/compose_e2e.sh
#   QUAV_DOCKER_E2E=1 .venv/bin/python -m pytest tests/test_compose.py -k e2e
#
# What it does, from the repository root:
#   1. builds the image once (`COMPOSE build plant`: every quav service has that build and image; the
#      layer cache keeps torch and the dependencies, so a source edit re-runs only the project's install
#      and the numba warm-up, a few minutes on 2 cores);
#   2. brings the stack up detached (`COMPOSE up -d --no-build`: zenoh, plant, controller, predictor)
#      and waits until every service's healthcheck says healthy;
#   3. a ground station on the host: pymavlink from .venv listens on the host's UDP ports the controller
#      sends to (QUAV_GCS_PORT and QUAV_GCS_PORT_1) and must see HEARTBEATs from vehicle 1;
#   4. a zenoh subscriber on the host: `quav alerts --forecasts` from .venv, connected to the router's
#      published port (tcp/127.0.0.1:QUAV_ZENOH_HOST_PORT), must see forecasts on quav/*/forecast;
#   5. prints what it saw and brings the stack down (`COMPOSE down`, in a trap on EXIT, so also on a
#      failure or Ctrl-C; on a failure it first prints the services' last log lines).
# Exit 0 if every check passed.
#
# Host ports: other users of this machine may hold the defaults (UDP 14550, 14540, TCP 7447), so this
# script moves the stack's host side to other ports through the compose file's variables; it also runs
# as its own compose project, so that it touches no other stack's containers. Variables (NAME=default):
#   QUAV_ZENOH_HOST_PORT=17447, QUAV_GCS_PORT=24550, QUAV_GCS_PORT_1=24540 (see below);
#   COMPOSE_PROJECT_NAME=quav-e2e;
#   QUAV_COMPOSE=           the compose command; empty: `docker compose` (v2) if the plugin is
#                           installed, else `docker-compose` (e.g. Debian's 1.29)
#   QUAV_E2E_PYTHON=.venv/bin/python  the host's Python with pymavlink and zenoh
#   QUAV_E2E_QUAV=                    the host's `quav`; empty: the one beside QUAV_E2E_PYTHON
#   QUAV_E2E_UP_TIMEOUT=300           seconds for every service to be healthy
#   QUAV_E2E_WAIT=90                  seconds to wait for each of the heartbeats and the forecasts
#   QUAV_E2E_KEEP=                    1: leave the stack up at the end (then `COMPOSE down` by hand)
# Every other variable of docker-compose.yml (QUAV_SCENARIO, QUAV_SPEED, ...) is passed through.
#
# Without Docker Hub (as on the machine this was first run on), the two public images that the
# Dockerfile (FROM python:3.11-slim-bookworm) and docker-compose.yml (image: eclipse/zenoh:1.10.2) name
# must exist locally under those names before the run. The stand-ins it was run with were built by
#
#   apt-get update && apt-get install -y docker.io docker-compose debootstrap
#   nohup setsid dockerd > /tmp/dockerd.log 2>&1 &
#   bash tests/docker/build_standins.sh
#
# which runs these commands (see that script for the files it writes):
#   debootstrap --variant=minbase --include=python3,python3-pip,python3-venv,ca-certificates \
#       bookworm /tmp/quav-standins/rootfs http://deb.debian.org/debian
#   # into the rootfs: the host pip's CA bundle (`pip config list`: cert) as
#   # /etc/ssl/certs/host-ca-bundle.crt; torch-2.13.0+cpu-cp311-*.whl from the host pip's find-links dir
#   # into /wheels; /etc/pip.conf with break-system-packages = true, index-url = https://pypi.org/simple,
#   # cert = that bundle, find-links = /wheels; /usr/local/bin/pip, a wrapper that drops `--index-url`
#   # (download.pytorch.org is unreachable) and runs python3 -m pip; /usr/local/bin/python -> python3
#   tar -C /tmp/quav-standins/rootfs -c . | docker import \
#       --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
#       --change 'CMD ["python3"]' - python:3.11-slim-bookworm
#   # the router: FROM python:3.11-slim-bookworm, RUN pip install eclipse-zenoh==1.10.2, and a zenohd.py
#   # that opens a zenoh-python session in router mode on --listen's endpoints, multicast scouting off
#   # with --no-multicast-scouting, until SIGTERM; ENTRYPOINT ["python", "-u", "/zenohd.py"]
#   docker build -t eclipse/zenoh:1.10.2 /tmp/quav-standins/router
#
# The stand-ins are local only: never push them, and commit neither them nor the rootfs. With Docker
# Hub reachable, skip all of that: `COMPOSE build` pulls python:3.11-slim-bookworm and `COMPOSE up`
# pulls eclipse/zenoh:1.10.2.
set -euo pipefail

cd "$(dirname "$0")/../.."

export COMPOSE_PROJECT_NAME=${COMPOSE_PROJECT_NAME:-quav-e2e}
export QUAV_ZENOH_HOST_PORT=${QUAV_ZENOH_HOST_PORT:-17447}
export QUAV_GCS_PORT=${QUAV_GCS_PORT:-24550}
export QUAV_GCS_PORT_1=${QUAV_GCS_PORT_1:-24540}
python=${QUAV_E2E_PYTHON:-.venv/bin/python}
quav=${QUAV_E2E_QUAV:-$(dirname "$python")/quav}
up_timeout=${QUAV_E2E_UP_TIMEOUT:-300}
wait_s=${QUAV_E2E_WAIT:-90}

if [ -n "${QUAV_COMPOSE:-}" ]; then
    read -r -a compose <<< "$QUAV_COMPOSE"
elif docker compose version > /dev/null 2>&1; then
    compose=(docker compose)
elif command -v docker-compose > /dev/null; then
    compose=(docker-compose)
else
    echo "compose_e2e: neither \`docker compose\` nor docker-compose is installed" >&2
    exit 2
fi
services=(zenoh plant controller predictor)

say() { printf '[compose_e2e %s] %s\n' "$(date -u +%H:%M:%S)" "$*"; }

passed=0
finish() {
    local status=$?
    trap - EXIT INT TERM
    if [ "$status" -ne 0 ] || [ "$passed" -ne 1 ]; then
        say "FAILED (exit $status); the services' last log lines:"
        "${compose[@]}" logs --no-color --tail 30 2>&1 || true
    fi
    if [ "${QUAV_E2E_KEEP:-}" = 1 ]; then
        say "leaving the stack up (QUAV_E2E_KEEP=1): ${compose[*]} down"
    else
        say "bringing the stack down"
        "${compose[@]}" down --remove-orphans --timeout 20 2>&1 || true
    fi
    if [ "$status" -eq 0 ] && [ "$passed" -eq 1 ]; then
        say "PASSED"
    fi
    exit "$status"
}
trap finish EXIT
trap 'exit 130' INT TERM

say "compose: ${compose[*]} ($("${compose[@]}" version --short 2>/dev/null || "${compose[@]}" version | head -1))"
say "docker: $(docker version --format 'client {{.Client.Version}}, engine {{.Server.Version}}')"
say "project $COMPOSE_PROJECT_NAME; host ports: zenoh tcp/127.0.0.1:$QUAV_ZENOH_HOST_PORT," \
    "ground stations udp $QUAV_GCS_PORT and $QUAV_GCS_PORT_1"
"$python" -c "import pymavlink, zenoh" || { echo "compose_e2e: $python lacks pymavlink or zenoh" >&2; exit 2; }
"${compose[@]}" config -q

# Every quav service has the same build and image (quav-sitl:local): build it once, through one service
# (Compose 1.29 would build it once per service, again for each that sees a changed source).
say "building the image"
"${compose[@]}" build plant
say "bringing the stack up"
"${compose[@]}" up -d --no-build

say "waiting (up to ${up_timeout}s) for ${services[*]} to be healthy"
deadline=$((SECONDS + up_timeout))
while :; do
    states=()
    healthy=0
    for service in "${services[@]}"; do
        id=$("${compose[@]}" ps -q "$service" 2>/dev/null | head -1)
        state=$( [ -n "$id" ] && docker inspect --format '{{.State.Status}}/{{if .State.Health}}{{.State.Health.Status}}{{else}}none{{end}}' "$id" 2>/dev/null || echo missing)
        states+=("$service=$state")
        [ "$state" = running/healthy ] && healthy=$((healthy + 1))
    done
    if [ "$healthy" -eq "${#services[@]}" ]; then
        say "healthy: ${states[*]}"
        break
    fi
    if [ "$SECONDS" -ge "$deadline" ]; then
        say "not healthy after ${up_timeout}s: ${states[*]}"
        exit 1
    fi
    sleep 3
done
"${compose[@]}" ps

say "ground station on the host: HEARTBEATs on udp $QUAV_GCS_PORT and $QUAV_GCS_PORT_1"
"$python" - "$QUAV_GCS_PORT" "$QUAV_GCS_PORT_1" "$wait_s" <<'PY'
import sys
import time

from pymavlink import mavutil

*ports, wait_s = sys.argv[1:]
failed = False
for port in ports:
    link = mavutil.mavlink_connection(f"udpin:0.0.0.0:{port}", source_system=255, source_component=190)
    deadline = time.monotonic() + float(wait_s)
    beats = []
    while len(beats) < 3 and time.monotonic() < deadline:
        msg = link.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
        if msg is not None and msg.get_srcSystem() == 1 and msg.type != mavutil.mavlink.MAV_TYPE_GCS:
            beats.append((time.monotonic(), msg))
    if len(beats) < 3:
        print(f"  udp {port}: {len(beats)} HEARTBEATs from sysid 1 in {wait_s} s: FAIL", flush=True)
        failed = True
    else:
        msg = beats[-1][1]
        period = (beats[-1][0] - beats[0][0]) / (len(beats) - 1)
        print(
            f"  udp {port}: {len(beats)} HEARTBEATs from sysid {msg.get_srcSystem()} comp "
            f"{msg.get_srcComponent()}, every {period:.2f} s: type {msg.type} "
            f"({mavutil.mavlink.enums['MAV_TYPE'][msg.type].name}), autopilot {msg.autopilot} "
            f"({mavutil.mavlink.enums['MAV_AUTOPILOT'][msg.autopilot].name}), base_mode {msg.base_mode:#04x}, "
            f"custom_mode {msg.custom_mode:#010x}, system_status {msg.system_status}, "
            f"mode {link.flightmode}",
            flush=True,
        )
    link.close()
sys.exit(1 if failed else 0)
PY

say "zenoh subscriber on the host: quav alerts --forecasts --zenoh-connect tcp/127.0.0.1:$QUAV_ZENOH_HOST_PORT"
lines=$(mktemp)
status=0
"$quav" alerts --forecasts --zenoh-connect "tcp/127.0.0.1:$QUAV_ZENOH_HOST_PORT" \
    --max-messages 5 --max-runtime "$wait_s" > "$lines" || status=$?
"$python" - "$lines" "$status" <<'PY'
import json
import sys

path, status = sys.argv[1], int(sys.argv[2])
records = [json.loads(line) for line in open(path, encoding="utf-8") if line.strip()]
forecasts = [r for r in records if "err_norm_pred_m" in r]
for r in records[:5]:
    if "err_norm_pred_m" in r:
        preds = r["err_norm_pred_m"]
        print(
            f"  forecast: vehicle {r['vehicle']} run {r['run_id']} t {r['t_s']:.2f} s, horizon "
            f"{r['horizon_s']} s, {len(preds)} steps of {r['dt_s']} s, predicted error "
            f"{min(preds):.3f}..{max(preds):.3f} m, model {r['model']}",
            flush=True,
        )
    else:
        print(f"  alert: {json.dumps(r)}", flush=True)
print(f"  {len(records)} messages, {len(forecasts)} forecasts (quav alerts exit {status})", flush=True)
sys.exit(0 if forecasts else 1)
PY
rm -f "$lines"

passed=1
