"""The table of the ``pidrone`` commands: one ``Command`` row each, with its help line, its
examples and the module and functions that implement it, and the text of ``pidrone --help``.

Only data lives here (no argparse, no imports of the commands' modules), so that
``pidrone --help`` can read the whole table for the price of this one module; building the
parsers from the rows and dispatching to them is ``pidrone.services.tools.cli``'s job.
"""

from __future__ import annotations

from typing import Any, NamedTuple

RUN = "run"
RUN_HELP = "run one service alone"

DESCRIPTION = """\
The PiDrone 2D UKF on Eclipse Zenoh: services for a simulated or real drone, the reference
estimators, and tools to record, replay and inspect what they publish.

Keys: pidrone/<drone>/sensor/{range,imu}, pidrone/<drone>/truth/state,
      pidrone/<drone>/sensor/{flow,camera_pose}, pidrone/<drone>/truth/state7d (the 7-D UKF's),
      pidrone/<drone>/state/<estimator>, pidrone/<drone>/analysis/<estimator>,
      pidrone/<drone>/alive/<service>, pidrone/<drone>/device/<device>
"""

EXAMPLES = """\
examples:
  pidrone demo                                  # the whole set, live, then a summary
  pidrone simulate --profile step --duration 60 --seed 3 --out step.lcmlog
  pidrone replay step.lcmlog --summary step.json --plot step.png
  pidrone up --student --primary ukf2d --others simulator --ir_var 0.0005
  pidrone up --launch launch/sim.toml           # services and options from a student repo's file
  pidrone run ukf2d --ir-var 0.0005             # one service alone
  pidrone run ir_driver --backend sim           # the range sensor, no hardware
  pidrone sim-fc --udp 127.0.0.1:14550 &        # a simulated flight controller, then:
  pidrone run imu_bridge --mavlink udpin:127.0.0.1:14550
  pidrone run fc_feed --mavlink /dev/ttyACM0 --estimator ukf2d_student  # altitude to the FC
  pidrone echo 'pidrone/*/state/ukf2d'          # every drone's reference estimate
  pidrone watch --plot run.png                  # live view beside `pidrone up`
  pidrone dashboard                             # both views in a browser (or: up --dashboard)
  pidrone echo sensor/range --field range > ir_data.txt   # this drone's range sensor
  pidrone pub sensor/range range_t range=0.4 --rate 10 -n 5  # publish, like rostopic pub
  pidrone topic list                            # keys on the bus: types, rates, who is alive
  pidrone hz sensor/imu                         # the IMU's rate every second, like rostopic hz
  pidrone topic info sensor/range               # who publishes and subscribes, like rostopic info
  pidrone record 'pidrone/**' --out flight.lcmlog
  pidrone log info flight.lcmlog                # keys, counts, rates, types, like rosbag info
  pidrone log export flight.lcmlog --mcap flight.mcap   # for Foxglove
  pidrone play flight.lcmlog --speed 2
  pidrone play flight.lcmlog --drone pi7 --loop # a recorded flight, as pi7's, over and over
  pidrone classroom template ../ukf2d-template  # the GitHub Classroom template repo

Run `pidrone COMMAND --help` for each command's options.
"""


class Command(NamedTuple):
    """One subcommand: its name as typed, its help line, and where it is implemented.

    ``module`` is imported only when the command runs or shows its own --help. ``add_arguments``
    and ``run`` name functions of it: ``add_arguments(parser)``, and ``run(args) -> int``, or,
    for a ``service``, ``run(node, config)`` building what the runner runs on a Zenoh node of
    that name until Ctrl-C; ``config`` then names the module's configuration class, whose
    ``from_args(args)`` the runner turns the parsed flags into.
    """

    name: str
    help: str
    module: str
    add_arguments: str
    run: str
    epilog: str = ""
    on_zenoh: bool = True  # gets --drone, -v and the transport flags
    service: str = ""
    defaults: tuple[tuple[str, Any], ...] = ()  # set after the common flags
    config: str = ""


