# The paper's case I as five containers on one Docker network, the way it would run on five
# machines: a Zenoh router, two vehicle hosts and two ground stations, in lockstep.
#
#   docker compose -f docker/compose.yaml up --build --abort-on-container-exit
#
# (Where the Docker engine reaches no image registry: docs/ground-station.md, "Without an
# image registry".)
# vehicles-a (sysids 1-3) sends its API links to gcs-a, vehicles-b (4-5) to gcs-b; both
# stations share neighbour states through the router and keep each other in lockstep through
# it (docs/ground-station.md). Every vehicle's ground-control link goes to the Docker host's
# UDP 14550, so QGroundControl on the host sees all five. Each station writes its run folder
# to ./runs on the host. For realtime (to watch in QGroundControl), set CLOCK=realtime.
x-qswarm: &qswarm
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: qswarm:latest
  extra_hosts: ["host.docker.internal:host-gateway"]
  volumes: ["../runs:/app/runs"]

services:
  router:
    <<: *qswarm
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]

  vehicles-a:
    <<: *qswarm
    depends_on: [gcs-a]  # its API links go to gcs-a: the name must resolve
    command: ["vehicles", "case1_big_obstacle", "--vehicles", "1,2,3",
              "--clock", "${CLOCK:-lockstep}", "--speed", "${SPEED:-1}", "--api-host", "gcs-a",
              "--gcs-url", "udpout:host.docker.internal:14550", "--log-dir", "runs/vehicles-a"]

  vehicles-b:
    <<: *qswarm
    depends_on: [gcs-b]
    command: ["vehicles", "case1_big_obstacle", "--vehicles", "4,5",
              "--clock", "${CLOCK:-lockstep}", "--speed", "${SPEED:-1}", "--api-host", "gcs-b",
              "--gcs-url", "udpout:host.docker.internal:14550", "--log-dir", "runs/vehicles-b"]

  gcs-a:
    <<: *qswarm
    depends_on: [router]
    command: ["gcs", "case1_big_obstacle", "--vehicles", "1,2,3", "--clock", "${CLOCK:-lockstep}",
              "--speed", "${SPEED:-1}", "--zenoh-mode", "client", "--zenoh-connect", "tcp/router:7447",
              "--out", "runs/compose-gcs-a", "--no-plots"]

  gcs-b:
    <<: *qswarm
    depends_on: [router]
    command: ["gcs", "case1_big_obstacle", "--vehicles", "4,5", "--clock", "${CLOCK:-lockstep}",
              "--speed", "${SPEED:-1}", "--zenoh-mode", "client", "--zenoh-connect", "tcp/router:7447",
              "--out", "runs/compose-gcs-b", "--no-plots"]
