"""Reward model: per-step reward from a transition, trained on segment pairs.

Architecture (SeqRank, Sec. 4): a trajectory encoder, a two-layer MLP over
``[obs, one_hot(action)]`` to 256 features, then a linear head to a per-step reward; a
segment's return is the sum of its per-step rewards. Loss: the Bradley-Terry cross-entropy
``-t log sigmoid(R_l - R_r) - (1-t) log sigmoid(R_r - R_l)`` with soft target ``t`` (1 = left
preferred, 0.5 = EQUAL). Steps a segment's ``mask`` marks as the absorbing terminal state
(padding past a terminated episode's end, see ``segments.py``) have reward exactly 0: this pins
the offset Bradley-Terry leaves free to the value of having ended the episode, which is what a
DQN that bootstraps 0 after termination assumes. Observations are standardised with a mean and
std fitted on the real steps of the training segments (``normalize_inputs``; the push task's
positions are ~0.1 m), at each :meth:`RewardModel.train` or once, at the first
(``normalization``), and saved with the weights. An optional ensemble of ``k`` members
(independent initialisation and batch order) is averaged at prediction time; its spread is
what disagreement sampling (``CollectorConfig.challenger_selection``) and pessimistic
relabelling (``step_rewards(pessimism=...)``) use. With ``keep_optimizer`` each member's Adam
state carries from one training to the next on the model object (:meth:`RewardModel.copy`
keeps it; ``to_bytes``, what the policy receives, does not carry it).

Two input forms (``RewardModelConfig.inputs``):

- ``state_action`` (the paper's): r_hat(s, a) from ``[obs, one_hot(a)]``.
- ``potential``: a transition model whose segment return telescopes like the task's true reward:
  ``r_hat(s, a, s') = Phi(s') - Phi(s) + b(s, a, s' - s)`` with a bounded potential
  ``Phi = potential_bound * tanh(phi(s))`` and a small bounded per-step term
  ``b = step_bound * tanh(g(s, a, s' - s))``. Along any closed loop of pushes the potential part
  sums to exactly 0, so no loop earns more than ``step_bound`` per step: the alternating-push
  farming of a state-action model is impossible. It needs each step's next state:
  ``Segment.next_observation`` (the state after a segment's last step) and the DQN replay's
  next observations.
"""

from __future__ import annotations

import copy
import io
import math
from dataclasses import asdict, dataclass
from typing import Any, Mapping, NamedTuple

import numpy as np
import torch
from torch import nn

from seqrank_core.optim import adam, load_state_keeping_kernel

__all__ = ["NORMALIZATIONS", "PairDataset", "REWARD_INPUTS", "RewardModel", "RewardModelConfig", "TrainReport"]

REWARD_INPUTS = ("state_action", "potential")
NORMALIZATIONS = ("every_train", "first_train")


