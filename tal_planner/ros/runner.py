"""Running nodes: one node standalone in its own process (``run_node``: ``--ros-args``, the
``autostart`` lifecycle start, a ``spin_once`` executor thread, SIGINT/SIGTERM to exit 0), and
polling for something the executor threads deliver."""
from __future__ import annotations

import functools
import sys
import time
import traceback


def wait_for(fn, timeout_s: float, period_s: float = 0.01):
    """Poll fn() (wall time) until it returns something truthy or timeout_s passes; returns
    fn()'s last value (falsy on time-out)."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        v = fn()
        if v:
            return v
        time.sleep(period_s)
    return fn()


def spin_lifecycle_node(make_node, multi_threaded: bool = False, args=None) -> int:
    """Standalone lifecycle node (kept for callers of the old name): see ``run_node``."""
    return run_node(make_node, args=args, lifecycle=True, multi_threaded=multi_threaded)


class StopFlag:
    """Set by SIGINT/SIGTERM (``install()``); ``name`` is the signal's name."""

    def __init__(self):
        import threading
        self.event = threading.Event()
        self.name = ""

    def install(self) -> "StopFlag":
        import signal
        import threading

        def handler(signum, _frame):
            if self.event.is_set() and signum == signal.SIGINT:
                raise KeyboardInterrupt  # a second Ctrl-C: stop waiting for the orderly exit
            self.name = signal.Signals(signum).name
            self.event.set()

        self._old = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, handler)
        return self

    def uninstall(self) -> None:
        """Put back the handlers ``install`` replaced (for callers that run in-process)."""
        import signal
        for sig, old in getattr(self, "_old", {}).items():
            signal.signal(sig, old)
        self._old = {}

    def is_set(self) -> bool:
        return self.event.is_set()

    def set(self) -> None:
        self.event.set()

    def wait(self, timeout=None) -> bool:
        return self.event.wait(timeout)


class Spinner:
    """An executor spun by ``spin_once`` in a thread until ``stop()`` (which joins the thread
    before the caller destroys nodes or shuts the context down: a thread still inside
    ``spin()`` at interpreter exit aborts the process, "terminate called without an active
    exception"). An ExternalShutdownException (context shut down elsewhere) ends the loop."""

    def __init__(self, executor, name: str = "tal-executor", period_s: float = 0.1):
        import threading
        self.executor = executor
        self.period_s = period_s
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self.thread.start()

    def _loop(self) -> None:
        from rclpy.executors import ExternalShutdownException
        while not self._stop.is_set():
            try:
                self.executor.spin_once(timeout_sec=self.period_s)
            except (ExternalShutdownException, KeyboardInterrupt):
                break
            except Exception as exc:  # noqa: BLE001 - a shutdown race or a callback bug
                if self._stop.is_set() or not self.executor.context.ok():
                    break
                self.error = exc
                traceback.print_exc()

    def alive(self) -> bool:
        return self.thread.is_alive()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self.thread.join(timeout_s)


def lifecycle_state(node) -> str:
    """Label of a LifecycleNode's current primary state ('unconfigured', 'active', ...)."""
    return node._state_machine.current_state[1]


def autostart(node, stop=None) -> bool:
    """configure + activate (the ``autostart`` parameter's job); False if a transition failed or
    a stop was requested meanwhile."""
    from rclpy.lifecycle import TransitionCallbackReturn
    log = node.get_logger()
    for name in ("configure", "activate"):
        if stop is not None and stop.is_set():
            return False
        r = getattr(node, f"trigger_{name}")()
        if r != TransitionCallbackReturn.SUCCESS:
            log.error(f"autostart: {name} returned {r.name if hasattr(r, 'name') else r}; now "
                      f"{lifecycle_state(node)} (waiting for a lifecycle manager)")
            return False
    log.info("autostart: active")
    return True


