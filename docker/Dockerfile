# ContactWorld-PyBullet server image, in two stages:
#   builder  builds the project's wheel (which carries the assets as the package cw_assets);
#   runtime  installs that wheel and its dependencies, pinned by requirements.lock, with
#            scripts/install_runtime.sh: no compiler, no test or lint tools, a non-root user.
# The install commands are the ones CI runs in scripts/wheel_smoke.sh (this project's machines
# have no Docker engine, so the image itself is not built in CI).
#
#   docker build -f docker/Dockerfile --build-arg GIT_COMMIT="$(git rev-parse HEAD)" -t contactworld .
#   docker run -p 5555:5555 -v contactworld-state:/var/lib/contactworld contactworld
ARG PYTHON_IMAGE=python:3.11-slim

FROM ${PYTHON_IMAGE} AS builder
WORKDIR /src
COPY pyproject.toml setup.cfg setup.py README.md LICENSE NOTICE ./
COPY assets assets
COPY cw_client cw_client
COPY cw_server cw_server
RUN python -m pip wheel --no-cache-dir --no-deps --wheel-dir /dist .

FROM ${PYTHON_IMAGE} AS runtime
# open3d's wheel links libusb and libgomp at import time.
RUN apt-get update && apt-get install -y --no-install-recommends libusb-1.0-0 libgomp1 \
    && rm -rf /var/lib/apt/lists/*
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PATH=/opt/venv/bin:$PATH
RUN python -m venv /opt/venv
WORKDIR /opt/contactworld
# Dependencies in their own layer: rebuilt only when the lock or setup.cfg changes, not the code.
COPY requirements.lock setup.cfg ./
COPY scripts/install_runtime.sh scripts/server_requirements.py scripts/
RUN bash scripts/install_runtime.sh /opt/venv/bin/python deps
COPY --from=builder /dist/ /tmp/dist/
RUN bash scripts/install_runtime.sh /opt/venv/bin/python /tmp/dist/contactworld_pybullet-*.whl && rm -rf /tmp/dist

RUN useradd --system --create-home --uid 10001 contactworld \
    && mkdir -p /var/lib/contactworld && chown contactworld /var/lib/contactworld
USER contactworld
# The installed package has no .git: provenance (datasets, checkpoints, evaluation summaries)
# reads the commit from here. Last, so a new commit does not rebuild the layers above.
ARG GIT_COMMIT=""
ENV CW_GIT_COMMIT=${GIT_COMMIT}
# Inside a container the server must listen on all interfaces for `-p 5555:5555` to reach
# it; outside one, cw-server binds 127.0.0.1 only by default.
EXPOSE 5555
VOLUME /var/lib/contactworld
# Healthy when the server answers a catalogue request (`cw tasks` exits 2 when it does not).
HEALTHCHECK --interval=30s --timeout=30s --start-period=60s --retries=3 \
    CMD cw tasks --server tcp://127.0.0.1:5555 --timeout 5 > /dev/null || exit 1
# --insecure: no authentication on that address, so publish the port on loopback only
# (`-p 127.0.0.1:5555:5555`); to open it to a lab, mount keys and replace --insecure by
# `--auth /keys` (docs/protocol.md, "Security").
CMD ["cw-server", "serve", "--bind", "tcp://0.0.0.0:5555", "--insecure", "--state-dir", "/var/lib/contactworld"]
