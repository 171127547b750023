# The paper's case I with an agent on every vehicle's companion computer, no router: five
# vehicle hosts, each running its vehicle (`qswarm vehicles`, the flight controller) and beside
# it its own ground-station agent (`qswarm gcs --vehicles I`). vehicle-I's container is the
# vehicle's host; agent-I shares its network namespace (network_mode: service:vehicle-I), as a
# companion computer on the vehicle's own network: the vehicle sends its API link to
# 127.0.0.1 (the default), the agent's Zenoh peer listens on the host's tls/0.0.0.0:7447 and
# connects to the four other hosts' (a full mesh, multicast scouting off). Each peer runs
# configs/zenoh/peer-tls-acl.json5 (mutual TLS, access control: only agents' certificates,
# only qswarm/**), a copy beside its certificates in $QSWARM_CERTS/agent-I, a folder outside
# the checkout (docs/ground-station.md):
#
#   QSWARM_CERTS=FOLDER docker compose -f docker/compose.companions.yaml up --build --abort-on-container-exit
#
# Every vehicle's ground-control link goes to the Docker host's UDP 14550 (QGroundControl);
# each agent writes its run folder to ./runs on the host. For realtime, set CLOCK=realtime.
x-qswarm: &qswarm
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: qswarm:latest
  extra_hosts: ["host.docker.internal:host-gateway"]

services:
  vehicle-1:
    <<: *qswarm
    volumes: ["../runs:/app/runs"]
    command: ["vehicles", "case1_big_obstacle", "--vehicles", "1", "--clock", "${CLOCK:-lockstep}",
              "--speed", "${SPEED:-1}", "--gcs-url", "udpout:host.docker.internal:14550",
              "--log-dir", "runs/vehicle-1"]

  agent-1:
    <<: *qswarm
    network_mode: "service:vehicle-1"
    extra_hosts: []
    volumes:
      - "../runs:/app/runs"
      - "${QSWARM_CERTS:?set QSWARM_CERTS to the agents certificate folder}/agent-1:/app/certs/agent-1:ro"
    command: ["gcs", "case1_big_obstacle", "--vehicles", "1", "--clock", "${CLOCK:-lockstep}",
              "--speed", "${SPEED:-1}", "--zenoh-config", "certs/agent-1/peer-tls-acl.json5",
              "--zenoh-connect", "tls/vehicle-2:7447", "--zenoh-connect", "tls/vehicle-3:7447",
              "--zenoh-connect", "tls/vehicle-4:7447", "--zenoh-connect", "tls/vehicle-5:7447",
              "--out", "runs/companion-agent-1", "--no-plots"]

  vehicle-2:
    <<: *qswarm
    volumes: ["../runs:/app/runs"]
    command: ["vehicles", "case1_big_obstacle", "--vehicles", "2", "--clock", "${CLOCK:-lockstep}",
              "--speed", "${SPEED:-1}", "--gcs-url", "udpout:host.docker.internal:14550",
              "--log-dir", "runs/vehicle-2"]

  agent-2:
    <<: *qswarm
    network_mode: "service:vehicle-2"
    extra_hosts: []
    volumes:
      - "../runs:/app/runs"
      - "${QSWARM_CERTS:?set QSWARM_CERTS to the agents certificate folder}/agent-2:/app/certs/agent-2:ro"
    command: ["gcs", "case1_big_obstacle", "--vehicles", "2", "--clock", "${CLOCK:-lockstep}",
              "--speed", "${SPEED:-1}", "--zenoh-config", "certs/agent-2/peer-tls-acl.json5",
              "--zenoh-connect", "tls/vehicle-1:7447", "--zenoh-connect", "tls/vehicle-3:7447",
              "--zenoh-connect", "tls/vehicle-4:7447", "--zenoh-connect", "tls/vehicle-5:7447",
              "--out", "runs/companion-agent-2", "--no-plots"]

  vehicle-3:
    <<: *qswarm
    volumes: ["../runs:/app/runs"]
    command: ["vehicles", "case1_big_obstacle", "--vehicles", "3", "--clock", "${CLOCK:-lockstep}",
              "--speed", "${SPEED:-1}", "--gcs-url", "udpout:host.docker.internal:14550",
              "--log-dir", "runs/vehicle-3"]

  agent-3:
    <<: *qswarm
    network_mode: "service:vehicle-3"
    extra_hosts: []
    volumes:
      - "../runs:/app/runs"
      - "${QSWARM_CERTS:?set QSWARM_CERTS to the agents certificate folder}/agent-3:/app/certs/agent-3:ro"
    command: ["gcs", "case1_big_obstacle", "--vehicles", "3", "--clock", "${CLOCK:-lockstep}",
              "--speed", "${SPEED:-1}", "--zenoh-config", "certs/agent-3/peer-tls-acl.json5",
              "--zenoh-connect", "tls/vehicle-1:7447", "--zenoh-connect", "tls/vehicle-2:7447",
              "--zenoh-connect", "tls/vehicle-4:7447", "--zenoh-connect", "tls/vehicle-5:7447",
              "--out", "runs/companion-agent-3", "--no-plots"]

  vehicle-4:
    <<: *qswarm
    volumes: ["../runs:/app/runs"]
    command: ["vehicles", "case1_big_obstacle", "--vehicles", "4", "--clock", "${CLOCK:-lockstep}",
              "--speed", "${SPEED:-1}", "--gcs-url", "udpout:host.docker.internal:14550",
              "--log-dir", "runs/vehicle-4"]

  agent-4:
    <<: *qswarm
    network_mode: "service:vehicle-4"
    extra_hosts: []
    volumes:
      - "../runs:/app/runs"
      - "${QSWARM_CERTS:?set QSWARM_CERTS to the agents certificate folder}/agent-4:/app/certs/agent-4:ro"
    command: ["gcs", "case1_big_obstacle", "--vehicles", "4", "--clock", "${CLOCK:-lockstep}",
              "--speed", "${SPEED:-1}", "--zenoh-config", "certs/agent-4/peer-tls-acl.json5",
              "--zenoh-connect", "tls/vehicle-1:7447", "--zenoh-connect", "tls/vehicle-2:7447",
              "--zenoh-connect", "tls/vehicle-3:7447", "--zenoh-connect", "tls/vehicle-5:7447",
              "--out", "runs/companion-agent-4", "--no-plots"]

  vehicle-5:
    <<: *qswarm
    volumes: ["../runs:/app/runs"]
    command: ["vehicles", "case1_big_obstacle", "--vehicles", "5", "--clock", "${CLOCK:-lockstep}",
              "--speed", "${SPEED:-1}", "--gcs-url", "udpout:host.docker.internal:14550",
              "--log-dir", "runs/vehicle-5"]

  agent-5:
    <<: *qswarm
    network_mode: "service:vehicle-5"
    extra_hosts: []
    volumes:
      - "../runs:/app/runs"
      - "${QSWARM_CERTS:?set QSWARM_CERTS to the agents certificate folder}/agent-5:/app/certs/agent-5:ro"
    command: ["gcs", "case1_big_obstacle", "--vehicles", "5", "--clock", "${CLOCK:-lockstep}",
              "--speed", "${SPEED:-1}", "--zenoh-config", "certs/agent-5/peer-tls-acl.json5",
              "--zenoh-connect", "tls/vehicle-1:7447", "--zenoh-connect", "tls/vehicle-2:7447",
              "--zenoh-connect", "tls/vehicle-3:7447", "--zenoh-connect", "tls/vehicle-4:7447",
              "--out", "runs/companion-agent-5", "--no-plots"]
