# One container per service plus the router, all from the one image of the Dockerfile.
# The services reach the router by name; the order and commands match configs/default.toml
# (tests/foundation/test_foundation_compose.py checks that). Each container is its own host, so the services
# must be clients of the router (the default too; said here so a one-machine `zenoh.mode = "peer"` cannot leak in).
x-service: &service
  image: quadscout:latest
  build: .
  restart: on-failure

services:
  router:
    <<: *service
    command: ["quadscout", "router", "--listen", "tcp/0.0.0.0:7447"]
    ports: ["7447:7447"]
  sim:
    <<: *service
    command: ["python", "-m", "quadscout.services.sim", "--config", "configs/default.toml", "--set", "zenoh.connect=['tcp/router:7447']", "--set", "zenoh.mode='client'"]
    depends_on: [router]
  sensors:
    <<: *service
    command: ["python", "-m", "quadscout.services.sensors", "--config", "configs/default.toml", "--set", "zenoh.connect=['tcp/router:7447']", "--set", "zenoh.mode='client'"]
    depends_on: [router]
  estimator:
    <<: *service
    command: ["python", "-m", "quadscout.services.estimator", "--config", "configs/default.toml", "--set", "zenoh.connect=['tcp/router:7447']", "--set", "zenoh.mode='client'"]
    depends_on: [router]
  navigation:
    <<: *service
    command: ["python", "-m", "quadscout.services.navigation", "--config", "configs/default.toml", "--set", "zenoh.connect=['tcp/router:7447']", "--set", "zenoh.mode='client'"]
    depends_on: [router]
  flight:
    <<: *service
    command: ["python", "-m", "quadscout.services.flight", "--config", "configs/default.toml", "--set", "zenoh.connect=['tcp/router:7447']", "--set", "zenoh.mode='client'"]
    depends_on: [router]
  mapper:
    <<: *service
    command: ["python", "-m", "quadscout.services.mapper", "--config", "configs/default.toml", "--set", "zenoh.connect=['tcp/router:7447']", "--set", "zenoh.mode='client'"]
    depends_on: [router]
  metrics:
    <<: *service
    command: ["python", "-m", "quadscout.services.metrics", "--config", "configs/default.toml", "--set", "zenoh.connect=['tcp/router:7447']", "--set", "zenoh.mode='client'"]
    depends_on: [router]
  mission:
    <<: *service
    command: ["python", "-m", "quadscout.services.mission", "--config", "configs/default.toml", "--set", "zenoh.connect=['tcp/router:7447']", "--set", "zenoh.mode='client'"]
    depends_on: [router]
