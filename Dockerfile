# Slim runtime image of the tracker daemon. Not built on the development machines (no
# Docker engine there); kept plain so it is correct by reading.
#   docker build -t marker-tracker .
#   docker run --rm --network host -v "$PWD/config:/config" -v "$PWD/var/demo:/var/demo" marker-tracker
# (the default config replays var/demo: render it first with ./scripts/make_demo_recording)
FROM python:3.11-slim

# OpenCV headless needs glib at run time; nothing else from the system.
RUN apt-get update \
    && apt-get install -y --no-install-recommends libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /app
COPY pyproject.toml README.md constraints.txt ./
COPY tracker ./tracker
COPY drivers ./drivers
COPY config /config
RUN pip install --no-cache-dir -c constraints.txt '.[robot,depthai,serial,ros2]' && useradd --create-home tracker
USER tracker
# The numba kernels compiled now, as the user that runs them, into its cache: the daemon
# then loads them at start (~0.1 s a module) instead of compiling (seconds).
ENV NUMBA_CACHE_DIR=/home/tracker/.cache/numba
RUN python -c "from tracker import jit; print('kernels:', jit.warm_up() or jit.why_not())"

# Zenoh endpoint of the daemon (set zenoh.listen to tcp/0.0.0.0:7447 in the mounted config
# to reach it from outside the container without --network host).
EXPOSE 7447/tcp
ENTRYPOINT ["tracker"]
CMD ["run", "--config", "/config/default.toml"]
