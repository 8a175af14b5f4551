# syntax=docker/dockerfile:1
#
# One image for the twr services; docker/compose.yaml picks the program per service with
# `command:` (twr-planner, twr-simulator, twr-monitor; also twr-router, twr).
#
# Build from the repository root (the compose file does this for you):
#   docker build -f docker/Dockerfile -t twr:dev .
#
# Stage 1 builds wheels for the project and all its dependencies (a compiler is there in
# case a dependency, e.g. pybullet, has no wheel for this platform); stage 2 installs them
# without the compiler.

FROM python:3.11-slim AS build
RUN apt-get update \
    && apt-get install -y --no-install-recommends build-essential \
    && rm -rf /var/lib/apt/lists/*
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
# README.md* : the project's readme, when there is one (pyproject.toml names it).
COPY pyproject.toml README.md* ./
COPY planner ./planner
COPY simulator ./simulator
COPY services ./services
RUN pip wheel --wheel-dir /wheels .

FROM python:3.11-slim
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
RUN --mount=type=bind,from=build,source=/wheels,target=/wheels \
    pip install --no-index --find-links /wheels twr
# The planner's compiled kernels (numba, planner/optimal_kernels.py) are compiled here once,
# into a cache the services read, instead of at every container start.
ENV NUMBA_CACHE_DIR=/opt/twr-numba-cache
RUN python -c "from twr.planner import Planner, load_robot; Planner(load_robot())"
# An unprivileged user; /data is where the monitor's metrics database lives (a named
# volume in compose.yaml is initialised with this directory's owner).
RUN useradd --create-home --uid 10001 twr \
    && mkdir -p /data \
    && chown twr:twr /data \
    && chown -R twr:twr /opt/twr-numba-cache
USER twr
WORKDIR /home/twr
VOLUME ["/data"]
# No ENTRYPOINT: each compose service sets its program with `command:`.
CMD ["twr-planner", "--help"]
