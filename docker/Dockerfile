# ContactWorld-PyBullet server image. Installs exactly as the README does (scripts/install.sh).
# Not built in this project's CI: its machines have no Docker engine.
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libusb-1.0-0 libgomp1 \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/contactworld
COPY . .
RUN bash scripts/install.sh
ENV PATH=/opt/contactworld/.venv/bin:$PATH
CMD ["cw-server", "render", "--out", "/tmp/render"]
