# The services of one drone, on a Raspberry Pi (docker/README.md, course_docs/drone.md):
#
#   export PIDRONE_DRONE=pi7 PIDRONE_I2C_GID=$(getent group i2c | cut -d: -f3)
#   docker compose -f docker/drone.yml up -d                      # sensors and estimators
#   docker compose -f docker/drone.yml --profile classroom up -d  # ... and join the classroom
#   docker compose -f docker/drone.yml --profile classroom-tls up -d  # ... a secured one
#   PIDRONE_STUDENT_DIR=~/ukf2d docker compose -f docker/drone.yml --profile student up -d
#
# Every service is a Zenoh peer on the host's loopback (network_mode: host), meeting at the
# rendezvous tcp/127.0.0.1:7447 as any pidrone program does, so `pidrone echo`, `pidrone doctor`
# and `pidrone watch` run on the Pi itself (in or out of a container) see them with no flags.
# The drone's own data never needs Wi-Fi; the `uplink` router forwards it to the classroom.
#
# Variables (all optional but PIDRONE_I2C_GID):
#   PIDRONE_DRONE        the drone's name in its keys (default: the host name)
#   PIDRONE_I2C_GID      gid of the host's i2c group, which owns /dev/i2c-1
#   PIDRONE_DIALOUT_GID  gid of the host's dialout group, which owns the serial port (20)
#   PIDRONE_FC_SERIAL    the flight controller's serial port on the host (/dev/ttyAMA0)
#   PIDRONE_FC_BAUD      its baud rate (115200)
#   PIDRONE_IR_VAR       the range sensor's variance in m², measured as the handout says (0.0005)
#   PIDRONE_ROUTER       the classroom router's host (pidrone-router.local)
#   PIDRONE_CLASSROOM_CONFIG  for `classroom-tls`: this drone's drone-NAME.json5 from
#                        `pidrone classroom credentials --tls` (course_docs/classroom_network.md)
#   PIDRONE_STUDENT_DIR  the student's repository, for the `student` profile (../stencil)
#   PIDRONE_TAG          the image tag (0.1.0)

name: pidrone-drone

x-drone-service: &drone-service
  image: pidrone-drone:${PIDRONE_TAG:-0.1.0}
  build:
    context: ..
    dockerfile: docker/Dockerfile.drone
  network_mode: host
  init: true
  restart: unless-stopped
  stop_grace_period: 10s
  environment:
    PIDRONE_DRONE: ${PIDRONE_DRONE:-}
  logging:
    # The Pi's SD card: keep at most 30 MB of logs per service.
    driver: json-file
    options:
      max-size: 10m
      max-file: "3"

services:
  ir_driver:
    <<: *drone-service
    command: [pidrone, run, ir_driver, --backend, vl53l0x, --bus, "1", --address, "0x29"]
    devices:
      - /dev/i2c-1:/dev/i2c-1
    group_add:
      - "${PIDRONE_I2C_GID:?set PIDRONE_I2C_GID to the gid of the i2c group: getent group i2c}"

  imu_bridge:
    <<: *drone-service
    command: [pidrone, run, imu_bridge, --mavlink, "serial:/dev/ttyAMA0:${PIDRONE_FC_BAUD:-115200}"]
    devices:
      - ${PIDRONE_FC_SERIAL:-/dev/ttyAMA0}:/dev/ttyAMA0
    group_add:
      - "${PIDRONE_DIALOUT_GID:-20}"
    volumes:
      # The accelerometer calibration, written by `pidrone calibrate imu` (course_docs/drone.md).
      - pidrone-config:/home/pidrone/.config/pidrone

  ukf2d:
    <<: *drone-service
    command: [pidrone, run, ukf2d, --ir-var, "${PIDRONE_IR_VAR:-0.0005}"]

  ema:
    <<: *drone-service
    command: [pidrone, run, ema]

  student:
    <<: *drone-service
    profiles: [student]
    # An unfinished TODO exits with code 3 and a line saying which: read it in
    # `docker compose -f docker/drone.yml logs student` rather than restarting for ever.
    restart: on-failure:3
    command:
      - pidrone
      - run
      - student
      - --student
      - /student/state_estimators/student_state_estimator_ukf_2d.py
    volumes:
      - ${PIDRONE_STUDENT_DIR:-../stencil}:/student:ro

  uplink:
    <<: *drone-service
    profiles: [classroom]
    command:
      - pidrone
      - router
      - --config
      - /etc/pidrone/drone-uplink.json5
      - --connect
      - tcp/127.0.0.1:7447
      - --connect
      - tcp/${PIDRONE_ROUTER:-pidrone-router.local}:7447
    volumes:
      - ./drone-uplink.json5:/etc/pidrone/drone-uplink.json5:ro

  # The same link to a secured classroom: the drone's TLS config names the router, the loopback
  # rendezvous and the drone's certificate, which the router knows it by. (Passwords cannot do
  # this: a Zenoh session that logs in with one cannot link to the drone's own services.) The
  # file is mode 0600 and the container's user is uid 10001: `sudo chown 10001:10001` it.
  # Unset, PIDRONE_CLASSROOM_CONFIG falls back to the open uplink's config.
  uplink-tls:
    <<: *drone-service
    profiles: [classroom-tls]
    command: [pidrone, router, --config, /etc/pidrone/classroom/drone.json5]
    volumes:
      - ${PIDRONE_CLASSROOM_CONFIG:-./drone-uplink.json5}:/etc/pidrone/classroom/drone.json5:ro

volumes:
  pidrone-config:
