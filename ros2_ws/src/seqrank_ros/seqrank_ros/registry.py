"""The one registry of node entry points: ``setup.py``'s console scripts, the launcher behind
``seqrank up`` and the tests read it (pure data; importing it loads nothing).

Each entry: launcher name -> (module run as ``python -m``, console-script name). The recorder
and the player are nodes too (a player is started by ``seqrank bag play``, not by ``up``).
"""

from __future__ import annotations

NODES: dict[str, tuple[str, str]] = {
    "sim": ("seqrank_ros.nodes.sim_node", "sim_node"),
    "motion": ("seqrank_ros.nodes.motion_node", "motion_node"),
    "policy": ("seqrank_ros.nodes.policy_node", "policy_node"),
    "preference": ("seqrank_ros.nodes.preference_node", "preference_node"),
    "teacher": ("seqrank_ros.nodes.teacher_node", "teacher_node"),
    "recorder": ("seqrank_ros.bags.recorder", "recorder_node"),
    "console": ("seqrank_ros.console.console_node", "console_node"),
    "player": ("seqrank_ros.bags.player", "player_node"),
}
#: The config dataclasses each node declares its ROS parameters from, as ("module:Class",
#: parameter prefix), in the order the node declares them (seqrank_ros.params.declare_config):
#: `seqrank up --set NODE.PARAM=VALUE` refuses a name none of them has (ROS would ignore it).
PARAMETERS: dict[str, tuple[tuple[str, str], ...]] = {
    "sim": (("seqrank_ros.nodes.sim_node:SimNodeConfig", ""),),
    "motion": (("seqrank_ros.nodes.motion_node:MotionNodeConfig", ""),
               ("seqrank_core.motion:MotionConfig", "planner.")),
    "policy": (("seqrank_ros.nodes.policy_node:PolicyNodeConfig", ""),
               ("seqrank_core.learner:LearnerConfig", ""),
               ("seqrank_core.task:TaskConfig", "task."),
               ("seqrank_core.dqn:DQNConfig", "dqn.")),
    "preference": (("seqrank_ros.nodes.preference_node:PreferenceNodeConfig", ""),
                   ("seqrank_core.segments:SegmentConfig", "segment."),
                   ("seqrank_core.reward_model:RewardModelConfig", "reward."),
                   ("seqrank_core.preferences:CollectorConfig", "")),
    "teacher": (("seqrank_ros.nodes.teacher_node:TeacherNodeConfig", ""),),
    "recorder": (("seqrank_ros.bags.recorder:RecorderConfig", ""),),
    "console": (("seqrank_ros.console.console_model:ConsoleConfig", ""),),
    "player": (("seqrank_ros.bags.player:PlayerConfig", ""),),
}
#: Parameters every node takes besides its configs' (rclpy's own).
COMMON_PARAMETERS = ("use_sim_time",)
#: Seconds the launcher waits for a node to stop after SIGINT before it kills it, where that is
#: longer than its grace: the recorder first writes what DDS acknowledged for it (bags.recorder.DRAIN_S).
STOP_GRACE_S: dict[str, float] = {"recorder": 35.0}
#: Nodes ``seqrank up`` may start (the player replays a bag instead of a live suite).
UP_NODES = tuple(n for n in NODES if n != "player")
#: Nodes started when ``--nodes`` is not given (the console serves a web page: opt in).
DEFAULT_NODES = ("sim", "motion", "policy", "preference", "teacher", "recorder")


def console_scripts() -> list[str]:
    """``setup.py`` entry points: ``<script> = <module>:main`` for every node."""
    return [f"{script} = {module}:main" for module, script in NODES.values()]


def parameter_types(node: str) -> dict[str, type]:
    """Every ROS parameter ``node`` declares (its configs' fields with their prefixes, and
    rclpy's ``use_sim_time``) and its Python type (bool, int, float, str or tuple); imports the
    config classes. KeyError for an unknown node."""
    import importlib

    from seqrank_core.config import config_fields

    types: dict[str, type] = {name: bool for name in COMMON_PARAMETERS}
    for ref, prefix in PARAMETERS[node]:
        module, cls = ref.split(":")
        types.update({prefix + f.name: f.type for f in config_fields(getattr(importlib.import_module(module), cls))})
    return types
