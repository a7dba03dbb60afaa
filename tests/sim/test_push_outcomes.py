"""Speed work must not change what a push does: a fixed set of pushes against a recorded fixture.

``data/push_outcomes.json`` holds the outcomes of the pushes of
:func:`tests.sim.record_push_outcomes.push_set` (59 pushes: 44 ``nominal``, 15 ``shifted``,
chained up to 3 per episode, the block at random yaws), recorded with the physics and planner
as they were before the speed work (4 ms steps, no sleeping, a fixed 0.2 s settle, the
planner's original IK and knots). Re-running them now must give the same outcomes within the
scene's own discretisation noise.

How the tolerances were set: pushes hitting a rotated block on a corner are sensitive, so even
an equally valid change of the physics moves some of them by millimetres. Changing the time step
by -2.5 %, -1.25 %, +1.25 % and +2.5 % (3.9 to 4.1 ms) gave at worst: 96.6 % of the pushes
matched, displacement difference median 0.83 mm, 90th percentile 3.24 mm, largest 6.98 mm;
mean and std of the displacement length within 0.04 mm; rotation difference median 1.4 deg,
largest 7.8 deg; every success verdict the same. The tolerances are about 1.3 to 1.5 times that
floor (the distribution-level ones looser, at 0.5 mm); a 5 ms step (largest 27 mm) or an 8 ms
step (std of the length off by 1.1 mm, 90th percentile 5.9 mm) fails them:

- the same pushes are made: at least 93 % of the recorded (episode, push) pairs recur with the
  same heading bin (a push that lands differently can change the next greedy choice);
- block displacement per push (after - before, the vector): median difference <= 1.25 mm,
  90th percentile <= 4 mm, largest <= 10 mm (pushes are 5 cm);
- mean displacement length and its spread (std) each within 0.5 mm of the fixture's;
- block rotation per push: median difference <= 2 degrees, largest <= 12 degrees;
- success: the same verdict on at least 95 % of the pushes, and the success count within 2.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from tests.sim.record_push_outcomes import DEFAULT_OUT, EPISODES, push_set

FIXTURE: Path = DEFAULT_OUT

MATCHED_FRACTION = 0.93
DISP_MEDIAN, DISP_P90, DISP_MAX = 0.00125, 0.004, 0.010
DISP_MEAN, DISP_STD = 0.0005, 0.0005
ROT_MEDIAN, ROT_MAX = math.radians(2.0), math.radians(12.0)
SUCCESS_AGREEMENT, SUCCESS_COUNT = 0.95, 2


def _key(record: dict) -> tuple[str, int, int]:
    return record["profile"], record["seed"], record["push"]


def _rotation(record: dict) -> float:
    return math.remainder(record["yaw_after"] - record["yaw_before"], 2 * math.pi)


def _displacement(record: dict) -> np.ndarray:
    return np.subtract(record["block_after"], record["block_before"])


def compare(reference: list[dict], current: list[dict]) -> dict[str, float]:
    """Differences between two push sets (see the module docstring for what is compared)."""
    now = {_key(r): r for r in current}
    pairs = [(r, now[_key(r)]) for r in reference
             if _key(r) in now and now[_key(r)]["action"] == r["action"]]
    disp_ref = np.array([_displacement(a) for a, _ in pairs])
    disp_now = np.array([_displacement(b) for _, b in pairs])
    diff = np.linalg.norm(disp_now - disp_ref, axis=1)
    rot = np.array([abs(math.remainder(_rotation(b) - _rotation(a), 2 * math.pi)) for a, b in pairs])
    len_ref, len_now = np.linalg.norm(disp_ref, axis=1), np.linalg.norm(disp_now, axis=1)
    return {
        "matched_fraction": len(pairs) / len(reference),
        "disp_median": float(np.median(diff)),
        "disp_p90": float(np.percentile(diff, 90)),
        "disp_max": float(np.max(diff)),
        "disp_mean_delta": float(abs(len_now.mean() - len_ref.mean())),
        "disp_std_delta": float(abs(len_now.std() - len_ref.std())),
        "rot_median": float(np.median(rot)),
        "rot_max": float(np.max(rot)),
        "success_agreement": float(np.mean([a["success"] == b["success"] for a, b in pairs])),
        "success_count_delta": float(abs(sum(r["success"] for r in current)
                                         - sum(r["success"] for r in reference))),
    }


def test_push_outcomes_match_the_recorded_ones() -> None:
    reference = json.loads(FIXTURE.read_text())["pushes"]
    current = [r for profile, n in EPISODES for r in push_set(profile, n)]
    assert all(r["executed"] for r in current)
    d = compare(reference, current)
    report = ", ".join(f"{k}={v:.4g}" for k, v in d.items())
    assert d["matched_fraction"] >= MATCHED_FRACTION, report
    assert d["disp_median"] <= DISP_MEDIAN, report
    assert d["disp_p90"] <= DISP_P90, report
    assert d["disp_max"] <= DISP_MAX, report
    assert d["disp_mean_delta"] <= DISP_MEAN, report
    assert d["disp_std_delta"] <= DISP_STD, report
    assert d["rot_median"] <= ROT_MEDIAN, report
    assert d["rot_max"] <= ROT_MAX, report
    assert d["success_agreement"] >= SUCCESS_AGREEMENT, report
    assert d["success_count_delta"] <= SUCCESS_COUNT, report


def test_the_comparison_catches_a_changed_push() -> None:
    """The tolerances bite: the fixture against itself with one push 1 cm shorter fails."""
    reference = json.loads(FIXTURE.read_text())["pushes"]
    assert compare(reference, reference)["disp_max"] == 0.0
    changed = [dict(r) for r in reference]
    changed[0]["block_after"] = list(np.add(changed[0]["block_after"], [0.01, 0.0]))
    assert compare(reference, changed)["disp_max"] > DISP_MAX