@dataclass(frozen=True)
class RewardModelConfig:
    """Reward model size and training schedule."""

    hidden: int = 256
    """Width of both encoder layers (the paper's 256 outputs)."""
    ensemble_size: int = 1
    """k: ensemble members, averaged at prediction time."""
    lr: float = 3e-4
    """Adam learning rate."""
    batch_size: int = 128
    """Pairs per gradient step."""
    max_epochs: int = 200
    """Upper bound on passes over the training pairs."""
    target_accuracy: float = 0.97
    """Stop early once the train pair accuracy reaches this (B-Pref uses 0.97); >1 disables."""
    weight_decay: float = 0.0
    """Adam weight decay."""
    label_noise: float = 0.0
    """eps: the probability that an answer is a random one (noise-robust Bradley-Terry,
    ``P = (1 - eps) sigmoid(R_l - R_r) + eps / 2``); 0 is the plain loss, exactly."""
    normalize_inputs: bool = True
    """Standardise observations with statistics of the training segments (fitted in ``train``)."""
    normalization: str = "every_train"
    """When ``normalize_inputs`` fits the mean/std: ``every_train`` (refit on the segments of each
    training, so the inputs of a continued network shift a little every session) or
    ``first_train`` (fitted on the first training's segments, then frozen; saved in the bytes)."""
    keep_optimizer: bool = False
    """Carry each member's Adam state (moments, step count) from one ``train`` to the next, one
    optimiser over the run; off: a fresh Adam per training. Held on the model object, not in
    ``to_bytes``: a model rebuilt from bytes (a restart) starts with fresh moments."""
    inputs: str = "state_action"
    """``state_action``: r_hat(s, a), the paper's; ``potential``: r_hat(s, a, s') =
    Phi(s') - Phi(s) + b(s, a, s' - s), telescoping and bounded (module docstring)."""
    potential_bound: float = 10.0
    """``potential``: |Phi| <= this (the true return of a whole episode spans about 30)."""
    step_bound: float = 0.5
    """``potential``: |b| <= this per step: what a step may earn beyond the potential change."""

    def __post_init__(self) -> None:
        if self.hidden < 1:
            raise ValueError(f"hidden must be >= 1, got {self.hidden}")
        if self.ensemble_size < 1:
            raise ValueError(f"ensemble_size must be >= 1, got {self.ensemble_size}")
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise ValueError(f"lr must be finite and > 0, got {self.lr}")
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")
        if self.max_epochs < 1:
            raise ValueError(f"max_epochs must be >= 1, got {self.max_epochs}")
        if not 0.0 < self.target_accuracy:
            raise ValueError(f"target_accuracy must be > 0, got {self.target_accuracy}")
        if self.weight_decay < 0:
            raise ValueError(f"weight_decay must be >= 0, got {self.weight_decay}")
        if not 0.0 <= self.label_noise < 1.0:
            raise ValueError(f"label_noise must be in [0, 1), got {self.label_noise}")
        if self.inputs not in REWARD_INPUTS:
            raise ValueError(f"inputs must be one of {REWARD_INPUTS}, got {self.inputs!r}")
        if self.normalization not in NORMALIZATIONS:
            raise ValueError(f"normalization must be one of {NORMALIZATIONS}, got {self.normalization!r}")
        for name in ("potential_bound", "step_bound"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")


class PairDataset(NamedTuple):
    """Labelled pairs over a table of segments (pairs share segments, so each segment's
    return is computed once per batch)."""

    observations: np.ndarray  #: float32[S, H, obs_dim]
    actions: np.ndarray  #: int64[S, H]
    left: np.ndarray  #: int64[P], row in the segment table
    right: np.ndarray  #: int64[P]
    target: np.ndarray  #: float32[P], 1.0 left preferred, 0.5 tie, 0.0 right preferred
    mask: np.ndarray | None = None  #: float32[S, H]; 0 on absorbing padding (None: all real)
    #: float32[S, H, obs_dim], the state after each step (NaN where unknown: a segment stored
    #: without its ``next_observation``); None: not built. The ``potential`` form needs it.
    next_observations: np.ndarray | None = None

    def subset(self, rows: np.ndarray) -> PairDataset:
        """The same segment table with only the pairs ``rows``."""
        return self._replace(left=self.left[rows], right=self.right[rows], target=self.target[rows])

    @property
    def n_pairs(self) -> int:
        """Number of pairs P (``len()`` of a NamedTuple counts its fields, not pairs)."""
        return int(self.target.shape[0])

    @classmethod
    def from_pairs(cls, pairs: list[tuple[int, int, float]], segments: Mapping[int, Any],
                   length: int, obs_dim: int) -> PairDataset:
        """``(left_id, right_id, target)`` pairs over a table of the segments they name.

        ``segments`` maps segment ids to :class:`~seqrank_core.segments.Segment` objects (their
        ``observations``, ``actions`` and ``mask``); ``length`` and ``obs_dim`` shape an empty table.
        """
        ids = sorted({i for a, b, _ in pairs for i in (a, b)})
        row = {sid: k for k, sid in enumerate(ids)}
        if ids:
            obs = np.stack([segments[i].observations for i in ids]).astype(np.float32)
            act = np.stack([segments[i].actions for i in ids]).astype(np.int64)
            mask = np.stack([segments[i].mask for i in ids]).astype(np.float32)
            nxt = np.stack([segment_next_observations(segments[i]) for i in ids]).astype(np.float32)
        else:
            obs = np.zeros((0, length, obs_dim), np.float32)
            act = np.zeros((0, length), np.int64)
            mask = np.zeros((0, length), np.float32)
            nxt = np.zeros((0, length, obs_dim), np.float32)
        return cls(obs, act,
                   np.array([row[a] for a, _, _ in pairs], dtype=np.int64),
                   np.array([row[b] for _, b, _ in pairs], dtype=np.int64),
                   np.array([t for _, _, t in pairs], dtype=np.float32),
                   mask, nxt)


def segment_next_observations(segment: Any) -> np.ndarray:
    """float32[H, obs_dim]: the state after each step of ``segment``: the next row of its
    observations, and for the last step its ``next_observation`` (NaN when the segment has none;
    absorbing padding repeats the terminal state, so a padded segment's last step is known)."""
    obs = np.asarray(segment.observations, dtype=np.float32)
    nxt = np.empty_like(obs)
    nxt[:-1] = obs[1:]
    last = getattr(segment, "next_observation", None)
    if getattr(segment, "n_absorbing", 0):
        nxt[-1] = obs[-1]  # absorbing state loops on itself
    elif last is not None:
        nxt[-1] = np.asarray(last, dtype=np.float32)
    else:
        nxt[-1] = np.nan
    return nxt


@dataclass(frozen=True)
class TrainReport:
    """Result of one :meth:`RewardModel.train` call."""

    epochs: int  #: passes over the training pairs actually run
    loss: float  #: mean training loss of the last epoch
    train_accuracy: float  #: pair accuracy on training pairs (ties excluded; nan if none)
    heldout_accuracy: float  #: pair accuracy on held-out pairs (nan if none)
    n_train: int  #: training pairs
    n_heldout: int  #: held-out pairs


def bradley_terry_loss(logits: torch.Tensor, target: torch.Tensor, label_noise: float = 0.0) -> torch.Tensor:
    """Mean Bradley-Terry cross-entropy of ``logits`` = R_l - R_r against soft ``target``.

    With ``label_noise`` eps > 0 the answer model is ``P(left) = (1 - eps) sigmoid(x) + eps / 2``
    (a random answer with probability eps), so one wrong answer can cost at most
    ``-log(eps / 2)`` instead of growing without bound with the margin. eps = 0 is
    ``binary_cross_entropy_with_logits`` itself.
    """
    if not label_noise:
        return nn.functional.binary_cross_entropy_with_logits(logits, target)
    keep, floor = math.log1p(-label_noise), math.log(label_noise / 2)
    floor_t = torch.full_like(logits, floor)
    log_p = torch.logaddexp(keep + nn.functional.logsigmoid(logits), floor_t)
    log_q = torch.logaddexp(keep + nn.functional.logsigmoid(-logits), floor_t)
    return -(target * log_p + (1 - target) * log_q).mean()


def _mlp(n_in: int, hidden: int) -> nn.Sequential:
    """The trajectory encoder (two layers of ``hidden``) with a linear head to one output."""
    return nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, 1))


