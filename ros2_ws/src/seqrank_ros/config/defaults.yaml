# Default parameters of the seqrank-ur5 nodes. `seqrank up` writes the run's full file to
# runs/<name>/params.yaml; `--params FILE` overrides any of these. Every node takes use_sim_time.
/**:
  ros__parameters:
    use_sim_time: false

preference:
  ros__parameters:
    # The paper's feedback schedule, as in `seqrank train` (a test holds them equal): the first
    # session after 1,000 policy steps, then sessions of N = 20 answers, one every 250 steps,
    # 800 answers in all (then the reward model stays fixed).
    answers_per_update: 20
    feedback_start: 1000
    session_interval: 250
    feedback_budget: 800
    # The transition reward model, as `seqrank train` (docs/benchmarks.md has the measurement);
    # `reward.inputs: state_action` is the paper's state-action model.
    reward.inputs: potential
    # Off by default, so the methods are the paper's (docs/seqrank.md): confirm_fraction holds that
    # share of the answers and asks the same pair again, sides swapped, before it enters the
    # ranking (a contradicting confirmation is a counted conflict and drops the pair);
    # carry_ranking keeps the ranking across sessions, and insertion_max_list bounds insertion's
    # carried list, evicting the oldest segment.
    confirm_fraction: 0.0
    carry_ranking: false
    insertion_max_list: 0

recorder:
  ros__parameters:
    # A recorder that the launcher respawns after a crash records on in the run's bag, in a new
    # file beside the one the killed recorder left (`seqrank bag record` still refuses a
    # directory that holds files).
    resume: true
