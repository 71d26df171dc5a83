"""The ``qpik`` command line: ``serve`` a worker, or query the workers.

::

    qpik serve [--robot NAME | PATH.urdf:TIP_FRAME | PATH.xml:TIP_FRAME]...
               [--mode peer|client|router]
               [--listen ENDPOINT]... [--connect ENDPOINT]... [--config FILE.json5]
               [--prefix qpik] [--max-payload BYTES] [--debug-fault] [--log-level INFO]
    qpik router [--listen ENDPOINT]... [--connect ENDPOINT]... [--config FILE.json5]
    qpik robots
    qpik info ROBOT
    qpik fk ROBOT --q Q1 Q2 ... [--frame FRAME]...
    qpik jacobian ROBOT --q Q1 Q2 ... [--frame FRAME] [--reference world_aligned]
    qpik statics ROBOT --q Q1 ... --force FX FY FZ --torque NX NY NZ [--frame FRAME]
    qpik distances ROBOT --q Q1 ... [--obstacles JSON|FILE|-] [--no-self-collision]
                   [--max-distance M]
    qpik ik ROBOT --target X Y Z [W QX QY QZ] | --target JSON [--seed Q1 ...] [--method qp]
            [--obstacles JSON|FILE|-] [--self-collision] [--minimum-distance M]
    qpik step ROBOT --request FILE|-
    qpik servo ROBOT (--twist VX VY VZ WX WY WZ | --joint-velocity V1 ...) [--q Q1 ...]
               [--duration 2] [--rate 100] [--tool-axes]

The query commands take ``--connect`` (repeatable), ``--config``, ``--prefix``
and ``--timeout``. Each prints the reply body as JSON on stdout and exits 0;
an error reply is printed on stderr as ``qpik <command>: <code>: <message>``
with exit code 1 (2 for a malformed command line, argparse's convention).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import re
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from qpik.robots import Robot, available, load, load_mjcf, load_urdf
from qpik.robots.errors import InvalidInput, QpikError

from .config import (
    DEFAULT_ENDPOINT,
    DEFAULT_PREFIX,
    MODES,
    ROUTER_CONFIG,
    build_config,
    listen_endpoints,
)
from .protocol import MAX_PAYLOAD_BYTES
from .requests.step import TASK_TYPES
from .servo import SWITCH_INTERVAL
from .session import EndpointInUse, open_session
from .worker import Worker

logger = logging.getLogger(__name__)

#: Robots ``qpik serve`` serves when no ``--robot`` is given.
DEFAULT_ROBOTS = ("panda", "ur5")


def load_robot(spec: str) -> Robot:
    """Return the robot of a ``--robot`` value.

    A bundled name, ``PATH.urdf:TIP_FRAME`` (Pinocchio backend) or
    ``PATH.xml:TIP_FRAME`` (an MJCF model, MuJoCo backend).

    Raises:
        UnknownRobot: Not a bundled name (and not a model file spec).
        MissingTipFrame: A model file without its tip frame (``PATH`` or ``PATH:``);
            the message lists the model's candidate tips.
        ModelError, UnknownFrame: The model cannot be loaded with that tip frame.
    """
    path, colon, tip = spec.rpartition(":")
    if colon and not tip:
        return load(path)  # a model file with an empty tip: the tip-frame advice
    if colon and path.lower().endswith(".urdf"):
        return load_urdf(Path(path), tip)
    if colon and path.lower().endswith(".xml"):
        return load_mjcf(Path(path), tip)
    return load(spec)


#: ``qpik step --help``'s example: the smallest useful request body, and where the rest is.
STEP_EPILOG = """\
A minimal request body, for panda (7 joints): one 10 ms step of the tip toward a pose
(a position [m] and a unit quaternion, scalar first) in the base frame:

  {"q": [0, 0, 0, -1.5, 0, 1.5, 0.7], "dt": 0.01,
   "tasks": [{"type": "frame",
              "target": {"position": [0.5, 0.0, 0.5],
                         "orientation": {"w": 0.0, "x": 1.0, "y": 0.0, "z": 0.0}}}]}

  qpik step panda --request body.json     (or --request - to read it from stdin)

