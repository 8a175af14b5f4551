# Secure variant of docker/compose.yaml: user/password authentication and access control
# (and TLS when generated with --tls), see docs/SECURITY.md.  Generate the directory first
# (it is git-ignored; nothing secret is in the repository), then combine both files:
#
#   python -m twr.services.runtime.security init docker/secure --config-root /secure \
#       --router-listen tcp/0.0.0.0:7447
#   sudo chown -R 10001 docker/secure        # the services run as uid 10001 (Dockerfile)
#   docker compose -f docker/compose.yaml -f docker/compose.secure.yaml up --build
#
# Clients then need credentials: zenoh --cfg 'transport/auth/usrpwd:{user:"cli",password:"..."}'
# (password in docker/secure/credentials.txt) or --config docker/secure/cli.json5.
# With --tls, use --router-listen tls/0.0.0.0:7447 and replace tcp/router:7447 by
# tls/router:7447 below (the certificate's SAN must then include "router": see SECURITY.md).

services:
  router:
    command: ["-c", "/secure/router.json5"]
    volumes:
      - ./secure:/secure:ro

  monitor:
    command:
      - twr-monitor
      - --connect
      - tcp/router:7447
      - --no-multicast-scouting
      - --config
      - /secure/monitor.json5
      - --db
      - /data/twr-metrics.db
    volumes:
      - ./secure:/secure:ro
    healthcheck:
      test: ["CMD", "python", "-m", "twr.services.tools.healthcheck", "--service", "monitor",
             "--connect", "tcp/router:7447", "--no-multicast-scouting",
             "--config", "/secure/launcher.json5", "--quiet"]

  planner:
    command:
      - twr-planner
      - --connect
      - tcp/router:7447
      - --no-multicast-scouting
      - --config
      - /secure/planner.json5
    volumes:
      - ./secure:/secure:ro
    healthcheck:
      test: ["CMD", "python", "-m", "twr.services.tools.healthcheck", "--service", "planner",
             "--connect", "tcp/router:7447", "--no-multicast-scouting",
             "--config", "/secure/launcher.json5", "--quiet"]

  simulator:
    command:
      - twr-simulator
      - --connect
      - tcp/router:7447
      - --no-multicast-scouting
      - --config
      - /secure/simulator.json5
      - --robots
      - "${TWR_ROBOTS:-1}"
      - --time-scale
      - "${TWR_TIME_SCALE:-1.0}"
    volumes:
      - ./secure:/secure:ro
    healthcheck:
      test: ["CMD", "python", "-m", "twr.services.tools.healthcheck", "--service", "simulator",
             "--connect", "tcp/router:7447", "--no-multicast-scouting",
             "--config", "/secure/launcher.json5", "--quiet"]
