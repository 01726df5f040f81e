#!/usr/bin/env bash
# Builds LOCAL STAND-INS for the two public base images the stack uses, for a machine that cannot reach
# Docker Hub (see tests/docker/compose_e2e.sh): nothing here is committed or pushed, and the Dockerfile
# and docker-compose.yml keep naming the public images. Run as root (debootstrap, docker):
#
#   bash tests/docker/build_standins.sh
#
#   python:3.11-slim-bookworm   the Dockerfile's FROM: a Debian bookworm rootfs from debootstrap with
#                               Debian's Python 3.11 (`python` = /usr/bin/python3) and pip, imported
#                               with `docker import`. Its pip trusts this machine's CA bundle (the file
#                               that the host's `pip config list` names as `cert`), uses PyPI as its
#                               index, and finds torch's CPU wheel in /wheels: download.pytorch.org is
#                               unreachable, so a pip wrapper drops the Dockerfile's `--index-url` and
#                               the local wheel (the host's pip find-links dir) is installed instead.
#   eclipse/zenoh:ROUTER        the router service's image (ROUTER: the tag in docker-compose.yml):
#                               FROM the python stand-in, with eclipse-zenoh==ROUTER from PyPI and a
#                               short zenohd stand-in (zenoh-python in router mode) that takes the
#                               two zenohd options the compose file passes, --listen ENDPOINT and
#                               --no-multicast-scouting. /bin/sh, grep and /proc/net/tcp are there
#                               for the router's healthcheck.
#
# Needs: apt-get install -y debootstrap docker.io; a running dockerd. Variables (NAME=default):
#   QUAV_STANDIN_DIR=/tmp/quav-standins     work dir (the rootfs, about 400 MB, is left there)
#   QUAV_STANDIN_MIRROR=http://deb.debian.org/debian
#   QUAV_STANDIN_CA=                        CA bundle; empty: the host pip's `cert`
#   QUAV_STANDIN_TORCH_WHEEL=               torch wheel; empty: torch-2.13.0+cpu-cp311-* in the host
#                                           pip's find-links dir
set -euo pipefail

repo=$(cd "$(dirname "$0")/../.." && pwd)
work=${QUAV_STANDIN_DIR:-/tmp/quav-standins}
mirror=${QUAV_STANDIN_MIRROR:-http://deb.debian.org/debian}
router_tag=$(sed -nE 's/^ *image: *eclipse\/zenoh:([0-9.]+) *$/\1/p' "$repo/docker-compose.yml")
[ -n "$router_tag" ] || { echo "no eclipse/zenoh:X.Y.Z image in docker-compose.yml" >&2; exit 1; }
pip_config=$("$repo/.venv/bin/pip" config list 2>/dev/null || pip config list)
pip_value() { printf '%s\n' "$pip_config" | sed -nE "s/^[^=]*\.$1='([^']*)'.*/\1/p" | head -1; }
ca=${QUAV_STANDIN_CA:-$(pip_value cert)}
wheel=${QUAV_STANDIN_TORCH_WHEEL:-$(ls "$(pip_value find-links)"/torch-2.13.0+cpu-cp311-*.whl | head -1)}
echo "CA bundle $ca; torch wheel $wheel; router eclipse/zenoh:$router_tag"

# 1. python:3.11-slim-bookworm
rootfs=$work/rootfs
rm -rf "$rootfs" && mkdir -p "$work"
debootstrap --variant=minbase --include=python3,python3-pip,python3-venv,ca-certificates \
    bookworm "$rootfs" "$mirror" > "$work/debootstrap.log" 2>&1 \
    || { tail -20 "$work/debootstrap.log"; exit 1; }
cp "$ca" "$rootfs/etc/ssl/certs/host-ca-bundle.crt"
mkdir -p "$rootfs/wheels" && cp "$wheel" "$rootfs/wheels/"
cat > "$rootfs/etc/pip.conf" <<'CONF'
[global]
break-system-packages = true
index-url = https://pypi.org/simple
cert = /etc/ssl/certs/host-ca-bundle.crt
find-links = /wheels
default-timeout = 180
CONF
cat > "$rootfs/usr/local/bin/pip" <<'PIP'
#!/bin/sh
# STAND-IN ONLY: download.pytorch.org is unreachable here; drop --index-url, pip.conf's /wheels has torch.
args=""
skip=0
for a in "$@"; do
  if [ $skip = 1 ]; then skip=0; continue; fi
  case "$a" in
    --index-url) skip=1; echo "[stand-in pip] dropping --index-url <next arg>" >&2; continue;;
    --index-url=*) echo "[stand-in pip] dropping $a" >&2; continue;;
  esac
  args="$args $(printf '%s' "$a" | sed "s/'/'\\\\''/g; s/^/'/; s/\$/'/")"
done
eval "exec /usr/bin/python3 -m pip $args"
PIP
chmod 755 "$rootfs/usr/local/bin/pip"
ln -sf pip "$rootfs/usr/local/bin/pip3"
ln -sf /usr/bin/python3 "$rootfs/usr/local/bin/python"
tar -C "$rootfs" -c . | docker import \
    --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'CMD ["python3"]' - python:3.11-slim-bookworm

# 2. eclipse/zenoh:$router_tag
router=$work/router
rm -rf "$router" && mkdir -p "$router"
cat > "$router/zenohd.py" <<'PY'
"""STAND-IN for eclipse/zenoh's zenohd: a zenoh-python session in router mode."""
import json, signal, sys, threading

import zenoh

args = sys.argv[1:]
listen = [args[k + 1] for k, a in enumerate(args[:-1]) if a in ("-l", "--listen")]
config = zenoh.Config()
config.insert_json5("mode", '"router"')
config.insert_json5("listen/endpoints", json.dumps(listen or ["tcp/[::]:7447"]))
config.insert_json5("scouting/multicast/enabled", "false" if "--no-multicast-scouting" in args else "true")
session = zenoh.open(config)
print(f"zenohd stand-in: zenoh-python router {session.info.zid()} listening on {listen}", flush=True)
stop = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: stop.set())
signal.signal(signal.SIGINT, lambda *_: stop.set())
stop.wait()
session.close()
PY
cat > "$router/Dockerfile" <<DOCKERFILE
FROM python:3.11-slim-bookworm
RUN pip install --no-cache-dir eclipse-zenoh==$router_tag
COPY zenohd.py /zenohd.py
ENTRYPOINT ["python", "-u", "/zenohd.py"]
DOCKERFILE
docker build -q -t "eclipse/zenoh:$router_tag" "$router"
docker images --format '{{.Repository}}:{{.Tag}} {{.ID}} {{.Size}}' python:3.11-slim-bookworm
docker images --format '{{.Repository}}:{{.Tag}} {{.ID}} {{.Size}}' "eclipse/zenoh:$router_tag"
