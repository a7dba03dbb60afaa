"""Benchmark: how much success a pre-trained policy loses zero-shot under candidate sim-to-real shifts.

Run: ``seqrank bench gap [--checkpoint RUN/checkpoint.pt] [--episodes 30] [--seed 1000000]``.

The learning issue asks for a ``real`` profile on which the true-reward DQN pre-trained on
``nominal`` loses at least 30 points of success zero-shot. This script is the sweep behind the
finding in docs/benchmarks.md (Table 4, "Profiles"): it evaluates one checkpoint greedily, from
the same fixed start states, on ``nominal``, ``shifted``, ``real`` and a list of harsher shifts
built from them (longer pushes, larger calibration offsets, a heavy grippy or a slippery block,
a slow command pipeline, noisy perception, and their combinations), and prints success, mean
length and true return per profile. The default checkpoint is the true-reward pre-training of
``seqrank bench train`` (``runs/bench_train/true_s0``; make it with ``seqrank train --steps 20000
--reward true --profile nominal --seed 0 --out runs/bench_train/true_s0``). Writes
``gap.json`` into ``--results``. Printed figures, no asserts.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from seqrank_cli.eval import evaluate_checkpoint  # noqa: E402
from sim.profiles import NOMINAL, REAL, SHIFTED, Profile  # noqa: E402

_R = dataclasses.replace
#: name -> (profile, what it changes).
CANDIDATES: dict[str, tuple[Profile, str]] = {
    "nominal": (NOMINAL, "the pre-training scene"),
    "shifted": (SHIFTED, "friction x0.7, mass x1.5, 5.5 cm block, 3 mm / 2 deg noise, 40 ms latency, 4 Hz servo"),
    "real": (REAL, "shifted + 7 cm pushes, 1.8 cm calibration offset, 0.25 kg grippier block"),
    "real_push10": (_R(REAL, name="real_push10", push_distance=0.10), "real with 10 cm pushes"),
    "real_offset3": (_R(REAL, name="real_offset3", obs_offset_xy=(0.03, 0.0)), "real with a 3 cm offset along x"),
    "real_offset3d": (_R(REAL, name="real_offset3d", obs_offset_xy=(0.021, -0.021)), "real with a 3 cm diagonal offset"),
    "heavy_grippy": (_R(NOMINAL, name="heavy_grippy", block_mass=0.6, table_friction=0.9, pusher_friction=0.9),
                     "nominal with a 0.6 kg block at friction 0.9"),
    "slippery": (_R(NOMINAL, name="slippery", table_friction=0.12, pusher_friction=0.1),
                 "nominal with friction 0.12 (table) and 0.1 (pusher)"),
    "slow_servo": (_R(REAL, name="slow_servo", actuation_latency=0.15, servo_frequency=2.0),
                   "real with 150 ms latency and a 2 Hz servo"),
    "noisy": (_R(REAL, name="noisy", obs_noise_xy=0.01, obs_noise_yaw=math.radians(6.0)),
              "real with 1 cm / 6 deg perception noise"),
    "push10_offset3": (_R(REAL, name="push10_offset3", push_distance=0.10, obs_offset_xy=(0.03, 0.0)),
                       "real with 10 cm pushes and a 3 cm offset"),
    "servo_noise": (_R(REAL, name="servo_noise", actuation_latency=0.15, servo_frequency=2.0, obs_noise_xy=0.01,
                       obs_noise_yaw=math.radians(6.0)), "slow_servo and noisy together"),
    "everything": (_R(REAL, name="everything", push_distance=0.10, obs_offset_xy=(0.03, 0.0), block_mass=0.6,
                      table_friction=0.9, pusher_friction=0.9, actuation_latency=0.15, servo_frequency=2.0,
                      obs_noise_xy=0.01, obs_noise_yaw=math.radians(6.0)), "every shift above at once"),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, default=ROOT / "runs" / "bench_train" / "true_s0" / "checkpoint.pt")
    parser.add_argument("--profiles", nargs="+", default=list(CANDIDATES), choices=list(CANDIDATES))
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--seed", type=int, default=1_000_000, help="reset seed of the first episode")
    parser.add_argument("--results", type=Path, default=ROOT / "tests" / "benchmarks" / "results")
    args = parser.parse_args(argv)
    if not args.checkpoint.exists():
        sys.exit(f"{args.checkpoint} does not exist; make it with `seqrank train --steps 20000 --reward true "
                 f"--profile nominal --seed 0 --out {args.checkpoint.parent}`")
    rows = []
    print(f"{args.checkpoint}, {args.episodes} greedy episodes from reset seed {args.seed}")
    print(f"{'profile':<15} {'success':>8} {'length':>7} {'return':>7}  change")
    for name in args.profiles:
        profile, change = CANDIDATES[name]
        t0 = time.perf_counter()
        r = evaluate_checkpoint(args.checkpoint, profile, args.episodes, args.seed)
        rows.append({"profile": name, "change": change, "wall_s": time.perf_counter() - t0,
                     **{k: float(v) for k, v in r.items()}, "fields": dataclasses.asdict(profile)})
        print(f"{name:<15} {r['success_rate']:>8.2f} {r['mean_length']:>7.1f} {r['mean_true_return']:>7.2f}  {change}",
              flush=True)
    args.results.mkdir(parents=True, exist_ok=True)
    out = args.results / "gap.json"
    out.write_text(json.dumps({"checkpoint": str(args.checkpoint), "episodes": args.episodes, "seed": args.seed,
                               "rows": rows}, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
