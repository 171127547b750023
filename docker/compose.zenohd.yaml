# The official Zenoh router (zenohd, the eclipse/zenoh image) in place of `qswarm router`,
# the rest of docker/compose.yaml unchanged:
#
#   docker compose -f docker/compose.yaml -f docker/compose.zenohd.yaml up --build --abort-on-container-exit
#
# Same service name (the stations connect to tcp/router:7447), the same endpoint and the bus's
# 1 s link lease (gcs.bus.config.LEASE_MS); no multicast scouting and no REST plugin, like
# `qswarm router`. ZENOH_VERSION: the image tag, best the version of the eclipse-zenoh Python
# package in the qswarm image (`pip show eclipse-zenoh`).
services:
  router:
    image: eclipse/zenoh:${ZENOH_VERSION:-1.10.2}
    build: !reset null
    volumes: !reset []
    extra_hosts: !reset []
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting",
              "--rest-http-port", "none", "--cfg", "transport/link/tx/lease:1000"]
