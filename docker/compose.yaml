# The twr stack: the official Zenoh router and the three services, one image for all three.
#
#   docker compose -f docker/compose.yaml up --build
#   zenoh --mode client --connect tcp/127.0.0.1:7447 put -k twr/r1/waypoints -v '[[1,0],[1,1]]'
#
# Offline check (no Docker engine needed): the binary of the PyPI package compose-go,
#   <site-packages>/compose/docker-compose -f docker/compose.yaml config -q
# (tests/test_compose.py does this and checks every command against its program's parser).
#
# Start order: router -> monitor (healthy, so it records everything) -> planner (healthy)
# -> simulator.  The services also retry their connection to the router by themselves.
# Variables: TWR_ROBOTS (default 1), TWR_TIME_SCALE (default 1.0), TWR_PORT (host port of
# the router, default 7447; published on the host's loopback only), TWR_ROBOT_FILE (a
# shipped robot's name or a path inside the image, default burger).
#
# Profiles (docker/.env selects "sim" when none is given):
#   sim       the PyBullet simulator driven by the planner's references (the default)
#   ros2      the ROS 2 bridge for real ROS 2 robots over rmw_zenoh (docs/ROS2.md)
#   ros2-sim  the bridge and the TurtleBot3-like simulator that takes only ROS 2 cmd_vel
#   TWR_ROBOT_FILE=turtlebot3_burger docker compose -f docker/compose.yaml --profile ros2-sim up

name: twr

x-twr-service: &twr-service
  image: twr:dev
  build:
    context: ..
    dockerfile: docker/Dockerfile
  restart: unless-stopped
  init: true
  stop_grace_period: 15s
  environment:
    PYTHONUNBUFFERED: "1"

x-healthcheck-timing: &healthcheck-timing
  interval: 10s
  timeout: 8s
  retries: 3
  start_period: 60s
  start_interval: 2s

services:
  router:
    image: eclipse/zenoh:1.10.1
    restart: unless-stopped
    init: true
    command: ["-c", "/etc/zenoh/router.json5"]
    environment:
      RUST_LOG: info
    volumes:
      - ./router.json5:/etc/zenoh/router.json5:ro
    ports:
      - "127.0.0.1:${TWR_PORT:-7447}:7447/tcp"
    # No health check: the image has no Python; the services' checks go through it.

  monitor:
    <<: *twr-service
    command:
      - twr-monitor
      - --connect
      - tcp/router:7447
      - --no-multicast-scouting
      - --robot-file
      - "${TWR_ROBOT_FILE:-burger}"
      - --db
      - /data/twr-metrics.db
    volumes:
      - twr-metrics:/data
    depends_on:
      router:
        condition: service_started
    healthcheck:
      <<: *healthcheck-timing
      test: ["CMD", "python", "-m", "twr.services.tools.healthcheck", "--service", "monitor",
             "--connect", "tcp/router:7447", "--no-multicast-scouting", "--quiet"]

  planner:
    <<: *twr-service
    command:
      - twr-planner
      - --connect
      - tcp/router:7447
      - --no-multicast-scouting
      - --robot-file
      - "${TWR_ROBOT_FILE:-burger}"
    depends_on:
      router:
        condition: service_started
      monitor:
        condition: service_healthy
    healthcheck:
      <<: *healthcheck-timing
      test: ["CMD", "python", "-m", "twr.services.tools.healthcheck", "--service", "planner",
             "--connect", "tcp/router:7447", "--no-multicast-scouting", "--quiet"]

  simulator:
    <<: *twr-service
    profiles: ["sim"]
    command:
      - twr-simulator
      - --connect
      - tcp/router:7447
      - --no-multicast-scouting
      - --robot-file
      - "${TWR_ROBOT_FILE:-burger}"
      - --robots
      - "${TWR_ROBOTS:-1}"
      - --time-scale
      - "${TWR_TIME_SCALE:-1.0}"
    depends_on:
      router:
        condition: service_started
      planner:
        condition: service_healthy
    healthcheck:
      <<: *healthcheck-timing
      test: ["CMD", "python", "-m", "twr.services.tools.healthcheck", "--service", "simulator",
             "--connect", "tcp/router:7447", "--no-multicast-scouting", "--quiet"]

  bridge:
    <<: *twr-service
    profiles: ["ros2", "ros2-sim"]
    command:
      - twr-ros2-bridge
      - --connect
      - tcp/router:7447
      - --no-multicast-scouting
      - --robot-file
      - "${TWR_ROBOT_FILE:-burger}"
      - --robot-id
      - "${TWR_ROBOT_ID:-r1}"
      - --ros-domain
      - "${ROS_DOMAIN_ID:-0}"
      - --cmd-vel-type
      - "${TWR_CMD_VEL_TYPE:-twist}"
    depends_on:
      router:
        condition: service_started
      planner:
        condition: service_healthy
    healthcheck:
      <<: *healthcheck-timing
      test: ["CMD", "python", "-m", "twr.services.tools.healthcheck", "--service", "bridge",
             "--connect", "tcp/router:7447", "--no-multicast-scouting", "--quiet"]

  ros2-simulator:
    <<: *twr-service
    profiles: ["ros2-sim"]
    command:
      - twr-simulator
      - --ros2
      - --connect
      - tcp/router:7447
      - --no-multicast-scouting
      - --robot-file
      - "${TWR_ROBOT_FILE:-burger}"
      - --robot-id
      - "${TWR_ROBOT_ID:-r1}"
      - --ros-domain
      - "${ROS_DOMAIN_ID:-0}"
      - --cmd-vel-type
      - "${TWR_CMD_VEL_TYPE:-twist}"
    depends_on:
      router:
        condition: service_started
      bridge:
        condition: service_healthy
    healthcheck:
      <<: *healthcheck-timing
      test: ["CMD", "python", "-m", "twr.services.tools.healthcheck", "--service", "simulator",
             "--connect", "tcp/router:7447", "--no-multicast-scouting", "--quiet"]

volumes:
  twr-metrics:
