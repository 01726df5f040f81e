# The quav SITL stack in containers (docs/design.md §2, §6, §9): what `quav up` runs as processes, as services.
#
#   docker compose up --build     build the image (Dockerfile) and start the stack; Ctrl-C stops it
#   docker compose down           stop and remove it
#
# Runs on Compose v2 (`docker compose`) and on Compose 1.29 (`docker-compose`, e.g. Debian bookworm's
# with its engine 20.10): it uses only keys both accept (tests/test_compose.py holds it to them, and runs
# `docker-compose config -q` on it where that is installed). So there is no top-level `name:`, which 1.29
# refuses: the project is named after this directory unless `-p NAME` or COMPOSE_PROJECT_NAME says
# otherwise (e.g. COMPOSE_PROJECT_NAME=quav). `host-gateway` needs Docker engine 20.10 or later.
# tests/docker/compose_e2e.sh runs the stack end to end (opt-in, needs Docker).
#
# Services, one process each, all but the router from the Dockerfile's image (entrypoint `quav`):
#   zenoh       the zenoh router (eclipse/zenoh, the release of the image's eclipse-zenoh Python package),
#               listening on tcp/0.0.0.0:7447 inside the compose network, multicast scouting off;
#               published to the host on 127.0.0.1:7447 (QUAV_ZENOH_HOST_PORT) only, so on the host
#               `quav alerts` (its default endpoint is tcp/127.0.0.1:7447; `--zenoh-connect
#               tcp/localhost:7447` also works over IPv4) and `quav record` see the stack's keys.
#   plant       quav plant --instance 0: PX4's simulator protocol on TCP 4560, bound to 0.0.0.0 inside the
#               compose network (not published to the host).
#   controller  quav controller --instance 0 --host plant: flies the plant in lockstep; MAVLink to the
#               host's ground stations, UDP 14550 (QGroundControl's default; QUAV_GCS_PORT) and 14540
#               (MAVSDK's udp://:14540; QUAV_GCS_PORT_1), at host.docker.internal (mapped to the host
#               by extra_hosts: host-gateway).
#               Linux: a host firewall must let UDP in from the Docker bridge networks.
#   predictor   quav predictor: forecasts every vehicle's tracking error, publishes quav/{v}/forecast and
#               quav/{v}/alerts.
# Start order (depends_on, condition: service_healthy): zenoh, then plant and predictor, then controller
# (as `quav up`: the predictor is up before the first tick; no sim time passes before the controller's
# first answer, so it forecasts each flight from t = 0).
#
# Environment variables, read from the shell or a .env file beside this file (NAME=default):
#   QUAV_SCENARIO=sitl-time-varying   scenario the plant and the controller fly (a shipped name, or a
#                                     TOML path inside the containers, e.g. on a mounted volume)
#   QUAV_SPEED=1.0                    the plant's pacing, a sim/wall ratio or `max`. Real time here,
#                                     unlike `quav up` (max): this stack is for watching and flying
#                                     with a ground station, whose streams, heartbeats and link-loss
#                                     timeouts run on wall time; at max a 60 s flight is over in a few
#                                     seconds. QUAV_SPEED=max for batch runs.
#   QUAV_STATE_SOURCE=estimate        what the controller flies on: estimate (its estimator) or truth
#   QUAV_DURATION=                    sim seconds of each run; empty: the scenario's own duration_s
#                                     (60 s for sitl-time-varying). Given to the plant only (which
#                                     ends the runs; the controller follows the plant's resets), and
#                                     only when set: the plant's entrypoint adds `--duration` then.
#   QUAV_REPEAT=0                     runs the plant flies before it exits (0: forever, a new run_id
#                                     each time). A plant that exits 0 is not restarted, so a bounded
#                                     batch is e.g.
#                                       QUAV_REPEAT=1 QUAV_SPEED=max docker compose up --exit-code-from plant
#   QUAV_MODEL=                       the predictor's model directory inside its container; empty: the
#                                     model shipped in the package. Mount your own in an override file,
#                                     e.g. `volumes: ["./model:/models/mine:ro"]` and QUAV_MODEL=/models/mine
#   QUAV_GCS_HOST=host.docker.internal  where the controllers send MAVLink (UDP 14550 and 14540+i)
#   QUAV_GCS_PORT=14550               the ground-station port every controller sends to (QGroundControl's
#                                     default; all vehicles share it, as in PX4's multi-vehicle SITL)
#   QUAV_GCS_PORT_1=14540             vehicle 1's own ground-station port (MAVSDK's udp://:14540)
#   QUAV_GCS_PORT_2=14541             vehicle 2's own one (profile vehicle2)
#   QUAV_ZENOH_HOST_PORT=7447         the host port (on 127.0.0.1) the router's 7447 is published on
#   QUAV_LOG_LEVEL=INFO               log level of every quav process (DEBUG, INFO, WARNING, ERROR)
#
# Several vehicles. Vehicle 2 is defined below under the profile `vehicle2`:
#   docker compose --profile vehicle2 up --build
# adds plant-2 (quav plant --instance 1: TCP 4561, vehicle id and MAVLink sysid 2, zenoh keys quav/2/...)
# and controller-2 (--instance 1 --host plant-2; ground stations on UDP 14550, shared by all vehicles as
# in PX4's multi-vehicle SITL, and 14541). The one predictor serves every vehicle. For vehicle k+1 copy
# that pair as plant-(k+1) / controller-(k+1) with --instance k, --host plant-(k+1), the second --gcs
# on port 14540+k (a variable QUAV_GCS_PORT_(k+1) with that default) and the healthcheck ports 4560+k.
# (Every vehicle flies the scenario from the same start point: spawn offsets are not implemented yet.)
#
# Healthchecks read the container's own /proc/net/tcp and make no connection: a TCP connect to the
# plant's port would be taken for a controller (the plant serves one at a time and logs each one).
#   zenoh: a socket listening on 7447 (the image is Alpine with busybox: no python, no curl; its REST
#   plugin is off unless --rest-http-port is given, and an HTTP API is not worth opening for this).
#   plant: a socket listening on 4560+i. controller: a connection established to the plant's 4560+i
#   (the lockstep link is up). predictor: a connection established to the router's 7447 (its session
#   opens after the model is loaded, just before it subscribes).
# Restart: the router and the predictor unless-stopped; the plant and the controllers on-failure (a
# plant exits 0 once its runs are flown, and stays down).

