"""Record the outcomes of a fixed set of pushes into ``tests/sim/data/push_outcomes.json``.

The fixture pins what a push *does* (where the block ends up, whether it reaches the target) so
that speed work on the physics (time step, solver, contacts, settling) and on the planner can be
checked against it by ``tests/sim/test_push_outcomes.py``. It was recorded with the code before
that work (commit noted in the file) and is not meant to be regenerated after it: regenerating
it on changed physics would make the test compare the change with itself.

The set: for each profile, episodes from fixed seeds; each reset spawns the block at a random
place and yaw (the env's own spawn) and puts the target 6 to 14 cm away in a random direction;
then up to ``PUSHES_PER_EPISODE`` greedy pushes (heading bin nearest the true block-to-target
direction, every third push a fixed pseudo-random bin instead), each one recorded.

    python tests/sim/record_push_outcomes.py [--out PATH]
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from sim import make_env  # noqa: E402

DEFAULT_OUT = Path(__file__).resolve().parent / "data" / "push_outcomes.json"
#: (profile, episodes); seeds are 1000 + episode index.
EPISODES: tuple[tuple[str, int], ...] = (("nominal", 28), ("shifted", 10))  # "shifted": recorded as "real" before it was renamed
PUSHES_PER_EPISODE = 3


def push_set(profile: str, episodes: int) -> list[dict[str, Any]]:
    """Run the fixed pushes of ``profile``; one record per push."""
    env = make_env(profile, seed=0)
    records: list[dict[str, Any]] = []
    for episode in range(episodes):
        seed = 1000 + episode
        rng = np.random.default_rng(seed)
        env.reset(seed=seed)
        block = env.arm.block_xy
        angle, radius = rng.uniform(-math.pi, math.pi), rng.uniform(0.06, 0.14)
        target = block + radius * np.array([math.cos(angle), math.sin(angle)])
        env.reset(seed=seed, options={"block_xy": block, "target_xy": target})
        for k in range(PUSHES_PER_EPISODE):
            before, yaw_before = env.arm.block_xy, env.arm.block_yaw
            if k % 3 == 2:
                action = int(rng.integers(8))
            else:
                d = env.arm.target_xy - before
                action = int(round(math.atan2(d[1], d[0]) / (math.pi / 4))) % 8
            _, _, terminated, truncated, info = env.step(action)
            after = env.arm.block_xy
            records.append({
                "profile": profile, "seed": seed, "push": k, "action": action,
                "block_before": [round(float(v), 6) for v in before],
                "yaw_before": round(float(yaw_before), 6),
                "block_after": [round(float(v), 6) for v in after],
                "yaw_after": round(float(env.arm.block_yaw), 6),
                "target": [round(float(v), 6) for v in env.arm.target_xy],
                "success": bool(info["success"]),
                "executed": bool(info["executed"]),
                "physics_steps": int(info["physics_steps"]),
            })
            if terminated or truncated:
                break
    return records


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                                text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    records = [r for profile, n in EPISODES for r in push_set(profile, n)]
    import mujoco

    payload = {
        "about": "outcomes of fixed pushes, recorded by tests/sim/record_push_outcomes.py",
        "recorded_at_commit": commit,
        "mujoco": mujoco.__version__,
        "pushes": records,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(payload, indent=1) + "\n")
    n_ok = sum(r["success"] for r in records)
    print(f"wrote {len(records)} pushes ({n_ok} successes) to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
