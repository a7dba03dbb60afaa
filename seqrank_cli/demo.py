"""`seqrank demo`: the quick start's main job, sim-to-real fine-tuning from preferences.

1. **Zero-shot.** The policy shipped in ``checkpoints/demo_nominal.pt`` (pre-trained in simulation,
   on the ``nominal`` profile, from 2,000 pushes and the scripted teacher's answers; the command
   is in docs/training.md) is evaluated greedily on ``real``, the stand-in for the authors' arm,
   from fixed start states (``seqrank eval``).
2. **Fine-tuning through the node suite.** ``seqrank up --profile real`` with every node (sim arm,
   motion, DQN policy starting from that checkpoint, preference service with the default
   method, scripted teacher, recorder, operator console) for ``--duration`` wall seconds, on a
   fine-tuning schedule: exploration from epsilon 0.3, a fresh reward model (as the paper does),
   a session of queries every 100 pushes from the 50th, and no DQN update until a reward model
   has 40 answers behind it.
3. **Evaluation again**, on the same start states, of the checkpoint the policy node wrote.

It prints both success rates, writes a learning-curve PNG and ``demo.json`` into
``runs/demo-<time>/`` and the bag into ``bags/demo-<time>/``, and prints the console's URL. With
``--teacher none`` no scripted teacher runs: a person answers in the console.
"""

from __future__ import annotations

import argparse
import json
import secrets
import subprocess
import sys
import threading
import time
from datetime import datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The shipped policy pre-trained on `nominal` (docs/training.md has the command that made it).
DEMO_CHECKPOINT = ROOT / "checkpoints" / "demo_nominal.pt"

HELP = "sim-to-real in a few minutes: a sim-trained policy, fine-tuned on `real` from preferences"
DESCRIPTION = (
    "The first quick-start command. Evaluates the shipped policy (pre-trained on the nominal "
    "sim) zero-shot on the `real` profile, fine-tunes it there through the whole node suite with "
    "the scripted teacher (or you, in the console, with --teacher none) and the default comparison "
    "method, then evaluates it again on the same start states and prints both success rates, a "
    "learning-curve PNG, the bag and the console URL."
)

#: Whether the demo warm-starts the reward model (measured: docs/training.md, "The demo").
WARM_START_DEFAULT = True

#: The fine-tuning schedule of the demo (node parameters; `seqrank up --set` takes the same).
FINETUNE_SETS = (
    "policy.dqn.start_epsilon=0.3",   # from 1.0 the pre-trained policy would be thrown away
    "policy.dqn.learning_starts=100",
    "policy.min_reward_answers=0",
    "policy.total_steps=1000",        # the epsilon schedule, laid out over a few minutes of pushes
    "preference.feedback_start=50",
    "preference.session_interval=100",
    "preference.answers_per_update=20",
)
#: Niceness of the zero-shot evaluation that runs beside the node suite's start (`nice -n`).
ZERO_SHOT_NICE = 10
#: --warm-start: the first reward model is the pre-training's (the checkpoint's), continued by
#: each session; the paper (and --no-warm-start) re-initialises it.
WARM_START_SETS = ("preference.reward_model_in={checkpoint}",)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=180.0,
                        help="wall seconds of fine-tuning through the node suite (default 180)")
    parser.add_argument("--method", choices=("root", "sequential", "pairwise", "insertion"), default="root",
                        help="comparison method (default root, the node suite's default)")
    parser.add_argument("--teacher", default="oracle",
                        help="scripted teacher preset (default oracle), or `none`: you answer in the console")
    parser.add_argument("--profile", choices=("nominal", "shifted", "real"), default="real",
                        help="where to fine-tune (default real)")
    parser.add_argument("--checkpoint", default=str(DEMO_CHECKPOINT),
                        help="policy to start from (default: the shipped checkpoints/demo_nominal.pt)")
    parser.add_argument("--episodes", type=int, default=30,
                        help="greedy evaluation episodes before and after (default 30)")
    parser.add_argument("--seed", type=int, default=1_000_000,
                        help="first start state of the evaluations (the same before and after)")
    parser.add_argument("--port", type=int, default=8765, help="console port (default 8765)")
    parser.add_argument("--warm-start", action=argparse.BooleanOptionalAction, default=WARM_START_DEFAULT,
                        help="start the reward model from the pre-training's (default: %(default)s; "
                             "the paper re-initialises it)")


