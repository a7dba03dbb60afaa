"""Every topic, service and action name of the node suite, in one place (../shared/DESIGN.md).

Nodes, the console, the recorder and the tests take names from here; no node spells another
node's topic. Names are absolute. With ``seqrank up --arms K`` (K > 1) arm k's interfaces
(``ARM_INTERFACES``: the driver's topics and services, the scene's, ``/motion/push`` and the
arm's ``/clock``) live under the namespace ``/arm<k>``, as K UR drivers launched under namespaces
would be: the sim and motion nodes of arm k run in that namespace and put their names there with
:func:`in_arm`; the one policy node takes every arm's names the same way (its ``arms``
parameter). With one arm the namespace is ``/`` and every name stays as written here.
"""

from __future__ import annotations

# -- the UR driver's interfaces (the sim node offers the same) -----------------------------------
JOINT_STATES = "/joint_states"
JTC_TOPIC = "/scaled_joint_trajectory_controller/joint_trajectory"
SPEED_SCALING = "/speed_scaling_state_broadcaster/speed_scaling"
TCP_POSE = "/tcp_pose_broadcaster/pose"
PROGRAM_RUNNING = "/io_and_status_controller/robot_program_running"
DASHBOARD_PLAY = "/dashboard_client/play"
DASHBOARD_PAUSE = "/dashboard_client/pause"
DASHBOARD_STOP = "/dashboard_client/stop"
CLOCK = "/clock"

# -- scene ----------------------------------------------------------------------------------------
BLOCK_POSE = "/block_pose"
TARGET_POSE = "/target_pose"
BLOCK_POSE_TRUE = "/sim/block_pose_true"
RESET_EPISODE = "/sim/reset_episode"

# -- motion, policy, preferences ------------------------------------------------------------------
PUSH_ACTION = "/motion/push"
TRANSITION = "/policy/transition"
EPISODE = "/policy/episode"
START_EPISODE = "/policy/start_episode"
REWARD_MODEL = "/reward_model"
GET_QUERY = "/preference/get_query"
SUBMIT = "/preference/submit"
STATUS = "/preference/status"
PENDING_QUERY = "/preference/pending_query"
ANSWERS = "/preference/answers"
DIAGNOSTICS = "/diagnostics"

#: The interfaces one arm has to itself: under ``--arms K`` they live under ``/arm<k>``.
ARM_INTERFACES = (JOINT_STATES, JTC_TOPIC, SPEED_SCALING, TCP_POSE, PROGRAM_RUNNING, DASHBOARD_PLAY,
                  DASHBOARD_PAUSE, DASHBOARD_STOP, CLOCK, BLOCK_POSE, TARGET_POSE, BLOCK_POSE_TRUE,
                  RESET_EPISODE, PUSH_ACTION)


def arm_namespace(index: int, arms: int) -> str:
    """The namespace of arm ``index`` of ``arms``: ``/`` for a single arm, else ``/arm<index>``."""
    if arms < 1 or not 0 <= index < arms:
        raise ValueError(f"arm {index} of {arms}: need arms >= 1 and 0 <= index < arms")
    return "/" if arms == 1 else f"/arm{index}"


def in_arm(name: str, namespace: str) -> str:
    """``name`` (one of ``ARM_INTERFACES``) as arm ``namespace`` has it: ``/arm0`` and
    ``/joint_states`` give ``/arm0/joint_states``; namespace ``/`` leaves it as it is."""
    if name not in ARM_INTERFACES:
        raise ValueError(f"{name} is not an arm's own interface (names.ARM_INTERFACES)")
    namespace = "/" + namespace.strip("/")
    return name if namespace == "/" else namespace + name
