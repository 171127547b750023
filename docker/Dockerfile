# One image for every qswarm role: vehicles (`qswarm vehicles`), ground stations (`qswarm gcs`),
# the whole run (`qswarm run`) and a Zenoh router (`qswarm router`).
# Build from the repository root:  docker build -f docker/Dockerfile -t qswarm .
# BASE: an image with Python 3.11 and pip; where no registry is reachable, docker/base-image.sh
# makes one from Debian's packages (--build-arg BASE=qswarm-base:bookworm --network host).
ARG BASE=python:3.11-slim
FROM ${BASE}

WORKDIR /app
COPY pyproject.toml README.md ./
COPY common ./common
COPY sitl ./sitl
COPY gcs ./gcs
COPY configs ./configs
RUN pip install --no-cache-dir -e . \
    # compile every role's numba kernels into the image (vehicles, stations, the engine, the
    # run folder's metrics): containers start warm and no kernel compiles during a flight
    && qswarm warm

# Run folders (summary.json, trajectory.csv, tlogs, plots) go here; mount a volume on it.
VOLUME /app/runs
ENTRYPOINT ["qswarm"]
CMD ["run"]
