"""A node that records the TAL planner's output topics with their wall-clock reception time
(time.perf_counter) and publishes vehicle states: the observer the in-process integration
tests and the latency benchmark attach to a running `demo.System`."""
from __future__ import annotations

import threading
import time


class TopicProbe:
    """Subscribes to /abort/candidates, /abort/plan, /abort/provisional_plan, /abort/decision, /abort/readiness and
    /vehicle/engine_failure; `pub_state` publishes on /vehicle/state."""

    def __init__(self, system, ctx, name: str = "probe"):
        import rclpy
        import tal_msgs_py as T
        from tal_msgs.msg import AbortDecision, AbortPlan, EngineFailure, SiteReachability, VehicleState
        self.node = system.add_node(rclpy.create_node(name, context=ctx))
        self._msgs: dict = {}
        self._lock = threading.Lock()
        from tal_planner.ros import convert as C
        for topic, cls in ((T.ABORT_CANDIDATES, AbortPlan), (T.ABORT_PLAN, AbortPlan), (C.PROVISIONAL_PLAN, AbortPlan),
                           (T.ABORT_DECISION, AbortDecision), (T.ABORT_READINESS, SiteReachability),
                           (T.ENGINE_FAILURE, EngineFailure)):
            self.node.create_subscription(cls, topic, lambda m, t=topic: self._add(t, m), T.qos_for_topic(topic))
        self.pub_state = self.node.create_publisher(VehicleState, T.VEHICLE_STATE, T.qos_for_topic(T.VEHICLE_STATE))

    def _add(self, topic, m):
        with self._lock:
            self._msgs.setdefault(topic, []).append((time.perf_counter(), m))

    def timed(self, topic, pred=lambda m: True) -> list:
        """[(wall reception time, message)] received on `topic` so far, filtered by pred."""
        with self._lock:
            return [(w, m) for w, m in self._msgs.get(topic, []) if pred(m)]

    def get(self, topic, pred=lambda m: True) -> list:
        """The messages received on `topic` so far, filtered by pred."""
        return [m for _, m in self.timed(topic, pred)]
