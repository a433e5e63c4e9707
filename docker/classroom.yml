# A classroom on one base station: the Zenoh router every drone and laptop joins, and the base
# station's dashboard and recorder (base.yml, included).
#
#   docker compose -f docker/classroom.yml up -d
#
# Drones join with `docker compose -f docker/drone.yml --profile classroom up -d` and
# PIDRONE_ROUTER set to this machine's address (or its name, pidrone-router.local); laptops
# with `pidrone ... --connect tcp/THIS_MACHINE:7447`.
#
# A secured classroom, where each drone may publish on its own keys only
# (course_docs/classroom_network.md): PIDRONE_CLASSROOM_DIR is the folder that
# `pidrone classroom credentials --out` wrote, and the router runs its router.json5:
#
#   PIDRONE_CLASSROOM_DIR=/srv/classroom docker compose -f docker/classroom.yml up -d
#
# The router is zenohd from the official image, pinned to the Zenoh release the project's
# eclipse-zenoh package is built from (1.10): a router and its clients of one minor version.

name: pidrone-classroom

include:
  - base.yml

services:
  zenoh-router:
    image: eclipse/zenoh:1.10.2
    # Port 7447 on every address of the host, as zenoh-router.json5 says.
    network_mode: host
    init: true
    restart: unless-stopped
    # Unset PIDRONE_CLASSROOM_DIR: the open zenoh-router.json5. Set: that folder is mounted at
    # /etc/zenoh/classroom and zenohd works there, since its router.json5 names the password
    # file and certificates relative to it. (Unset, the second mount repeats the open config:
    # compose has no optional mounts.)
    working_dir: /etc/zenoh${PIDRONE_CLASSROOM_DIR:+/classroom}
    command: [-c, "/etc/zenoh/${PIDRONE_CLASSROOM_DIR:+classroom/}router.json5"]
    environment:
      RUST_LOG: ${RUST_LOG:-info}
    volumes:
      - ./zenoh-router.json5:/etc/zenoh/router.json5:ro
      - ${PIDRONE_CLASSROOM_DIR:-./zenoh-router.json5}:/etc/zenoh/classroom:ro
    logging:
      driver: json-file
      options:
        max-size: 10m
        max-file: "3"
