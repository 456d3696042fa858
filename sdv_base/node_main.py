"""The one `main()` every sdv node shares (the ros2/examples shape): init, build the
node, spin; Ctrl-C and external shutdown leave quietly (also when they cut a callback
off mid-publish); a start-up error of a known kind (bad parameter, bad checkpoint)
exits 2 with one line."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from typing import Any

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

# The clock of the nodes' watchdog timers (lockstep and input timeouts, free-running
# steps): wall time, also where use_sim_time puts the node's own clock on /clock, which
# advances only when town_sim steps.
WALL = Clock(clock_type=ClockType.STEADY_TIME)


def run_node(
    make_node: Callable[[], Node], name: str, fatal: tuple[type[Exception], ...] = (ValueError,), args: list[str] | None = None
) -> None:
    # Localhost discovery unless the user chose otherwise: a node started directly (ros2
    # run, a launch file) must not join every participant on the subnet by default.
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    argv = list(sys.argv if args is None else args)
    from rclpy.utilities import remove_ros_args

    if any(a in ("-h", "--help") for a in remove_ros_args(argv)[1:]):
        raise SystemExit(print_help(make_node, name, argv))
    rclpy.init(args=args)
    node = None
    try:
        node = make_node()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:
        if node is not None and _shutting_down():
            # Ctrl-C shut the context down while a callback was running (a publish on a
            # context that is gone raises), or the KeyboardInterrupt landed inside a
            # pybind11 call (take_message: 'Unable to convert call argument'): the node
            # is stopping anyway, no traceback
            pass
        elif isinstance(exc, (*fatal, ParameterException)):
            # e.g. `-p town_seed:=abc`: rclpy's own exception, one line instead of a traceback
            print(f"{name}: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}")
            raise SystemExit(2) from None
        else:
            raise
    finally:
        sys.unraisablehook = _one_line_unraisable(name)
        if node is not None:
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001 - only after a shutdown, see above
                if rclpy.ok():
                    raise
        rclpy.try_shutdown()


def print_help(make_node: Callable[[], Node], name: str, argv: list[str]) -> int:
    """`<node> --help`: what the node is and every parameter it declares (type, default,
    description), read from the node itself, then exit 0 (the node is built in a private
    context on a domain of its own and torn down; nothing is spun)."""
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(args=[argv[0], *(argv[argv.index("--ros-args") :] if "--ros-args" in argv else [])], context=ctx, domain_id=232)
    node = None
    try:
        node = make_node(context=ctx)  # type: ignore[call-arg]
        doc = (sys.modules[type(node).__module__].__doc__ or "").strip()
        print(f"usage: ros2 run sdv {name} [--ros-args -p NAME:=VALUE ... | --params-file FILE]\n")
        if doc:
            print(doc + "\n")
        print("parameters (set with -p NAME:=VALUE; read-only ones only at start):")
        for pname in sorted(node._parameters):
            value = node.get_parameter(pname).value
            d = node.describe_parameter(pname)
            ro = ", read-only" if d.read_only else ""
            print(f"  {pname} = {value!r}{ro}" + (f"\n      {d.description}" if d.description else ""))
    except Exception as exc:  # noqa: BLE001 - help must not fail on a node that cannot start here
        print(f"{name}: cannot list the parameters here: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}")
        return 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    return 0


def _one_line_unraisable(name: str) -> Callable:
    """From shutdown on, an exception raised where Python cannot pass it on (a finaliser
    such as rclpy's `Future.__del__`, collected as the node is torn down) is one line, not
    a traceback: seen once in CI under load, `sdv-graph`'s Ctrl-C test found an
    "Exception ignored in" traceback from rclpy/task.py in the expert node's output."""

    def hook(u: Any) -> None:
        where = getattr(u.object, "__qualname__", None) or type(u.object).__name__
        print(f"{name}: ignored while shutting down, in {where}: {u.exc_type.__name__}: {u.exc_value}", file=sys.stderr)

    return hook


def _shutting_down(grace_s: float = 1.0) -> bool:
    """Whether the context is going down, waiting up to `grace_s` for it: rclpy's
    signal handler raises KeyboardInterrupt in the main thread at once but shuts the
    contexts down from its own thread a moment later, so an exception the signal caused
    can be seen while `rclpy.ok()` is still True (seen in CI: a SIGINT during
    take_message). A real error costs `grace_s` more before its traceback."""
    deadline = time.monotonic() + grace_s
    while rclpy.ok():
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.02)
    return True


def ranged(description: str, lo: float, hi: float, read_only: bool = False) -> Any:
    """A parameter descriptor with the range ROS enforces (an integer range when both
    ends are ints, else a continuous floating-point one): a value outside it is refused
    by rclpy itself, at start-up (one line, exit 2, through run_node) and at runtime."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    d = ParameterDescriptor(description=f"{description} ({lo}..{hi})", read_only=read_only)
    if isinstance(lo, int) and isinstance(hi, int):
        d.integer_range = [IntegerRange(from_value=lo, to_value=hi, step=1)]
    else:
        d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    return d


def choice(description: str, options: tuple[str, ...] | list[str], read_only: bool = False) -> Any:
    """A string parameter's descriptor naming its options (checked by `check_choices`)."""
    from rcl_interfaces.msg import ParameterDescriptor

    return ParameterDescriptor(
        description=f"{description} (one of {', '.join(options)})",
        read_only=read_only,
        additional_constraints=f"one of {', '.join(options)}",
    )


def check_choices(node: Node, options: dict[str, tuple[str, ...] | list[str]]) -> None:
    """Refuse a string parameter outside its options, at start (ValueError: one line and
    exit 2 through run_node) and at runtime (the set is refused with the options named),
    so a typo never silently falls back to a default."""
    from rcl_interfaces.msg import SetParametersResult

    def bad(name: str, value: Any) -> str | None:
        opts = options.get(name)
        if opts is not None and value not in opts:
            return f"{name} {value!r} is not one of {', '.join(opts)}"
        return None

    for name in options:
        why = bad(name, node.get_parameter(name).value)
        if why:
            raise ValueError(why)

    def on_set(params: list) -> SetParametersResult:
        for p in params:
            why = bad(p.name, p.value)
            if why:
                return SetParametersResult(successful=False, reason=why)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