def write_curve(path: Path, episodes: list[dict], zero_shot: float, fine_tuned: float | None,
                profile: str, window: int = 10) -> None:
    """Training episodes' success (a moving average over ``window``) against pushes, with the
    greedy success before and after as dashed lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    train = [e for e in episodes if not e["evaluation"]]
    if train:
        steps = [e["total_steps"] for e in train]
        success = [float(e["success"]) for e in train]
        avg = [sum(success[max(0, i - window + 1): i + 1]) / len(success[max(0, i - window + 1): i + 1])
               for i in range(len(success))]
        ax.plot(steps, avg, label=f"fine-tuning episodes (epsilon-greedy), mean of {window}")
    ax.axhline(zero_shot, color="tab:red", linestyle="--", label=f"zero-shot on {profile} (greedy) {zero_shot:.2f}")
    if fine_tuned is not None:
        ax.axhline(fine_tuned, color="tab:green", linestyle="--",
                   label=f"fine-tuned on {profile} (greedy) {fine_tuned:.2f}")
    ax.set_xlabel(f"pushes on {profile}")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title("seqrank demo: sim-to-real fine-tuning from preferences")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    from seqrank_cli import up
    from seqrank_cli.eval import evaluate_checkpoint

    if args.episodes < 1 or args.duration <= 0:
        print("seqrank demo: --episodes must be >= 1 and --duration > 0", file=sys.stderr)
        return 2
    checkpoint = Path(args.checkpoint)
    if not checkpoint.is_file():
        print(f"seqrank demo: no policy checkpoint at {checkpoint}", file=sys.stderr)
        return 1
    t0 = time.monotonic()
    name = datetime.now().strftime("demo-%Y%m%d-%H%M%S")
    run_dir = ROOT / "runs" / name
    print(f"[demo] 1/3 zero-shot: {checkpoint.name} (pre-trained on nominal) on {args.profile}, "
          f"{args.episodes} greedy episodes, beside the node suite's start ...", flush=True)
    # In its own process, while the nodes start (mostly imports): the arm pushes within seconds.
    # At a lower priority: the suite's start is what the first push waits for, and the
    # evaluation's result is needed only when the fine-tuning ends.
    zero_proc = subprocess.Popen(
        ["nice", "-n", str(ZERO_SHOT_NICE), sys.executable, "-m", "seqrank_cli.main", "eval", str(checkpoint),
         "--profile", args.profile, "--episodes", str(args.episodes), "--seed", str(args.seed), "--json"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    zero_box: dict = {}

    def _zero_shot() -> None:
        out, err = zero_proc.communicate()
        try:
            zero_box["result"] = json.loads(out.strip().splitlines()[-1])
        except (ValueError, IndexError):
            zero_box["error"] = err.strip()[-2000:] or out.strip()[-2000:]
            return
        z = zero_box["result"]
        print(f"[demo]     zero-shot success {z['success_rate']:.2f}, mean length {z['mean_length']:.1f} "
              f"pushes ({time.monotonic() - t0:.0f} s)", flush=True)

    zero_thread = threading.Thread(target=_zero_shot, daemon=True)
    zero_thread.start()

    human = args.teacher == "none"
    nodes = ["sim", "motion", "policy", "preference", "recorder", "console"]
    if not human:
        nodes.insert(4, "teacher")
    token = secrets.token_urlsafe(24)
    url = f"http://127.0.0.1:{args.port}/?token={token}"
    sets = [*FINETUNE_SETS, f"policy.checkpoint_in={checkpoint.resolve()}",
            f"console.token={token}", f"console.port={args.port}"]
    warm = args.warm_start
    if warm:
        from seqrank_core.training import init_reward_model

        try:
            init_reward_model(checkpoint)
        except (ValueError, OSError) as exc:  # e.g. a true-reward run's checkpoint
            print(f"[demo]     no reward model to warm-start from ({exc}); fine-tuning starts from a fresh one",
                  flush=True)
            warm = False
    if warm:
        sets += [item.format(checkpoint=checkpoint.resolve()) for item in WARM_START_SETS]
    up_argv = ["--duration", str(args.duration), "--method", args.method, "--profile", args.profile,
               "--name", name, "--status-period", "10", "--nodes", ",".join(nodes)]
    if not human:
        up_argv += ["--teacher", args.teacher]
    for item in sets:
        up_argv += ["--set", item]
    parser = argparse.ArgumentParser()
    up.add_arguments(parser)
    print(f"[demo] 2/3 fine-tuning on {args.profile} through the node suite for {args.duration:.0f} s "
          f"({args.method}, {'you answer in the console' if human else args.teacher + ' teacher'})", flush=True)
    print(f"[demo]     console: {url}", flush=True)
    rc = up.run(parser.parse_args(up_argv))
    zero_thread.join()
    if "result" not in zero_box:
        print(f"seqrank demo: the zero-shot evaluation failed: {zero_box.get('error')}", file=sys.stderr)
        return 1
    zero = zero_box["result"]
    if rc:
        print(f"seqrank demo: the node suite failed (exit {rc}); logs in {run_dir / 'logs'}", file=sys.stderr)
        return rc
    episodes = _read_episodes(run_dir / "episodes.jsonl")
    tuned_ckpt = run_dir / "policy.ckpt"
    summary_up = json.loads((run_dir / "summary.json").read_text())
    after = None
    if tuned_ckpt.is_file():
        print(f"[demo] 3/3 fine-tuned policy on {args.profile}, the same {args.episodes} start states ...", flush=True)
        after = evaluate_checkpoint(tuned_ckpt, args.profile, args.episodes, args.seed)
    png = run_dir / "learning_curve.png"
    write_curve(png, episodes, zero["success_rate"], after["success_rate"] if after else None, args.profile)
    first_push = summary_up.get("first_push_s")
    result = {
        "run": name, "profile": args.profile, "method": args.method, "teacher": args.teacher,
        "checkpoint": str(checkpoint), "warm_start": warm, "episodes": args.episodes,
        "seed": args.seed,
        "zero_shot": zero, "fine_tuned": after,
        "fine_tuning_pushes": summary_up.get("steps"), "fine_tuning_episodes": summary_up.get("episodes"),
        "answers": summary_up.get("answers"), "pairs": summary_up.get("pairs"),
        "reward_model_version": summary_up.get("reward_model_version"),
        "first_push_s": first_push, "wall_s": round(time.monotonic() - t0, 1),
        "learning_curve": str(png), "bag": summary_up.get("bag"), "console": url,
    }
    (run_dir / "demo.json").write_text(json.dumps(result, indent=2))
    print("")
    print(f"[demo] zero-shot on {args.profile}:  success {zero['success_rate']:.2f} "
          f"(mean length {zero['mean_length']:.1f} pushes)")
    if after is not None:
        print(f"[demo] fine-tuned on {args.profile}: success {after['success_rate']:.2f} "
              f"(mean length {after['mean_length']:.1f} pushes) after {result['fine_tuning_pushes']} pushes "
              f"and {result['answers']} answers ({result['pairs']} labelled pairs)")
    else:
        print(f"[demo] the policy node wrote no checkpoint ({tuned_ckpt}); see {run_dir / 'logs'}")
    print(f"[demo] learning curve {png}")
    print(f"[demo] bag {result['bag']}  (seqrank bag info {result['bag']})")
    print(f"[demo] console {url} (served while the suite ran; `seqrank up --nodes console,...` serves it again)")
    print(f"[demo] first push {first_push if first_push is not None else '-'} s after the node suite started; "
          f"{result['wall_s']:.0f} s in all; {run_dir / 'demo.json'}")
    return 0


def _read_episodes(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
