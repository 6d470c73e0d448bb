# The whole clinic on one host (a training or commissioning PC, or the integration tests): every
# service in its own container on a private bridge network with the clinic's addresses, mutual TLS
# over QUIC and the router's access control exactly as across PCs (deploy/clinic/ profiles, baked
# into the image). deploy/README.md, "One host with containers"; integration/tests/containers.rs
# runs it.
#
#   deploy/docker/build-image                                   # aorta:local, no registry needed
#   aorta certs --out deploy/docker/certs --router-name 10.77.0.1
#   sudo chown -R 10001:10001 deploy/docker/certs               # the image's aorta user reads its key
#   docker-compose -f deploy/docker/compose.yaml up -d          # or: docker compose …
#   dashboard: http://127.0.0.1:8080/
#   first operator's password: docker cp "$(docker-compose -f deploy/docker/compose.yaml ps -q gateway)":/var/lib/aorta/data/first-operator.txt -
#
# Settings from the environment: AORTA_IMAGE (default aorta:local), AORTA_CERTS (the folder
# `aorta certs` wrote, default ./certs beside this file), AORTA_HTTP_PORT (the dashboard's port on
# 127.0.0.1, default 8080). The network is 10.77.0.0/24 (the profiles' addresses; the bridge's own
# address is .254, the router is .1): nothing else on the host may use that subnet.
#
# Health: each container's check asks the router for its service's liveliness token
# (`aorta status --expect`), as the monitor identity (read-only: it may watch the cell, command
# nothing), so `docker ps` shows a service healthy only when the rest of the clinic can see it.

x-service: &service
  image: ${AORTA_IMAGE:-aorta:local}
  restart: unless-stopped
  stop_signal: SIGTERM
  stop_grace_period: 10s
  depends_on: [router]

x-health: &health
  interval: 5s
  timeout: 5s
  retries: 3
  start_period: 30s

x-ca: &ca ${AORTA_CERTS:-./certs}/ca.pem:/var/lib/aorta/certs/ca.pem:ro
x-monitor-cert: &monitor-cert ${AORTA_CERTS:-./certs}/monitor.pem:/var/lib/aorta/certs/monitor.pem:ro
x-monitor-key: &monitor-key ${AORTA_CERTS:-./certs}/monitor.key:/var/lib/aorta/certs/monitor.key:ro

services:
  router:
    <<: *service
    depends_on: []
    command: ["router", "--config", "/etc/aorta/clinic/router-host/router.toml"]
    networks: { clinic: { ipv4_address: 10.77.0.1 } }
    volumes:
      - *ca
      - ${AORTA_CERTS:-./certs}/router.pem:/var/lib/aorta/certs/router.pem:ro
      - ${AORTA_CERTS:-./certs}/router.key:/var/lib/aorta/certs/router.key:ro
      - *monitor-cert
      - *monitor-key
    healthcheck:
      <<: *health
      test: ["CMD", "/usr/local/bin/aorta", "status", "--config", "/etc/aorta/clinic/monitor.toml", "--expect", "router"]

  robot:
    <<: *service
    command: ["robot", "--config", "/etc/aorta/clinic/robot-pc/robot.toml"]
    networks: { clinic: { ipv4_address: 10.77.0.2 } }
    volumes:
      - *ca
      - ${AORTA_CERTS:-./certs}/robot.pem:/var/lib/aorta/certs/robot.pem:ro
      - ${AORTA_CERTS:-./certs}/robot.key:/var/lib/aorta/certs/robot.key:ro
      - *monitor-cert
      - *monitor-key
    healthcheck:
      <<: *health
      test: ["CMD", "/usr/local/bin/aorta", "status", "--config", "/etc/aorta/clinic/monitor.toml", "--expect", "robot"]

  perception:
    <<: *service
    command: ["perception", "--config", "/etc/aorta/clinic/vision-pc/perception.toml"]
    networks: { clinic: { ipv4_address: 10.77.0.3 } }
    volumes:
      - *ca
      - ${AORTA_CERTS:-./certs}/perception.pem:/var/lib/aorta/certs/perception.pem:ro
      - ${AORTA_CERTS:-./certs}/perception.key:/var/lib/aorta/certs/perception.key:ro
      - *monitor-cert
      - *monitor-key
    healthcheck:
      <<: *health
      test: ["CMD", "/usr/local/bin/aorta", "status", "--config", "/etc/aorta/clinic/monitor.toml", "--expect", "perception"]

  planner:
    <<: *service
    command: ["planner", "--config", "/etc/aorta/clinic/control-pc/planner.toml"]
    networks: { clinic: { ipv4_address: 10.77.0.4 } }
    volumes:
      - *ca
      - ${AORTA_CERTS:-./certs}/planner.pem:/var/lib/aorta/certs/planner.pem:ro
      - ${AORTA_CERTS:-./certs}/planner.key:/var/lib/aorta/certs/planner.key:ro
      - *monitor-cert
      - *monitor-key
      - planner-data:/var/lib/aorta/data
    healthcheck:
      <<: *health
      test: ["CMD", "/usr/local/bin/aorta", "status", "--config", "/etc/aorta/clinic/monitor.toml", "--expect", "planner"]

  mpc:
    <<: *service
    command: ["mpc", "--config", "/etc/aorta/clinic/control-pc/mpc.toml"]
    networks: { clinic: { ipv4_address: 10.77.0.6 } }
    volumes:
      - *ca
      - ${AORTA_CERTS:-./certs}/mpc.pem:/var/lib/aorta/certs/mpc.pem:ro
      - ${AORTA_CERTS:-./certs}/mpc.key:/var/lib/aorta/certs/mpc.key:ro
      - *monitor-cert
      - *monitor-key
    healthcheck:
      <<: *health
      test: ["CMD", "/usr/local/bin/aorta", "status", "--config", "/etc/aorta/clinic/monitor.toml", "--expect", "mpc"]

  tracker:
    <<: *service
    command: ["tracker", "--config", "/etc/aorta/clinic/control-pc/tracker.toml"]
    networks: { clinic: { ipv4_address: 10.77.0.7 } }
    volumes:
      - *ca
      - ${AORTA_CERTS:-./certs}/tracker.pem:/var/lib/aorta/certs/tracker.pem:ro
      - ${AORTA_CERTS:-./certs}/tracker.key:/var/lib/aorta/certs/tracker.key:ro
      - *monitor-cert
      - *monitor-key
    healthcheck:
      <<: *health
      test: ["CMD", "/usr/local/bin/aorta", "status", "--config", "/etc/aorta/clinic/monitor.toml", "--expect", "tracker"]

  gateway:
    <<: *service
    command: ["gateway", "--config", "/etc/aorta/clinic/dashboard-host/gateway.toml"]
    networks: { clinic: { ipv4_address: 10.77.0.5 } }
    ports: ["127.0.0.1:${AORTA_HTTP_PORT:-8080}:8080"]
    volumes:
      - *ca
      - ${AORTA_CERTS:-./certs}/gateway.pem:/var/lib/aorta/certs/gateway.pem:ro
      - ${AORTA_CERTS:-./certs}/gateway.key:/var/lib/aorta/certs/gateway.key:ro
      - *monitor-cert
      - *monitor-key
      - dashboard-data:/var/lib/aorta/data
    healthcheck:
      <<: *health
      test: ["CMD", "/usr/local/bin/aorta", "status", "--config", "/etc/aorta/clinic/monitor.toml", "--expect", "gateway"]

  recorder:
    <<: *service
    command: ["recorder", "--config", "/etc/aorta/clinic/dashboard-host/recorder.toml"]
    networks: { clinic: { ipv4_address: 10.77.0.8 } }
    volumes:
      - *ca
      - ${AORTA_CERTS:-./certs}/recorder.pem:/var/lib/aorta/certs/recorder.pem:ro
      - ${AORTA_CERTS:-./certs}/recorder.key:/var/lib/aorta/certs/recorder.key:ro
      - *monitor-cert
      - *monitor-key
      - dashboard-data:/var/lib/aorta/data
    healthcheck:
      <<: *health
      test: ["CMD", "/usr/local/bin/aorta", "status", "--config", "/etc/aorta/clinic/monitor.toml", "--expect", "recorder"]

networks:
  clinic:
    ipam:
      config: [{ subnet: 10.77.0.0/24, gateway: 10.77.0.254 }]

volumes:
  planner-data: {}
  dashboard-data: {}