COMMANDS: tuple[Command, ...] = (
    Command(
        "demo",
        "run simulator + ukf2d + ema + analytics over Zenoh, then summarise",
        "pidrone.services.tools.demo",
        "add_arguments",
        "demo_main",
    ),
    Command(
        "simulate",
        "write a simulated scenario (sensors + truth) to an LCM log",
        "pidrone.services.tools.scenario",
        "add_simulate_arguments",
        "simulate_main",
        "examples:\n"
        "  pidrone simulate --profile ir-dropout --duration 60 --seed 1 --out d.lcmlog\n"
        "  pidrone simulate --profile square --duration 20 --out square.lcmlog"
        "   # 7-D: in the plane",
        on_zenoh=False,
    ),
    Command(
        "replay",
        "run estimators over a log in virtual time and summarise",
        "pidrone.services.tools.scenario",
        "add_replay_arguments",
        "replay_main",
        "examples:\n"
        "  pidrone replay d.lcmlog --estimators ukf2d ema --summary d.json\n"
        "  pidrone replay square.lcmlog --estimators ukf7d --summary square.json"
        "   # 7-D: each state's RMSE, ±1σ and the NEES",
        on_zenoh=False,
    ),
    Command(
        "up",
        "start a set of services, as the handout's state_estimator.py",
        "pidrone.services.tools.up",
        "add_arguments",
        "up_main",
    ),
    Command(
        "record",
        "record keys to an LCM log until Ctrl-C",
        "pidrone.services.recorder",
        "add_record_arguments",
        "build_recorder",
        "examples:\n"
        "  pidrone record 'pidrone/**' --out flight.lcmlog --duration 60\n"
        "  pidrone record 'sensor/*' --out sensors.lcmlog     # this drone's sensors",
        service="recorder",
        config="RecordConfig",
    ),
    Command(
        "play",
        "publish a recorded or simulated log on its keys, or on another drone's",
        "pidrone.services.tools.play",
        "add_arguments",
        "build",
        "examples:\n"
        "  pidrone play flight.lcmlog --speed 0            # its own keys, as fast as possible\n"
        "  pidrone play flight.lcmlog --start 20 --duration 10   # 10 s of it, from 20 s in\n"
        "  pidrone play flight.lcmlog --drone pi7 --loop   # as drone pi7's, over and over\n"
        "  pidrone play flight.lcmlog --keys sensor/range sensor/imu "
        "--remap pidrone/flight=pidrone/pi7\n\n"
        "--drone D publishes every pidrone/<drone>/... key of the log as pidrone/D/... (after\n"
        "--remap); without it the keys are the log's own. A log that holds several drones is\n"
        "refused with --drone: choose one with --keys. A loop repeats the header times, so an\n"
        "estimator starts over at each pass, as it does when a sensor clock jumps back.",
        service="player",
        defaults=(("drone", None),),  # None unless given: a given --drone renames the keys
        config="PlayPartConfig",
    ),
    Command(
        "echo",
        "print the messages on a key expression",
        "pidrone.services.tools.echo",
        "add_arguments",
        "build",
        "examples:\n"
        "  pidrone echo sensor/range --field range > ir_data.txt   # this drone's range\n"
        "  pidrone echo 'pidrone/*/state/ukf2d' -n 3               # every drone's estimate\n"
        "  pidrone echo sensor/imu --drone pi7 --field linear_acceleration.2",
        service="echo",
        config="EchoConfig",
    ),
    Command(
        "pub",
        "publish a message from the command line, once or at a rate, like rostopic pub",
        "pidrone.services.tools.pub",
        "add_arguments",
        "build",
        "examples:\n"
        "  pidrone pub sensor/range range_t range=0.4                  # one message\n"
        "  pidrone pub sensor/range range_t range=0.4 --rate 10 -n 5   # five at 10 Hz\n"
        "  pidrone pub sensor/imu imu_t linear_acceleration.2=0.5 --rate 50 --drone pi7",
        service="pub",
        config="PubConfig",
    ),
    Command(
        "hz",
        "the rate of a key every second, and the min/max/std of its gaps, like rostopic hz",
        "pidrone.services.tools.topics",
        "add_hz_arguments",
        "build_hz",
        "examples:\n"
        "  pidrone hz sensor/range                  # this drone's range sensor, until Ctrl-C\n"
        "  pidrone hz 'pidrone/*/sensor/*' --seconds 5\n"
        "  pidrone hz sensor/imu --drone pi7 --count 3",
        service="hz",
        config="HzConfig",
    ),
    Command(
        "topic list",
        "the keys on the bus with their types and rates, and the services alive",
        "pidrone.services.tools.topics",
        "add_list_arguments",
        "list_main",
        "examples:\n"
        "  pidrone topic list                       # every drone, a 2 s listen\n"
        "  pidrone topic list --seconds 5 --json > topics.json\n"
        "  pidrone topic list 'sensor/*' --drone pi7",
    ),
    Command(
        "topic info",
        "a key's types, publishers (their sessions and rates) and subscribers, like rostopic info",
        "pidrone.services.tools.topics",
        "add_info_arguments",
        "info_main",
        "examples:\n"
        "  pidrone topic info sensor/range              # this drone's range key\n"
        "  pidrone topic info pidrone/pi7/sensor/imu --seconds 5 --json",
    ),
    Command(
        "watch",
        "live terminal view of a drone's estimators against truth",
        "pidrone.services.tools.watch",
        "add_arguments",
        "watch_main",
        "example: pidrone watch --plot run.png",
    ),
    Command(
        "dashboard",
        "the web dashboard: Height Readings and UKF Analysis, live in a browser",
        "pidrone.services.dashboard",
        "add_arguments",
        "dashboard_main",
    ),
    Command(
        "foxglove",
        "a Foxglove WebSocket server: every key a channel, live in Foxglove",
        "pidrone.services.foxglove_server",
        "add_arguments",
        "build",
        "examples:\n"
        "  pidrone foxglove                             # this drone's keys on ws://127.0.0.1:8766\n"
        "  pidrone foxglove --all-drones --silence 10   # every drone on the bus\n"
        "  pidrone foxglove --keys sensor/range 'state/*' 'analysis/*' --drone pi7\n"
        "  pidrone foxglove --host 0.0.0.0 --connect tcp/192.168.1.10:7447  # a classroom router\n"
        "  pidrone up --others simulator --foxglove     # the services, and this beside them\n\n"
        "Then in Foxglove: Open connection, Foxglove WebSocket, ws://127.0.0.1:8766, and the\n"
        "layout course_docs/foxglove/pidrone-layout.json (Height Readings, UKF Analysis).",
        service="foxglove",
        config="FoxgloveConfig",
    ),
    Command(
        "doctor",
        "which services are alive and which keys carry data, at what rate",
        "pidrone.services.tools.doctor",
        "add_arguments",
        "doctor_main",
        "example: pidrone doctor --seconds 5 --connect tcp/192.168.1.10:7447",
    ),
    Command(
        "router",
        "a Zenoh router for a classroom of drones (clients join with --connect)",
        "pidrone.services.router",
        "add_arguments",
        "router_main",
        "example: pidrone router --listen tcp/0.0.0.0:7447",
    ),
    Command(
        "bridge lcm",
        "the live bus on LCM's UDP multicast, for lcm-spy and lcm-logger",
        "pidrone.services.lcm_bridge",
        "add_arguments",
        "build",
        "examples:\n"
        "  pidrone bridge lcm                           # this drone's keys, to LCM's default\n"
        "  lcm-logger bus.lcmlog                        # then: records them, as LCM channels\n"
        "  pidrone bridge lcm --keys 'sensor/*' --url 'udpm://239.255.76.67:7668?ttl=0'\n"
        "  pidrone bridge lcm --to-zenoh sensor/range   # and LCM's range_t into Zenoh\n\n"
        "A channel is a Zenoh key, its payload the same LCM bytes; LCM channels are 63 bytes\n"
        "at most (a longer key is refused). --url defaults to $LCM_DEFAULT_URL, as LCM's tools.\n"
        "course_docs/lcm_tools.md: lcm-spy (its types jar) and lcm-logger on the bus.",
        service="bridge",
        config="BridgeConfig",
    ),
    Command(
        "log import",
        "turn a flight log (.tlog, DataFlash .bin) into a scenario to replay and grade",
        "pidrone.services.tools.log_import",
        "add_arguments",
        "import_main",
        "example: pidrone log import flight.tlog --out flight.lcmlog && "
        "pidrone replay flight.lcmlog",
        on_zenoh=False,
    ),
    Command(
        "log info",
        "what an LCM log holds: duration, keys, counts, rates, types, like rosbag info",
        "pidrone.services.tools.log_info",
        "add_arguments",
        "info_main",
        "examples:\n"
        "  pidrone log info flight.lcmlog\n"
        "  pidrone log info out/demo/run.lcmlog --json",
        on_zenoh=False,
    ),
    Command(
        "log export",
        "an LCM log as an MCAP file of JSON messages, to open in Foxglove",
        "pidrone.services.tools.log_export",
        "add_arguments",
        "export_main",
        "examples:\n"
        "  pidrone log export out/demo/run.lcmlog --mcap run.mcap\n"
        "  pidrone log export flight.lcmlog --mcap flight.mcap --keys 'state/*' sensor/range\n\n"
        "Each key is a channel (its topic the key) of JSON messages with a JSON Schema, log time\n"
        "= header.utime, a NaN written as null. In Foxglove: Open local file, then plot e.g.\n"
        "pidrone/vm/state/ukf2d.mean[0] and .sigma[0] (course_docs/flight_logs.md).",
        on_zenoh=False,
    ),
    Command(
        "calibrate imu",
        "accelerometer zero of the flight controller's IMU (level, still), for imu_bridge",
        "pidrone.services.tools.calibrate",
        "add_arguments",
        "calibrate_main",
        "example: pidrone calibrate imu --mavlink serial:/dev/ttyAMA0:115200",
        on_zenoh=False,
    ),
    Command(
        "sim-fc",
        "a simulated MAVLink flight controller on UDP, for imu_bridge without hardware",
        "pidrone.services.hardware.mavlink_sim_fc",
        "add_arguments",
        "sim_fc_main",
        "example: pidrone sim-fc --udp 127.0.0.1:14550 --pitch 10",
        on_zenoh=False,
    ),
    Command(
        "classroom",
        "make the student template repo and the reference repo",
        "pidrone.services.tools.classroom",
        "add_arguments",
        "classroom_main",
        "example: pidrone classroom template ../ukf2d-template",
        on_zenoh=False,
    ),
)
