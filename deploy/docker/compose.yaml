# The whole clinic on one host (a training or commissioning PC): every service in its own
# container on a private network with the clinic's addresses, mutual TLS and the router's
# access control exactly as across PCs. deploy/README.md, "One host with Docker".
#
#   aorta certs --out deploy/docker/certs --router-name 10.77.0.1
#   sudo chown -R 10001:10001 deploy/docker/certs      # the image's aorta user reads its key
#   docker compose -f deploy/docker/compose.yaml up --build
#   dashboard: http://127.0.0.1:8080/ (first operator's password: docker compose exec gateway cat data/first-operator.txt)

x-service: &service
  image: aorta:latest
  restart: on-failure
  stop_signal: SIGTERM
  stop_grace_period: 10s
  depends_on: [router]

x-certs: &ca ./certs/ca.pem:/var/lib/aorta/certs/ca.pem:ro

services:
  router:
    image: aorta:latest
    build: { context: ../.., dockerfile: deploy/docker/Dockerfile }
    command: ["router", "--config", "/etc/aorta/clinic/router-host/router.toml"]
    networks: { clinic: { ipv4_address: 10.77.0.1 } }
    volumes: [*ca, ./certs/router.pem:/var/lib/aorta/certs/router.pem:ro, ./certs/router.key:/var/lib/aorta/certs/router.key:ro]
    restart: on-failure

  robot:
    <<: *service
    command: ["robot", "--config", "/etc/aorta/clinic/robot-pc/robot.toml"]
    networks: { clinic: { ipv4_address: 10.77.0.2 } }
    volumes: [*ca, ./certs/robot.pem:/var/lib/aorta/certs/robot.pem:ro, ./certs/robot.key:/var/lib/aorta/certs/robot.key:ro]

  perception:
    <<: *service
    command: ["perception", "--config", "/etc/aorta/clinic/vision-pc/perception.toml"]
    networks: { clinic: { ipv4_address: 10.77.0.3 } }
    volumes: [*ca, ./certs/perception.pem:/var/lib/aorta/certs/perception.pem:ro, ./certs/perception.key:/var/lib/aorta/certs/perception.key:ro]

  planner:
    <<: *service
    command: ["planner", "--config", "/etc/aorta/clinic/control-pc/planner.toml"]
    networks: { clinic: { ipv4_address: 10.77.0.4 } }
    volumes:
      - *ca
      - ./certs/planner.pem:/var/lib/aorta/certs/planner.pem:ro
      - ./certs/planner.key:/var/lib/aorta/certs/planner.key:ro
      - planner-data:/var/lib/aorta/data

  mpc:
    <<: *service
    command: ["mpc", "--config", "/etc/aorta/clinic/control-pc/mpc.toml"]
    networks: { clinic: { ipv4_address: 10.77.0.6 } }
    volumes: [*ca, ./certs/mpc.pem:/var/lib/aorta/certs/mpc.pem:ro, ./certs/mpc.key:/var/lib/aorta/certs/mpc.key:ro]

  tracker:
    <<: *service
    command: ["tracker", "--config", "/etc/aorta/clinic/control-pc/tracker.toml"]
    networks: { clinic: { ipv4_address: 10.77.0.7 } }
    volumes: [*ca, ./certs/tracker.pem:/var/lib/aorta/certs/tracker.pem:ro, ./certs/tracker.key:/var/lib/aorta/certs/tracker.key:ro]

  gateway:
    <<: *service
    command: ["gateway", "--config", "/etc/aorta/clinic/dashboard-host/gateway.toml"]
    networks: { clinic: { ipv4_address: 10.77.0.5 } }
    ports: ["127.0.0.1:8080:8080"]
    volumes:
      - *ca
      - ./certs/gateway.pem:/var/lib/aorta/certs/gateway.pem:ro
      - ./certs/gateway.key:/var/lib/aorta/certs/gateway.key:ro
      - dashboard-data:/var/lib/aorta/data

  recorder:
    <<: *service
    command: ["recorder", "--config", "/etc/aorta/clinic/dashboard-host/recorder.toml"]
    networks: { clinic: { ipv4_address: 10.77.0.8 } }
    volumes:
      - *ca
      - ./certs/recorder.pem:/var/lib/aorta/certs/recorder.pem:ro
      - ./certs/recorder.key:/var/lib/aorta/certs/recorder.key:ro
      - dashboard-data:/var/lib/aorta/data

networks:
  clinic:
    ipam: { config: [{ subnet: 10.77.0.0/24 }] }

volumes:
  planner-data: {}
  dashboard-data: {}