class _Member(nn.Module):
    """r_hat(s, a) from ``[obs, one_hot(a)]`` (the paper's)."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: int) -> None:
        super().__init__()
        self.encoder = nn.Sequential(
            nn.Linear(obs_dim + n_actions, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
        )
        self.head = nn.Linear(hidden, 1)

    def forward(self, obs: torch.Tensor, one_hot: torch.Tensor, next_obs: torch.Tensor | None) -> torch.Tensor:
        return self.head(self.encoder(torch.cat([obs, one_hot], dim=-1))).squeeze(-1)


class _PotentialMember(nn.Module):
    """r_hat(s, a, s') = Phi(s') - Phi(s) + b(s, a, s' - s), both terms bounded (module docstring)."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: int, potential_bound: float,
                 step_bound: float) -> None:
        super().__init__()
        self.potential = _mlp(obs_dim, hidden)
        self.step = _mlp(2 * obs_dim + n_actions, hidden)
        self.potential_bound, self.step_bound = potential_bound, step_bound

    def phi(self, obs: torch.Tensor) -> torch.Tensor:
        return self.potential_bound * torch.tanh(self.potential(obs).squeeze(-1))

    def forward(self, obs: torch.Tensor, one_hot: torch.Tensor, next_obs: torch.Tensor | None) -> torch.Tensor:
        if next_obs is None:
            raise ValueError("the potential reward model needs each step's next observation")
        b = self.step_bound * torch.tanh(self.step(torch.cat([obs, one_hot, next_obs - obs], dim=-1)).squeeze(-1))
        if obs.dim() >= 2 and obs.shape[-2] > 1 and torch.equal(next_obs[..., :-1, :], obs[..., 1:, :]):
            # Segments [..., H, obs_dim] whose steps chain (the state after step t is the state
            # of step t + 1, as every Segment's are): Phi once per state, H + 1 of them, instead
            # of twice per step. The same values, 0.55x the potential network's work.
            phi = self.phi(torch.cat([obs, next_obs[..., -1:, :]], dim=-2))
            return phi[..., 1:] - phi[..., :-1] + b
        return self.phi(next_obs) - self.phi(obs) + b


