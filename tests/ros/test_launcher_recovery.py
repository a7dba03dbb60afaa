"""`seqrank up` keeps the loop going through a node crash, and gives up loudly on a crash loop.

sim, motion and policy run under the real launcher; the test SIGKILLs the policy node: the
launcher respawns it, the new process resumes its step count from the checkpoint in the data
folder, relabels its replay with the latched /reward_model and the transitions keep coming. Then
the policy is killed again and again (no crash hook exists in the nodes, so the test is the crash):
past --max-restarts the launcher stops everything and exits 1 with a message naming the node.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import yaml

from tests.ros.suite import Probe

ROOT = Path(__file__).resolve().parents[2]
INTERVAL = 4  # checkpoint every 4 policy steps
MAX_RESTARTS = 2


def _children_of(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True)
    return [int(p) for p in out.stdout.split()]


def _node_pid(up_pid: int, module: str) -> int | None:
    for pid in _children_of(up_pid):
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if module.encode() in cmdline:
            return pid
    return None


def _alive(pid: int) -> bool:
    stat = Path(f"/proc/{pid}/stat")
    try:
        return stat.read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def _steps_in(path: Path) -> int:
    from seqrank_core.checkpoint import read_policy_progress

    return read_policy_progress(path).total_steps


def test_up_respawns_a_killed_policy_that_resumes_then_gives_up_on_a_crash_loop(ros_env, tmp_path) -> None:
    from seqrank_core.checkpoint import policy_checkpoint_path
    from seqrank_core.reward_model import RewardModel as CoreRewardModel
    from seqrank_interfaces.msg import RewardModel, Transition
    from seqrank_ros.node_utils import LATCHED
    from seqrank_ros.validation import REWARD_MODEL_FORMAT

    data, run = tmp_path / "data", tmp_path / "run"
    ckpt = policy_checkpoint_path(data)
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({"policy": {"ros__parameters": {
        "checkpoint_interval_steps": INTERVAL, "task.max_steps": 3,
        "dqn.learning_starts": 4, "dqn.batch_size": 4}}}))
    out_path = tmp_path / "up.out"
    out = open(out_path, "w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "seqrank_cli.main", "up", "--nodes", "sim,motion,policy", "--params", str(params),
         "--max-restarts", str(MAX_RESTARTS), "--run-dir", str(run), "--data-dir", str(data),
         "--status-period", "100"],
        cwd=ROOT, env={**ros_env, "PYTHONUNBUFFERED": "1"}, stdout=out, stderr=subprocess.STDOUT, text=True)
    probe = Probe("launcher_recovery_probe")
    lock = threading.Lock()
    seen: list[Transition] = []

    def on_transition(msg: Transition) -> None:
        with lock:
            seen.append(msg)

    def wait(predicate, timeout: float, what: str) -> None:
        try:
            probe.wait_for(predicate, timeout, what)
        except AssertionError as exc:
            node_logs = "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-3000:]}"
                                  for p in sorted((run / "logs").glob("*.log")))
            raise AssertionError(f"{exc}\n--- seqrank up\n{out_path.read_text()}\n{node_logs}") from None

    probe.node.create_subscription(Transition, "/policy/transition", on_transition, 100)
    # As the preference node would: the latest reward model, latched.
    model_pub = probe.node.create_publisher(RewardModel, "/reward_model", LATCHED)
    model_pub.publish(RewardModel(version=1, format=REWARD_MODEL_FORMAT, obs_dim=10, n_actions=8,
                                  ensemble_size=1, weights=CoreRewardModel(10, 8, seed=0).to_bytes()))
    nodes: dict[str, int | None] = {}
    try:
        # Both a checkpoint and transitions seen by this probe: under load DDS can match the probe's
        # subscription after the first checkpoint is already written.
        wait(lambda: ckpt.is_file() and _steps_in(ckpt) >= INTERVAL, 120, "a policy checkpoint")
        wait(lambda: bool(seen), 60, "the probe to receive a transition")
        nodes = {m: _node_pid(proc.pid, f"seqrank_ros.nodes.{m}_node") for m in ("sim", "motion", "policy")}
        assert all(nodes.values()), nodes
        log = run / "logs" / "policy.log"
        first_run = len(log.read_text())
        os.kill(nodes["policy"], signal.SIGKILL)
        wait(lambda: not _alive(nodes["policy"]), 10, "the policy process to die")
        saved = _steps_in(ckpt)
        with lock:
            before = len(seen)
            last_episode = max(t.episode for t in seen)

        # The launcher respawns it; the new process resumes and the loop carries on. The latched
        # model reaches the new process some time after it starts acting, so wait for its effect.
        def carried_on() -> bool:
            with lock:
                after = seen[before:]
            return (len(after) >= 3 and "reward model v1: relabelled" in log.read_text()[first_run:]
                    and any(t.learned_reward != 0.0 for t in after))

        wait(carried_on, 120, "transitions with a learned reward after the respawn")
        text = log.read_text()[first_run:]
        resumed = re.search(r"resumed from (\S+): step (\d+), episode \d+, replay (\d+) transitions", text)
        assert resumed and resumed.group(1) == str(ckpt), text
        assert int(resumed.group(2)) == saved > 0 and int(resumed.group(3)) == saved
        relabelled = [int(n) for n in re.findall(r"reward model v1: relabelled (\d+) transitions", text)]
        assert relabelled and relabelled[0] >= saved, text
        with lock:
            after = seen[before:]
        assert min(t.episode for t in after) > last_episode  # no episode number reused
        assert any(t.learned_reward != 0.0 for t in after)
        assert _alive(nodes["sim"]) and _alive(nodes["motion"])  # the others were left alone

        # A crash loop: kill each respawned policy at once until the launcher gives up.
        killed = {nodes["policy"]}
        deadline = time.monotonic() + 60
        while proc.poll() is None and time.monotonic() < deadline:
            pid = _node_pid(proc.pid, "seqrank_ros.nodes.policy_node")
            if pid is not None and pid not in killed:
                os.kill(pid, signal.SIGKILL)
                killed.add(pid)
            time.sleep(0.05)
        rc = proc.wait(timeout=30)
    finally:
        probe.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        out.close()
    text = out_path.read_text()
    assert rc == 1, text
    assert "[up] policy exited with code -9" in text and "[up] restarting policy (start 2)" in text, text
    assert len(killed) == MAX_RESTARTS + 1, (killed, text)
    assert f"giving up: node policy died {MAX_RESTARTS + 1} times" in text, text
    assert str(run / "logs" / "policy.log") in text  # where to look
    time.sleep(0.5)
    assert not [name for name, pid in nodes.items() if pid and _alive(pid)], "nodes outlived the launcher"