""" + (
    f"Task types: {', '.join(TASK_TYPES)}.\n"
    'Every field, task, limit and default is in docs/protocol.md, section "step".\n'
)

#: Numbers argparse must not take for options: it only knows ``-1`` and ``-.5``, not ``-1e-3``.
_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


class _Parser(argparse.ArgumentParser):
    """An argparse parser that reads ``-1e-3`` as a number, not as an option."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBER


def _network_arguments(parser: argparse.ArgumentParser) -> None:
    """``--listen``, ``--connect`` and ``--config``, as ``serve`` and ``router`` take them."""
    parser.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help=f"repeatable; default {DEFAULT_ENDPOINT}, none in client mode",
    )
    parser.add_argument("--connect", action="append", metavar="ENDPOINT", help="repeatable")
    parser.add_argument(
        "--config", metavar="FILE.json5", help="zenoh config file (instead of the embedded default)"
    )


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="qpik", description="Differential inverse kinematics as a QP, served over zenoh."
    )
    commands = parser.add_subparsers(
        dest="command", required=True, metavar="COMMAND", parser_class=_Parser
    )

    serve = commands.add_parser("serve", help="run a worker until SIGINT or SIGTERM")
    serve.add_argument(
        "--robot",
        action="append",
        metavar="NAME|PATH.urdf:TIP|PATH.xml:TIP",
        help=f"robot to serve, repeatable (default: {' '.join(DEFAULT_ROBOTS)}; "
        f"bundled: {', '.join(available())})",
    )
    serve.add_argument("--mode", choices=MODES, help="zenoh mode (default: peer)")
    _network_arguments(serve)
    serve.add_argument("--prefix", default=DEFAULT_PREFIX, help="key prefix (default: qpik)")
    serve.add_argument(
        "--max-payload",
        type=int,
        default=MAX_PAYLOAD_BYTES,
        metavar="BYTES",
        help=f"largest request payload read (default: {MAX_PAYLOAD_BYTES}, 1 MiB)",
    )
    serve.add_argument(
        "--debug-fault",
        action="store_true",
        help="also serve <prefix>/<robot>/fault, whose handler raises (tests the internal path)",
    )
    serve.add_argument("--log-level", default="INFO", help="logging level (default: INFO)")

    router = commands.add_parser(
        "router", help="run a zenoh router (no robots) until SIGINT or SIGTERM"
    )
    _network_arguments(router)
    router.add_argument("--log-level", default="INFO", help="logging level (default: INFO)")

    def query(name: str, help_text: str, epilog: str | None = None) -> argparse.ArgumentParser:
        sub = commands.add_parser(
            name,
            help=help_text,
            description=help_text[0].upper() + help_text[1:] + ".",
            epilog=epilog,
            formatter_class=argparse.RawDescriptionHelpFormatter,  # keeps the epilog's layout
        )
        sub.add_argument(
            "--connect",
            action="append",
            metavar="ENDPOINT",
            help=f"worker or router to reach, repeatable (default: {DEFAULT_ENDPOINT})",
        )
        sub.add_argument("--config", metavar="FILE.json5", help="zenoh config file")
        sub.add_argument("--prefix", default=DEFAULT_PREFIX, help="key prefix (default: qpik)")
        sub.add_argument(
            "--timeout",
            type=float,
            default=10.0,
            metavar="SECONDS",
            help="how long to wait for the reply, retries included (default: 10)",
        )
        if name != "robots":
            sub.add_argument("robot", metavar="ROBOT")
        return sub

    query("robots", "list the robots the workers serve")
    query("info", "joints, limits and frames of a robot")
    fk = query("fk", "poses of frames at q")
    fk.add_argument("--q", type=float, nargs="+", required=True, metavar="Q")
    fk.add_argument("--frame", action="append", metavar="FRAME", help="repeatable; default: tip")
    jacobian = query("jacobian", "Jacobian and singularity analysis at q")
    jacobian.add_argument("--q", type=float, nargs="+", required=True, metavar="Q")
    jacobian.add_argument("--frame")
    jacobian.add_argument("--reference", choices=("local", "world", "world_aligned"))
    statics = query("statics", "joint torques balancing a wrench")
    statics.add_argument("--q", type=float, nargs="+", required=True, metavar="Q")
    statics.add_argument("--force", type=float, nargs=3, required=True, metavar="F")
    statics.add_argument("--torque", type=float, nargs=3, default=[0.0, 0.0, 0.0], metavar="N")
    statics.add_argument("--frame")
    statics.add_argument("--reference", choices=("local", "world", "world_aligned"))
    distances = query("distances", "signed distances between the links, and to obstacles, at q")
    distances.add_argument("--q", type=float, nargs="+", required=True, metavar="Q")
    _obstacles_argument(distances)
    distances.add_argument(
        "--no-self-collision",
        dest="self_collision",
        action="store_false",
        default=None,
        help="leave out the pairs of links",
    )
    distances.add_argument("--max-distance", type=float, metavar="M", help="[m] (default: none)")
    ik = query("ik", "a configuration that puts the frame at a target position or pose")
    ik.add_argument(
        "--target",
        nargs="+",
        required=True,
        metavar="V",
        help="X Y Z (position only) or X Y Z W QX QY QZ (a pose) in the base frame, "
        "or a JSON target",
    )
    ik.add_argument("--frame")
    ik.add_argument("--seed", type=float, nargs="+", metavar="Q")
    ik.add_argument("--method", choices=("qp", "pinv", "dls"))
    ik.add_argument("--solver")
    ik.add_argument("--timeout-ms", type=float)
    _obstacles_argument(ik)
    ik.add_argument(
        "--self-collision",
        action="store_true",
        default=None,
        help="the solution also keeps its links apart",
    )
    ik.add_argument(
        "--minimum-distance", type=float, metavar="M", help="the gap kept [m] (default: 0.005)"
    )
    step = query("step", "one differential-IK step, request body from a file or stdin", STEP_EPILOG)
    step.add_argument("--request", required=True, metavar="FILE|-")
    servo = query(
        "servo", "stream one command to a servo session, print its setpoints as JSON lines"
    )
    command = servo.add_mutually_exclusive_group(required=True)
    command.add_argument("--twist", type=float, nargs=6, metavar="V", help="[m/s] then [rad/s]")
    command.add_argument("--joint-velocity", type=float, nargs="+", metavar="V", help="[rad/s]")
    servo.add_argument("--q", type=float, nargs="+", metavar="Q", help="start (default: middle)")
    servo.add_argument("--duration", type=float, default=2.0, help="[s] (default: 2)")
    servo.add_argument("--rate", type=float, help="setpoints per second [Hz] (default: 100)")
    servo.add_argument("--tool-axes", action="store_true", help="the twist in the tool's axes")
    return parser


