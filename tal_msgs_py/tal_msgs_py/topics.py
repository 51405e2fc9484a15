"""Topic names of the TAL system, their ROS types and QoS profile names.

The ROS type strings are in the ``pkg/msg/Name`` form used by rosbag2 and
``rosidl_runtime_py.utilities.get_message``.
"""

VEHICLE_STATE = "/vehicle/state"
ENGINE_FAILURE = "/vehicle/engine_failure"
NAVSAT = "/vehicle/navsat"
ABORT_CANDIDATES = "/abort/candidates"
ABORT_PLAN = "/abort/plan"
ABORT_DECISION = "/abort/decision"
ABORT_READINESS = "/abort/readiness"
ABORT_CAPABILITY = "/abort/capability"
CLOCK = "/clock"

#: short key -> topic name
TOPICS = {
    "vehicle_state": VEHICLE_STATE,
    "engine_failure": ENGINE_FAILURE,
    "navsat": NAVSAT,
    "abort_candidates": ABORT_CANDIDATES,
    "abort_plan": ABORT_PLAN,
    "abort_decision": ABORT_DECISION,
    "abort_readiness": ABORT_READINESS,
    "abort_capability": ABORT_CAPABILITY,
    "clock": CLOCK,
}

#: topic name -> ROS message type
TOPIC_TYPES = {
    VEHICLE_STATE: "tal_msgs/msg/VehicleState",
    ENGINE_FAILURE: "tal_msgs/msg/EngineFailure",
    NAVSAT: "sensor_msgs/msg/NavSatFix",
    # every site's plan (one AbortPlan per candidate site and failure)
    ABORT_CANDIDATES: "tal_msgs/msg/AbortPlan",
    # the chosen site's plan
    ABORT_PLAN: "tal_msgs/msg/AbortPlan",
    ABORT_DECISION: "tal_msgs/msg/AbortDecision",
    ABORT_READINESS: "tal_msgs/msg/SiteReachability",
    # per site: reachable now and the TAL window in failure time (predicted, moved by readiness)
    ABORT_CAPABILITY: "tal_msgs/msg/AbortCapability",
    CLOCK: "rosgraph_msgs/msg/Clock",
}

#: topic name -> QoS profile name (a key of ``tal_msgs_py.QOS``)
TOPIC_QOS = {
    VEHICLE_STATE: "state",
    ENGINE_FAILURE: "events",
    NAVSAT: "state",
    ABORT_CANDIDATES: "plans",
    ABORT_PLAN: "plans",
    ABORT_DECISION: "decisions",
    ABORT_READINESS: "readiness",
    ABORT_CAPABILITY: "readiness",
    CLOCK: "clock",
}