def finish_lifecycle(node) -> None:
    """Take a lifecycle node to finalized through the standard shutdown transition (its
    on_shutdown stops what it started), unless it is there already."""
    try:
        if lifecycle_state(node) in ("unconfigured", "inactive", "active"):
            node.trigger_shutdown()
    except Exception as exc:  # noqa: BLE001 - exiting anyway
        try:
            node.get_logger().warning(f"shutdown transition failed: {exc!r}")
        except Exception:  # noqa: BLE001
            pass


def init_rclpy(args=None):
    """rclpy.init with the process's ``--ros-args`` and without rclpy's signal handlers (the
    caller's StopFlag handles SIGINT/SIGTERM, so the context stays valid until the node has
    finished). Returns the argv left after the ROS arguments."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from rclpy.utilities import remove_ros_args
    argv = list(sys.argv if args is None else args)
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    return remove_ros_args(args=argv)


def run_node(make_node, args=None, *, lifecycle: bool = True, multi_threaded: bool = False,
             main=None) -> int:
    """Run one node in this process the way ``ros2 run`` runs one: ``--ros-args`` (params
    files, ``-p``, remaps, ``__node``/``__ns``) from ``args`` (default sys.argv); SIGINT/SIGTERM
    end it with exit status 0.

    A lifecycle node with ``autostart`` true (the default) is configured and activated; with
    ``autostart:=false`` it waits unconfigured for transitions over the standard
    ``lifecycle_msgs`` services (``~/change_state``, ``~/get_state``, ...). The executor spins
    in its own thread from the start, so those services (and the parameter services) are
    served while a transition runs. At exit the node is taken to finalized (shutdown
    transition), the executor thread is joined, then the node is destroyed and rclpy shut down.

    ``main(node, stop)``, if given, runs in the main thread after the start (e.g. the
    simulated vehicle's flight); its return value is the exit status. Without it the process
    waits for a signal."""
    import rclpy
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
    stop = StopFlag().install()
    init_rclpy(args)
    node = None
    ex = spinner = None
    status = 0
    try:
        try:
            node = make_node()
        except Exception as exc:  # noqa: BLE001 - e.g. a refused parameter value
            print(f"error: cannot create the node: {exc}", file=sys.stderr, flush=True)
            return 1
        ex = MultiThreadedExecutor() if multi_threaded else SingleThreadedExecutor()
        ex.add_node(node)
        spinner = Spinner(ex)
        if lifecycle and bool(node.get_parameter("autostart").value):
            autostart(node, stop)
        elif lifecycle:
            node.get_logger().info("autostart false: unconfigured, waiting for lifecycle transitions")
        if main is not None:
            status = int(main(node, stop) or 0)
        else:
            while not stop.wait(0.2):
                if not spinner.alive():  # context shut down from elsewhere
                    break
        if stop.name:
            node.get_logger().info(f"{stop.name}: shutting down")
    except KeyboardInterrupt:
        pass
    finally:
        if node is not None and lifecycle:
            finish_lifecycle(node)
        if spinner is not None:
            spinner.stop()
        if ex is not None:
            try:  # a multi-threaded executor's pool threads: joined here, not at interpreter exit
                ex.shutdown(timeout_sec=5.0)
            except Exception:  # noqa: BLE001
                pass
        if node is not None:
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001
                pass
        rclpy.try_shutdown()
    return status


DIAGNOSTICS = "/diagnostics"


def guarded(fn):
    """A node callback that logs its exception (with the traceback) instead of raising it and counts
    it in ``self.errors_caught``; a method ``<name>_failed(exc, *args)`` of the node, if any, is then
    called (e.g. to answer a failure in progress)."""
    @functools.wraps(fn)
    def wrapper(self, *a, **kw):
        try:
            return fn(self, *a, **kw)
        except Exception as exc:  # noqa: BLE001 - a callback must never kill the node
            self.errors_caught += 1
            try:
                self.get_logger().error(f"{fn.__name__} failed: {exc!r}\n{traceback.format_exc(limit=6)}")
            except Exception:  # noqa: BLE001
                pass
            on_error = getattr(self, f"{fn.__name__}_failed", None)
            if on_error is not None:
                try:
                    on_error(exc, *a, **kw)
                except Exception:  # noqa: BLE001
                    pass
            return None
    return wrapper
