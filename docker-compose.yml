# One container per service plus the router, all from the one image of the Dockerfile (docs/deployment.md).
# The services reach the router by name over TLS; the order and commands match configs/default.toml
# (tests/foundation/test_foundation_compose.py checks that). Each container is its own host, so the services
# must be clients of the router (the default too; said here so a one-machine `zenoh.mode = "peer"` cannot leak in).
#
# Security (docs/security.md): the `credentials` container makes the stack's credentials and TLS certificates
# once, into the `creds` volume (readable by root only); the router admits only those credentials over mutual
# TLS and lets each service publish only its own keys. The router listens on the compose network only (its
# name, `router`): nothing is published on the host. To reach it from the host, use a container on the same
# network (`docker compose run --rm tools quadscout list`), or publish the port to 127.0.0.1 yourself.
x-service: &service
  image: quadscout:latest
  build: .
  restart: on-failure
  volumes: ["creds:/creds:ro"]
  depends_on:
    credentials: {condition: service_completed_successfully}
    router: {condition: service_started}

services:
  credentials:
    image: quadscout:latest
    build: .
    command: ["sh", "-c", "test -f /creds/passwords || quadscout credentials /creds --tls router"]
    volumes: ["creds:/creds"]
  router:
    image: quadscout:latest
    build: .
    restart: on-failure
    command: ["quadscout", "router", "--listen", "tls/router:7447", "--set", "zenoh.credentials_dir='/creds'",
              "--set", "zenoh.tls_root_ca='/creds/ca.pem'", "--set", "zenoh.tls_certificate='/creds/router.pem'",
              "--set", "zenoh.tls_private_key='/creds/router.key'"]
    volumes: ["creds:/creds:ro"]
    depends_on:
      credentials: {condition: service_completed_successfully}
  sim:
    <<: *service
    command: ["python", "-m", "quadscout.services.sim", "--config", "configs/default.toml",
              "--set", "zenoh.credentials='/creds/sim.json'", "--set", "zenoh.connect=['tls/router:7447']",
              "--set", "zenoh.mode='client'", "--set", "zenoh.tls_root_ca='/creds/ca.pem'",
              "--set", "zenoh.tls_certificate='/creds/client.pem'", "--set", "zenoh.tls_private_key='/creds/client.key'"]
  sensors:
    <<: *service
    command: ["python", "-m", "quadscout.services.sensors", "--config", "configs/default.toml",
              "--set", "zenoh.credentials='/creds/sensors.json'", "--set", "zenoh.connect=['tls/router:7447']",
              "--set", "zenoh.mode='client'", "--set", "zenoh.tls_root_ca='/creds/ca.pem'",
              "--set", "zenoh.tls_certificate='/creds/client.pem'", "--set", "zenoh.tls_private_key='/creds/client.key'"]
  estimator:
    <<: *service
    command: ["python", "-m", "quadscout.services.estimator", "--config", "configs/default.toml",
              "--set", "zenoh.credentials='/creds/estimator.json'", "--set", "zenoh.connect=['tls/router:7447']",
              "--set", "zenoh.mode='client'", "--set", "zenoh.tls_root_ca='/creds/ca.pem'",
              "--set", "zenoh.tls_certificate='/creds/client.pem'", "--set", "zenoh.tls_private_key='/creds/client.key'"]
  navigation:
    <<: *service
    command: ["python", "-m", "quadscout.services.navigation", "--config", "configs/default.toml",
              "--set", "zenoh.credentials='/creds/navigation.json'", "--set", "zenoh.connect=['tls/router:7447']",
              "--set", "zenoh.mode='client'", "--set", "zenoh.tls_root_ca='/creds/ca.pem'",
              "--set", "zenoh.tls_certificate='/creds/client.pem'", "--set", "zenoh.tls_private_key='/creds/client.key'"]
  flight:
    <<: *service
    command: ["python", "-m", "quadscout.services.flight", "--config", "configs/default.toml",
              "--set", "zenoh.credentials='/creds/flight.json'", "--set", "zenoh.connect=['tls/router:7447']",
              "--set", "zenoh.mode='client'", "--set", "zenoh.tls_root_ca='/creds/ca.pem'",
              "--set", "zenoh.tls_certificate='/creds/client.pem'", "--set", "zenoh.tls_private_key='/creds/client.key'"]
  mapper:
    <<: *service
    command: ["python", "-m", "quadscout.services.mapper", "--config", "configs/default.toml",
              "--set", "zenoh.credentials='/creds/mapper.json'", "--set", "zenoh.connect=['tls/router:7447']",
              "--set", "zenoh.mode='client'", "--set", "zenoh.tls_root_ca='/creds/ca.pem'",
              "--set", "zenoh.tls_certificate='/creds/client.pem'", "--set", "zenoh.tls_private_key='/creds/client.key'"]
  metrics:
    <<: *service
    command: ["python", "-m", "quadscout.services.metrics", "--config", "configs/default.toml",
              "--set", "zenoh.credentials='/creds/metrics.json'", "--set", "zenoh.connect=['tls/router:7447']",
              "--set", "zenoh.mode='client'", "--set", "zenoh.tls_root_ca='/creds/ca.pem'",
              "--set", "zenoh.tls_certificate='/creds/client.pem'", "--set", "zenoh.tls_private_key='/creds/client.key'"]
  mission:
    <<: *service
    command: ["python", "-m", "quadscout.services.mission", "--config", "configs/default.toml",
              "--set", "zenoh.credentials='/creds/mission.json'", "--set", "zenoh.connect=['tls/router:7447']",
              "--set", "zenoh.mode='client'", "--set", "zenoh.tls_root_ca='/creds/ca.pem'",
              "--set", "zenoh.tls_certificate='/creds/client.pem'", "--set", "zenoh.tls_private_key='/creds/client.key'"]
  tools:  # docker compose run --rm tools quadscout list   (read-only: the reader credential)
    <<: *service
    restart: "no"
    profiles: ["tools"]
    command: ["quadscout", "list", "--connect", "tls/router:7447", "--credentials", "/creds/reader.json",
              "--set", "zenoh.tls_root_ca='/creds/ca.pem'", "--set", "zenoh.tls_certificate='/creds/client.pem'",
              "--set", "zenoh.tls_private_key='/creds/client.key'"]

volumes:
  creds: {}