def _obstacles_argument(parser: argparse.ArgumentParser) -> None:
    """``--obstacles``: a JSON list, a file holding one, or ``-`` for stdin."""
    parser.add_argument(
        "--obstacles",
        metavar="JSON|FILE|-",
        help='the obstacles: a JSON list (\'[{"type": "sphere", ...}]\'), '
        "a file holding one, or - for stdin (default: none)",
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``qpik`` command line; return the exit code."""
    args = _parser().parse_args(argv)
    if args.command == "serve":
        return _serve(args)
    if args.command == "router":
        return _router(args)
    if args.command == "servo":
        return _servo(args)
    try:
        path, body = _request(args)
    except QpikError as exc:
        return _fail(args.command, exc)
    except OSError as exc:
        print(f"qpik {args.command}: {exc}", file=sys.stderr)
        return 1
    from .client import Client  # the client opens a session: only when querying

    try:
        with Client(
            connect=args.connect, config=args.config, timeout=args.timeout, prefix=args.prefix
        ) as client:
            if path == "robots":
                reply: Any = {"robots": client.robots()}
            else:
                reply = client.request(path, body)
    except QpikError as exc:
        return _fail(args.command, exc)
    try:
        json.dump(reply, sys.stdout, indent=2)
        sys.stdout.write("\n")
        sys.stdout.flush()
    except BrokenPipeError:  # e.g. piped into `head`: the reader has what it wanted
        sys.stderr.close()
    return 0


def _fail(command: str, exc: QpikError) -> int:
    print(f"qpik {command}: {exc.code}: {exc.message}", file=sys.stderr)
    return 1


def _request(args: argparse.Namespace) -> tuple[str, dict[str, Any] | None]:
    """Return the key (under the prefix) and body of a query command."""
    command = args.command
    if command == "robots":
        return "robots", None
    path = f"{args.robot}/{command}"
    if command == "info":
        return path, None
    if command == "fk":
        return path, _compact({"q": args.q, "frames": args.frame})
    if command == "jacobian":
        return path, _compact({"q": args.q, "frame": args.frame, "reference": args.reference})
    if command == "statics":
        wrench = {"force": args.force, "torque": args.torque}
        return path, _compact(
            {"q": args.q, "frame": args.frame, "wrench": wrench, "reference": args.reference}
        )
    if command == "distances":
        return path, _compact(
            {
                "q": args.q,
                "obstacles": None if args.obstacles is None else _obstacles(args.obstacles),
                "self_collision": args.self_collision,
                # inf is "no limit", which JSON says by leaving the field out
                "max_distance": None if args.max_distance == math.inf else args.max_distance,
            }
        )
    if command == "ik":
        return path, _compact(
            {
                "target": _target(args.target),
                "frame": args.frame,
                "seed": args.seed,
                "method": args.method,
                "solver": args.solver,
                "timeout_ms": args.timeout_ms,
                "obstacles": None if args.obstacles is None else _obstacles(args.obstacles),
                "self_collision": args.self_collision,
                "collision": None
                if args.minimum_distance is None
                else {"minimum_distance": args.minimum_distance},
            }
        )
    text = sys.stdin.read() if args.request == "-" else Path(args.request).read_text()
    try:
        body = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidInput("request", "a JSON object (the step request body)", str(exc)) from exc
    if not isinstance(body, dict):
        raise InvalidInput("request", "a JSON object (the step request body)", type(body).__name__)
    return path, body


def _obstacles(value: str) -> Any:
    """Return the list of ``--obstacles``: JSON text (``[...]``), a file holding it, or ``-``."""
    if value.lstrip().startswith("["):
        text = value
    else:
        text = sys.stdin.read() if value == "-" else Path(value).read_text()
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidInput("obstacles", "a JSON list of obstacles", str(exc)) from exc


def _compact(body: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in body.items() if v is not None}


def _target(values: list[str]) -> Any:
    """Return the wire target of ``--target``: JSON text, or 3 or 7 numbers.

    Three numbers are a position, ``{"position"}`` alone (position-only IK); seven a
    pose, the quaternion scalar first as on the wire.
    """
    if len(values) == 1 and values[0].lstrip().startswith("{"):
        try:
            return json.loads(values[0])
        except json.JSONDecodeError as exc:
            raise InvalidInput("target", "a JSON pose", str(exc)) from exc
    try:
        numbers = [float(v) for v in values]
    except ValueError as exc:
        raise InvalidInput("target", "X Y Z [W QX QY QZ] numbers or a JSON pose") from exc
    if not all(math.isfinite(v) for v in numbers):  # JSON cannot carry them to the worker
        raise InvalidInput("target", "finite numbers (X Y Z [W QX QY QZ])", " ".join(values))
    if len(numbers) == 3:
        return {"position": numbers}
    if len(numbers) != 7:
        raise InvalidInput("target", "3 or 7 numbers (X Y Z [W QX QY QZ])", f"{len(numbers)}")
    w, x, y, z = numbers[3:]
    return {"position": numbers[:3], "orientation": {"w": w, "x": x, "y": y, "z": z}}


def _logging(level: str) -> None:
    logging.basicConfig(
        level=level.upper(),
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )


def _stop_on_signals() -> threading.Event:
    """Return an event that SIGINT or SIGTERM sets (logged once)."""
    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        logger.info("received %s, shutting down", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    return stop


def _router(args: argparse.Namespace) -> int:
    """Run a zenoh router: the embedded router default, or ``--config``, then the overrides."""
    _logging(args.log_level)
    try:
        config = build_config(
            config_file=args.config,
            mode="router",
            listen=args.listen,
            connect=args.connect,
            default=ROUTER_CONFIG,
        )
    except QpikError as exc:
        return _fail("router", exc)
    stop = _stop_on_signals()
    try:
        session = open_session(config)
    except EndpointInUse as exc:
        print(f"qpik router: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:  # zenoh's own errors, as ZError
        print(f"qpik router: cannot start the zenoh session: {exc}", file=sys.stderr)
        return 1
    try:
        logger.info(
            "zenoh router %s listening on %s",
            session.zid(),
            ", ".join(listen_endpoints(config)) or "no endpoint",
        )
        stop.wait()
    finally:
        session.close()
        logger.info("zenoh router stopped")
    return 0


def _serve(args: argparse.Namespace) -> int:
    _logging(args.log_level)
    sys.setswitchinterval(SWITCH_INTERVAL)  # servo sessions' clocks (see its definition)
    try:
        robots = [load_robot(spec) for spec in (args.robot or DEFAULT_ROBOTS)]
        config = build_config(
            config_file=args.config, mode=args.mode, listen=args.listen, connect=args.connect
        )
        worker = Worker(
            robots,
            config,
            prefix=args.prefix,
            debug_fault=args.debug_fault,
            max_payload=args.max_payload,
        )
    except QpikError as exc:
        return _fail("serve", exc)
    stop = _stop_on_signals()
    try:
        worker.open()
    except EndpointInUse as exc:
        print(f"qpik serve: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:  # zenoh's own errors, as ZError
        print(f"qpik serve: cannot start the zenoh session: {exc}", file=sys.stderr)
        return 1
    try:
        stop.wait()
    finally:
        worker.close()
    return 0


def _servo(args: argparse.Namespace) -> int:
    """``qpik servo``: open a session, re-send the command, print each setpoint as a JSON line."""
    from .client import Client  # the client opens a session: only when querying
    from .servo_client import RESEND_PERIOD

    try:
        with Client(
            connect=args.connect, config=args.config, timeout=args.timeout, prefix=args.prefix
        ) as client:
            q = args.q
            if q is None:
                lower, upper, _ = Client.joint_limits(client.info(args.robot))
                q = np.where(np.isfinite(lower + upper), (lower + upper) / 2, 0.0)
            kind = "twist" if args.twist is not None else "joint_velocity"
            with client.servo(args.robot, q, kind, args.rate) as servo:
                if args.twist is not None:
                    frame = "tool" if args.tool_axes else "base"

                    def send() -> None:
                        servo.send_twist(args.twist[:3], args.twist[3:], frame)
                else:

                    def send() -> None:
                        servo.send_joint_velocity(args.joint_velocity)

                send()
                sent = start = time.monotonic()
                for setpoint in servo.setpoints(timeout=max(args.timeout, 1.0)):
                    print(json.dumps(setpoint.to_json()), flush=True)
                    now = time.monotonic()
                    if now - start >= args.duration:
                        break
                    if now - sent >= RESEND_PERIOD:
                        send()
                        sent = now
    except QpikError as exc:
        return _fail(args.command, exc)
    except BrokenPipeError:  # e.g. piped into `head`: the reader has what it wanted
        sys.stderr.close()
        return 0
    # The session refused the command (every re-sent copy alike): say so once, and fail.
    refusals = dict.fromkeys(s.message for s in servo.statuses if s.status == "error")
    for message in refusals:
        print(f"qpik servo: invalid_request: {message}", file=sys.stderr)
    return 1 if refusals else 0
