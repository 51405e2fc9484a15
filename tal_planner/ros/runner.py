"""Running nodes: a lifecycle node standalone (init, configure, activate, spin until Ctrl-C,
clean up), and polling for something the executor threads deliver."""
from __future__ import annotations

import functools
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


def spin_lifecycle_node(make_node, multi_threaded: bool = False, args=None) -> None:
    """`make_node()` builds the node after rclpy.init; it is configured, activated and spun."""
    import rclpy
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
    rclpy.init(args=args)
    node = make_node()
    ex = MultiThreadedExecutor() if multi_threaded else SingleThreadedExecutor()
    ex.add_node(node)
    node.trigger_configure()
    node.trigger_activate()
    try:
        ex.spin()
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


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