x-quav-image: &quav-image
  build:
    context: .
    dockerfile: Dockerfile
  image: quav-sitl:local
  init: true

# The healthcheck of the quav services: `python -c <this> listen PORT` exits 0 if the container has a TCP
# socket listening on local port PORT, `connected PORT` if it has one established to remote port PORT.
x-tcp-check: &tcp-check |
  import sys
  mode, port = sys.argv[1], int(sys.argv[2])
  state, column = {"listen": ("0A", 1), "connected": ("01", 2)}[mode]
  rows = []
  for name in ("/proc/net/tcp", "/proc/net/tcp6"):
      try:
          with open(name) as table:
              rows += [line.split() for line in table.readlines()[1:]]
      except OSError:
          pass
  found = any(r[3] == state and int(r[column].rsplit(":", 1)[1], 16) == port for r in rows)
  sys.exit(0 if found else 1)

# `quav plant` adds --duration only when QUAV_DURATION is set (`--duration ""` would be an error).
x-plant-entrypoint: &plant-entrypoint
  - /bin/sh
  - -c
  - 'exec quav "$$@" $${QUAV_DURATION:+--duration "$$QUAV_DURATION"}'
  - quav

services:
  zenoh:
    image: eclipse/zenoh:1.10.2
    init: true
    restart: unless-stopped
    command:
      - --listen
      - tcp/0.0.0.0:7447
      - --no-multicast-scouting
    ports:
      - "127.0.0.1:${QUAV_ZENOH_HOST_PORT:-7447}:7447"
    healthcheck:
      # 1D17 is 7447 in hex; 0A is TCP_LISTEN.
      test: ["CMD-SHELL", "grep -qE ':1D17 [0-9A-F]+:[0-9A-F]+ 0A ' /proc/net/tcp"]
      interval: 2s
      timeout: 2s
      retries: 5
      start_period: 10s

  plant:
    <<: *quav-image
    restart: on-failure
    entrypoint: *plant-entrypoint
    command:
      - plant
      - --instance
      - "0"
      - --host
      - "0.0.0.0"
      - --scenario
      - "${QUAV_SCENARIO:-sitl-time-varying}"
      - --speed
      - "${QUAV_SPEED:-1.0}"
      - --repeat
      - "${QUAV_REPEAT:-0}"
      - --zenoh-connect
      - tcp/zenoh:7447
      - --log-level
      - "${QUAV_LOG_LEVEL:-INFO}"
    environment:
      QUAV_DURATION: "${QUAV_DURATION:-}"
    healthcheck:
      test: ["CMD", "python", "-c", *tcp-check, "listen", "4560"]
      interval: 2s
      timeout: 2s
      retries: 5
      start_period: 30s
    depends_on:
      zenoh:
        condition: service_healthy

  controller:
    <<: *quav-image
    restart: on-failure
    command:
      - controller
      - --instance
      - "0"
      - --host
      - plant
      - --scenario
      - "${QUAV_SCENARIO:-sitl-time-varying}"
      - --state-source
      - "${QUAV_STATE_SOURCE:-estimate}"
      - --gcs
      - "udpout:${QUAV_GCS_HOST:-host.docker.internal}:${QUAV_GCS_PORT:-14550}"
      - --gcs
      - "udpout:${QUAV_GCS_HOST:-host.docker.internal}:${QUAV_GCS_PORT_1:-14540}"
      - --zenoh-connect
      - tcp/zenoh:7447
      - --log-level
      - "${QUAV_LOG_LEVEL:-INFO}"
    extra_hosts:
      - "host.docker.internal:host-gateway"
    healthcheck:
      test: ["CMD", "python", "-c", *tcp-check, "connected", "4560"]
      interval: 2s
      timeout: 2s
      retries: 5
      start_period: 30s
    depends_on:
      zenoh:
        condition: service_healthy
      plant:
        condition: service_healthy
      predictor:
        condition: service_healthy

  predictor:
    <<: *quav-image
    restart: unless-stopped
    # `quav predictor` adds --model only when QUAV_MODEL is set (empty: the packaged model).
    entrypoint:
      - /bin/sh
      - -c
      - 'exec quav "$$@" $${QUAV_MODEL:+--model "$$QUAV_MODEL"}'
      - quav
    command:
      - predictor
      - --zenoh-connect
      - tcp/zenoh:7447
      - --log-level
      - "${QUAV_LOG_LEVEL:-INFO}"
    environment:
      QUAV_MODEL: "${QUAV_MODEL:-}"
    healthcheck:
      test: ["CMD", "python", "-c", *tcp-check, "connected", "7447"]
      interval: 2s
      timeout: 2s
      retries: 5
      start_period: 120s  # importing torch and loading the model come first
    depends_on:
      zenoh:
        condition: service_healthy

  # Vehicle 2 (instance 1): `docker compose --profile vehicle2 up`.
  plant-2:
    <<: *quav-image
    profiles: [vehicle2]
    restart: on-failure
    entrypoint: *plant-entrypoint
    command:
      - plant
      - --instance
      - "1"
      - --host
      - "0.0.0.0"
      - --scenario
      - "${QUAV_SCENARIO:-sitl-time-varying}"
      - --speed
      - "${QUAV_SPEED:-1.0}"
      - --repeat
      - "${QUAV_REPEAT:-0}"
      - --zenoh-connect
      - tcp/zenoh:7447
      - --log-level
      - "${QUAV_LOG_LEVEL:-INFO}"
    environment:
      QUAV_DURATION: "${QUAV_DURATION:-}"
    healthcheck:
      test: ["CMD", "python", "-c", *tcp-check, "listen", "4561"]
      interval: 2s
      timeout: 2s
      retries: 5
      start_period: 30s
    depends_on:
      zenoh:
        condition: service_healthy

  controller-2:
    <<: *quav-image
    profiles: [vehicle2]
    restart: on-failure
    command:
      - controller
      - --instance
      - "1"
      - --host
      - plant-2
      - --scenario
      - "${QUAV_SCENARIO:-sitl-time-varying}"
      - --state-source
      - "${QUAV_STATE_SOURCE:-estimate}"
      - --gcs
      - "udpout:${QUAV_GCS_HOST:-host.docker.internal}:${QUAV_GCS_PORT:-14550}"
      - --gcs
      - "udpout:${QUAV_GCS_HOST:-host.docker.internal}:${QUAV_GCS_PORT_2:-14541}"
      - --zenoh-connect
      - tcp/zenoh:7447
      - --log-level
      - "${QUAV_LOG_LEVEL:-INFO}"
    extra_hosts:
      - "host.docker.internal:host-gateway"
    healthcheck:
      test: ["CMD", "python", "-c", *tcp-check, "connected", "4561"]
      interval: 2s
      timeout: 2s
      retries: 5
      start_period: 30s
    depends_on:
      zenoh:
        condition: service_healthy
      plant-2:
        condition: service_healthy
      predictor:
        condition: service_healthy