class RewardModel:
    """An ensemble of per-step reward networks (see module docstring)."""

    def __init__(
        self, obs_dim: int, n_actions: int, config: RewardModelConfig | None = None, seed: int = 0
    ) -> None:
        if obs_dim < 1 or n_actions < 1:
            raise ValueError(f"obs_dim ({obs_dim}) and n_actions ({n_actions}) must be >= 1")
        self.obs_dim = obs_dim
        self.n_actions = n_actions
        self.config = config or RewardModelConfig()
        self.obs_mean = np.zeros(obs_dim, dtype=np.float32)  #: input standardisation (identity
        self.obs_std = np.ones(obs_dim, dtype=np.float32)  #: until the first ``train``)
        self.normalization_fitted = False  #: whether obs_mean/obs_std were fitted on data
        #: Each member's Adam ``state_dict`` after the last training (``keep_optimizer``; else None).
        self.optimizer_states: list[dict[str, Any]] | None = None
        # Initialise from our own seed without touching torch's global generator.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(seed))
            self.members = [self._new_member() for _ in range(self.config.ensemble_size)]

    def _new_member(self) -> nn.Module:
        c = self.config
        if c.inputs == "potential":
            return _PotentialMember(self.obs_dim, self.n_actions, c.hidden, c.potential_bound, c.step_bound)
        return _Member(self.obs_dim, self.n_actions, c.hidden)

    @property
    def needs_next_observations(self) -> bool:
        """Whether predictions need each step's next observation (the ``potential`` form)."""
        return self.config.inputs == "potential"

    # -------------------------------------------------------------- prediction
    def _features(self, obs: np.ndarray | torch.Tensor, actions: np.ndarray | torch.Tensor,
                  next_obs: np.ndarray | None = None) -> tuple:
        """(normalised obs, one-hot actions, normalised next obs or None) as tensors."""
        if self.needs_next_observations:
            if next_obs is None:
                raise ValueError("this reward model (inputs='potential') needs the next observations")
            nxt = np.asarray(next_obs, dtype=np.float32)
            if nxt.shape != np.asarray(obs).shape:
                raise ValueError(f"next observations {nxt.shape} and observations {np.asarray(obs).shape} disagree")
            if not np.all(np.isfinite(nxt)):
                raise ValueError("some next observations are unknown (segments stored without their "
                                 "next_observation, e.g. by an older seqrank): the potential reward model "
                                 "cannot use them; retrain with inputs='state_action' or recollect")
        obs_t = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        act_t = torch.as_tensor(np.asarray(actions, dtype=np.int64))
        if obs_t.shape[-1] != self.obs_dim:
            raise ValueError(f"observations end in {obs_t.shape[-1]}, expected obs_dim={self.obs_dim}")
        if obs_t.shape[:-1] != act_t.shape:
            raise ValueError(f"observations {tuple(obs_t.shape)} and actions {tuple(act_t.shape)} disagree")
        if act_t.numel() and (int(act_t.min()) < 0 or int(act_t.max()) >= self.n_actions):
            raise ValueError(f"actions must lie in 0..{self.n_actions - 1}")
        one_hot = nn.functional.one_hot(act_t, self.n_actions).to(torch.float32)
        mean, std = torch.from_numpy(self.obs_mean), torch.from_numpy(self.obs_std)
        obs_t = (obs_t - mean) / std
        next_t = None
        if self.needs_next_observations:
            next_t = (torch.as_tensor(np.asarray(next_obs, dtype=np.float32)) - mean) / std
        return obs_t, one_hot, next_t

    def fit_normalization(self, observations: np.ndarray, mask: np.ndarray | None = None) -> None:
        """Set the input mean/std from ``observations`` [..., obs_dim] (real steps only)."""
        obs = np.asarray(observations, dtype=np.float64).reshape(-1, self.obs_dim)
        if mask is not None:
            obs = obs[np.asarray(mask).reshape(-1) > 0]
        if obs.shape[0] < 2:
            return
        self.obs_mean = obs.mean(0).astype(np.float32)
        # Floor: a constant input (std 0) must not blow up; 1e-3 of the largest spread.
        std = obs.std(0)
        self.obs_std = np.maximum(std, 1e-3 * max(float(std.max()), 1e-6)).astype(np.float32)
        self.normalization_fitted = True

    def _member_steps(self, obs: np.ndarray, actions: np.ndarray, next_obs: np.ndarray | None) -> torch.Tensor:
        x = self._features(obs, actions, next_obs)
        with torch.no_grad():
            return torch.stack([m(*x) for m in self.members])

    def step_rewards(self, obs: np.ndarray, actions: np.ndarray, next_obs: np.ndarray | None = None,
                     pessimism: float = 0.0) -> np.ndarray:
        """Predicted reward per step: ``obs`` float32[N, obs_dim], ``actions`` int64[N], ``next_obs``
        float32[N, obs_dim] (needed by the ``potential`` form; ignored otherwise) -> float32[N]
        (ensemble mean; with ``pessimism`` beta, mean - beta * std over the members, ddof 0).
        This is the ``reward_fn`` for DQN relabelling."""
        r = self._member_steps(obs, actions, next_obs)
        out = r.mean(0)
        if pessimism:
            out = out - float(pessimism) * r.std(0, correction=0)
        return out.numpy().astype(np.float32)

    def member_step_rewards(self, obs: np.ndarray, actions: np.ndarray,
                            next_obs: np.ndarray | None = None) -> np.ndarray:
        """float32[k, N]: each ensemble member's per-step reward (as :meth:`step_rewards`)."""
        return self._member_steps(obs, actions, next_obs).numpy().astype(np.float32)

    def member_segment_returns(
        self, observations: np.ndarray, actions: np.ndarray, mask: np.ndarray | None = None,
        next_observations: np.ndarray | None = None,
    ) -> np.ndarray:
        """float32[k, S]: each ensemble member's predicted segment return (as :meth:`segment_returns`)."""
        return self._member_returns(observations, actions, mask, next_observations).numpy().astype(np.float32)

    def _member_returns(self, observations: np.ndarray, actions: np.ndarray, mask: np.ndarray | None,
                        next_observations: np.ndarray | None) -> torch.Tensor:
        x = self._features(observations, actions, next_observations)
        m_t = None if mask is None else torch.as_tensor(np.asarray(mask, dtype=np.float32))
        with torch.no_grad():
            return torch.stack([(m(*x) if m_t is None else m(*x) * m_t).sum(-1) for m in self.members])

    def segment_returns(
        self, observations: np.ndarray, actions: np.ndarray, mask: np.ndarray | None = None,
        next_observations: np.ndarray | None = None,
    ) -> np.ndarray:
        """Predicted return of each segment: float32[S, H, obs_dim], int64[S, H] -> float32[S];
        ``mask`` float32[S, H] zeroes the absorbing steps; ``next_observations`` [S, H, obs_dim]
        for the ``potential`` form."""
        r = self._member_returns(observations, actions, mask, next_observations).mean(0)
        return r.numpy().astype(np.float32)

    def pair_accuracy(self, data: PairDataset) -> float:
        """Fraction of strict pairs whose preferred side gets the higher predicted return
        (ties excluded; nan when there is no strict pair)."""
        strict = data.target != 0.5
        if not strict.any():
            return float("nan")
        returns = self.segment_returns(data.observations, data.actions, data.mask, data.next_observations)
        diff = returns[data.left[strict]] - returns[data.right[strict]]
        return float(np.mean((diff > 0) == (data.target[strict] > 0.5)))

    # ---------------------------------------------------------------- training
    def train(
        self,
        data: PairDataset,
        rng: np.random.Generator,
        heldout: PairDataset | None = None,
        epochs: int | None = None,
        stop_data: PairDataset | None = None,
    ) -> TrainReport:
        """Fit on ``data`` for ``epochs`` (default ``config.max_epochs``) passes, stopping
        early once the accuracy on ``stop_data`` (default: ``data`` itself) reaches
        ``config.target_accuracy``."""
        cfg = self.config
        n = data.n_pairs
        if n == 0:
            raise ValueError("no pairs to train on")
        max_epochs = cfg.max_epochs if epochs is None else epochs
        if max_epochs < 1:
            raise ValueError(f"epochs must be >= 1, got {max_epochs}")
        if cfg.normalize_inputs and (cfg.normalization == "every_train" or not self.normalization_fitted):
            self.fit_normalization(data.observations, data.mask)
        obs_all, act_all, next_all = self._features(data.observations, data.actions,
                                                    data.next_observations)  # [S, H, ...]
        mask_all = (torch.ones(obs_all.shape[:-1]) if data.mask is None
                    else torch.as_tensor(np.asarray(data.mask, dtype=np.float32)))
        left = torch.as_tensor(data.left)
        right = torch.as_tensor(data.right)
        target = torch.as_tensor(data.target.astype(np.float32))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(rng.integers(2**31)))
            optims = [
                adam(m.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
                for m in self.members
            ]
        if cfg.keep_optimizer and self.optimizer_states is not None:
            for opt, state in zip(optims, self.optimizer_states):
                # a deep copy: load_state_dict would share its tensors
                load_state_keeping_kernel(opt, copy.deepcopy(state))
        loss_value = float("nan")
        epoch = 0
        for epoch in range(1, max_epochs + 1):
            total = 0.0
            for member, opt in zip(self.members, optims):
                order = torch.as_tensor(rng.permutation(n))
                for start in range(0, n, cfg.batch_size):
                    rows = order[start : start + cfg.batch_size]
                    seg, inverse = torch.unique(
                        torch.cat([left[rows], right[rows]]), return_inverse=True
                    )
                    returns = (member(obs_all[seg], act_all[seg], None if next_all is None else next_all[seg])
                               * mask_all[seg]).sum(-1)
                    k = rows.shape[0]
                    logits = returns[inverse[:k]] - returns[inverse[k:]]
                    loss = bradley_terry_loss(logits, target[rows], cfg.label_noise)
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
                    total += float(loss.detach()) * k
            loss_value = total / (n * len(self.members))
            if self.pair_accuracy(data if stop_data is None else stop_data) >= cfg.target_accuracy:
                break
        if cfg.keep_optimizer:
            self.optimizer_states = [copy.deepcopy(opt.state_dict()) for opt in optims]
        return TrainReport(
            epochs=epoch,
            loss=loss_value,
            train_accuracy=self.pair_accuracy(data),
            heldout_accuracy=self.pair_accuracy(heldout) if heldout is not None and heldout.n_pairs else float("nan"),
            n_train=n,
            n_heldout=0 if heldout is None else heldout.n_pairs,
        )

    # ------------------------------------------------------------ serialisation
    def copy(self) -> RewardModel:
        """An independent copy: weights, normalisation and the optimiser state (``keep_optimizer``),
        so that training the copy continues this model's optimiser (``PreferenceCollector``)."""
        model = RewardModel.from_bytes(self.to_bytes())
        model.optimizer_states = copy.deepcopy(self.optimizer_states)
        return model

    def to_bytes(self) -> bytes:
        """Config, sizes and weights as bytes (what ``RewardModel.msg`` carries)."""
        buf = io.BytesIO()
        torch.save(
            {
                "format": 1,
                "obs_dim": self.obs_dim,
                "n_actions": self.n_actions,
                "config": asdict(self.config),
                "members": [m.state_dict() for m in self.members],
                "obs_mean": torch.from_numpy(self.obs_mean.copy()),
                "obs_std": torch.from_numpy(self.obs_std.copy()),
                "normalization_fitted": self.normalization_fitted,
            },
            buf,
        )
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, blob: bytes) -> RewardModel:
        """Inverse of :meth:`to_bytes` (``weights_only``: no code is unpickled)."""
        state = torch.load(io.BytesIO(bytes(blob)), weights_only=True)
        if state.get("format") != 1:
            raise ValueError(f"unsupported reward model format {state.get('format')!r}")
        model = cls(state["obs_dim"], state["n_actions"], RewardModelConfig(**state["config"]))  # older blobs: state_action
        for member, sd in zip(model.members, state["members"]):
            member.load_state_dict(sd)
        if "obs_mean" in state:  # blobs written before input normalisation have none
            model.obs_mean = state["obs_mean"].numpy().astype(np.float32)
            model.obs_std = state["obs_std"].numpy().astype(np.float32)
        # Blobs written before the flag: fitted unless the statistics are still the identity.
        model.normalization_fitted = bool(state.get("normalization_fitted", "obs_mean" in state and not (
            np.all(model.obs_mean == 0) and np.all(model.obs_std == 1))))
        return model
