# ContactWorld-PyBullet server image. Installs exactly as the README does (scripts/install.sh).
# Not built in this project's CI: its machines have no Docker engine.
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libusb-1.0-0 libgomp1 \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/contactworld
COPY . .
RUN bash scripts/install.sh
ENV PATH=/opt/contactworld/.venv/bin:$PATH
# Inside a container the server must listen on all interfaces for `-p 5555:5555` to reach
# it; outside one, cw-server binds 127.0.0.1 only by default.
EXPOSE 5555
VOLUME /var/lib/contactworld
# --insecure: no authentication on that address, so publish the port on loopback only
# (`-p 127.0.0.1:5555:5555`); to open it to a lab, mount keys and replace --insecure by
# `--auth /keys` (docs/protocol.md, "Security").
CMD ["cw-server", "serve", "--bind", "tcp://0.0.0.0:5555", "--insecure", "--state-dir", "/var/lib/contactworld"]
