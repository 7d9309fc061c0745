# Slim runtime image of the tracker. Not built on the development machines (no Docker
# engine there); kept plain so it is correct by reading.
#   docker build -t marker-tracker .
#   docker run --rm --network host -v $PWD/config:/config marker-tracker run --config /config/default.toml
FROM python:3.11-slim

# OpenCV headless still needs glib at run time.
RUN apt-get update \
    && apt-get install -y --no-install-recommends libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /app
COPY pyproject.toml README.md ./
COPY tracker ./tracker
COPY drivers ./drivers
COPY config ./config
RUN pip install --no-cache-dir '.[all]'

# Zenoh peer/router endpoint of the daemon.
EXPOSE 7447/tcp
ENTRYPOINT ["tracker"]
CMD ["--help"]
