# The quav SITL stack as one image: `quav` is the entrypoint, the subcommand is the container's command
# (docker-compose.yml runs `quav plant`, `quav controller` and `quav predictor` from it).
#
#   docker build -t quav-sitl:local .
#   docker run --rm quav-sitl:local --help
#   docker run --rm quav-sitl:local simulate --scenario hover --duration 5 --out /tmp/run.npz
#
# Layers, least often changed first, so that editing the sources reuses the torch and dependency layers:
#   1. PyTorch 2.13.0 from PyTorch's CPU wheel index, BEFORE anything else: the project's range
#      torch>=2.2,<2.14 resolved on PyPI would pull a multi-GB CUDA build.
#   2. The project's other dependencies, read from pyproject.toml alone (re-run only when it changes),
#      with the zenoh Python package pinned to the release of the eclipse/zenoh router image that
#      docker-compose.yml runs (docs/design.md §6; tests/test_compose.py holds the two equal).
#   3. The project itself with pip from the build context (no dev extra). setuptools needs the packages'
#      sources and README.md (the `readme` of pyproject.toml) to build, so they are copied just before.
#   4. numba's kernels, compiled at build time into NUMBA_CACHE_DIR for a generic x86-64 CPU
#      (NUMBA_CPU_NAME=generic, set for the containers too). numba keys its cache on the CPU: a cache
#      built for the builder's CPU would be compiled again, for several seconds, in every container on
#      another CPU model; a generic one loads on any. Short flights compile every kernel the processes use.
FROM python:3.11-slim-bookworm

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_ROOT_USER_ACTION=ignore \
    MPLBACKEND=Agg \
    NUMBA_CACHE_DIR=/var/cache/quav-numba \
    NUMBA_CPU_NAME=generic

RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu

WORKDIR /tmp/quav-src
COPY pyproject.toml ./
RUN python -c "import tomllib; print(*tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies'], sep=chr(10))" > requirements.txt \
    && echo "eclipse-zenoh==1.10.2" > constraints.txt \
    && pip install -r requirements.txt --constraint constraints.txt

COPY README.md ./
COPY quav_sitl ./quav_sitl
COPY firmware_bridge ./firmware_bridge
COPY predictor_service ./predictor_service
RUN pip install . && quav --version

RUN mkdir -p "$NUMBA_CACHE_DIR" \
    && quav simulate --scenario sitl-time-varying --duration 0.2 --out /tmp/warm-realistic.npz \
    && for c in smc pid se3; do \
        quav simulate --scenario paper-time-varying --controller $c --duration 0.2 --out /tmp/warm-$c.npz || exit 1; done \
    && rm /tmp/warm-*.npz \
    && chmod -R a+rwX "$NUMBA_CACHE_DIR"

# Run as a normal user; its home is the working directory (e.g. for --record files or a mounted volume).
RUN useradd --create-home --uid 10001 --user-group --shell /usr/sbin/nologin quav
USER quav
WORKDIR /home/quav

ENTRYPOINT ["quav"]
CMD ["--help"]
