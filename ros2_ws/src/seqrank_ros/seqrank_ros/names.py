"""Every topic, service and action name of the node suite, in one place (../shared/DESIGN.md).

Nodes, the console, the recorder and the tests take names from here; no node spells another
node's topic. Names are absolute: with ``seqrank up --arms K`` the launcher remaps an arm's
driver interfaces under ``/arm<k>`` (``ros2 run`` remapping rules), never the strings here.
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
