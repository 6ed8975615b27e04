"""DEER's replay buffer, samplers and change detector for Python trainers.

The numbers come from deer-core, the Rust crate the `deer` trainer runs: the same ring, sum tree,
samplers (uniform, PER, CER, LA3P, DEER and its ablations), DEER's priority rule (Eqs. 15-16 of
"Sample Efficient Experience Replay in Non-stationary Environments", arXiv 2509.15032) and its
reward-stream change detector. Settings carry the names and defaults of deer's TOML keys
(``[replay]``, ``[replay.per]``, ``[replay.la3p]``, ``[replay.deer.detector]``).

    buf = ReplayBuffer(100_000, obs_dim=11, act_dim=3, sampler="per", seed=0)
    buf.add(obs, action, reward, next_obs, done)
    b = buf.sample(256)           # dict of numpy arrays; b["index"], b["weight"]
    buf.update_priorities(b["index"], abs_td)
"""

import copy as _copy
import json

import numpy as np

from . import _core

__all__ = ["ReplayBuffer", "ChangeDetector", "CriticRing", "SAMPLERS", "DEER_SAMPLERS"]

#: Every sampler by name (``replay.sampler``).
SAMPLERS = tuple(_core.sampler_names())
#: The samplers whose priorities DEER's rule sets (``update_deer_priorities``).
DEER_SAMPLERS = tuple(s for s in SAMPLERS if s.startswith("deer"))


def _rows(name, x, width, dtype):
    """``x`` as a contiguous (n, width) array of ``dtype`` (one transition may be given flat), or
    with ``width`` None as a contiguous 1-D array."""
    if type(x) is np.ndarray and x.dtype == dtype and x.flags.c_contiguous:
        a = x  # already what the core reads: no conversion (the common case in a training loop)
    else:
        a = np.ascontiguousarray(np.asarray(x, dtype=dtype))
    if a.ndim == 1 and width is not None:
        a = a.reshape(1, -1)
    if width is None:
        a = a.reshape(-1)
    elif a.ndim != 2 or a.shape[1] != width:
        raise ValueError(f"{name}: expected shape (n, {width}) or ({width},), got {np.shape(x)}")
    return a


class ReplayBuffer:
    """A ring of transitions with one of deer's samplers.

    ``capacity``, ``sampler`` and the tables ``per`` (alpha, beta_start, beta_end, eps,
    is_normalisation) and ``la3p`` (alpha, min_priority, prioritized_fraction, inverse_eps) are
    ``[replay]``'s keys with their defaults; an unknown key is an error naming the valid ones.
    ``seed`` seeds the sampler's random stream.
    """

    def __init__(self, capacity, obs_dim, act_dim, sampler="uniform", seed=0, per=None, la3p=None):
        if sampler not in SAMPLERS:
            raise ValueError(f"sampler: {sampler!r} is not one of {', '.join(SAMPLERS)}")
        cfg = {"capacity": int(capacity), "sampler": sampler}
        for key, table in (("per", per), ("la3p", la3p)):
            if table is not None:
                if not isinstance(table, dict):
                    raise ValueError(f"{key}: expected a dict of [replay.{key}] settings, got {type(table).__name__}")
                cfg[key] = table
        self._core = _core.ReplayBuffer(json.dumps(cfg), int(obs_dim), int(act_dim), int(seed))

    @property
    def obs_dim(self):
        return self._core.obs_dim

    @property
    def act_dim(self):
        return self._core.act_dim

    def add(self, obs, action, reward, next_obs, done, step=None):
        """Insert one transition (1-D obs and action) or n (arrays of n rows). ``done`` is
        termination, not truncation (a truncated episode's last transition still bootstraps, as
        Gymnasium's ``terminated``). ``step``: the env step it was collected at (default: the
        number of transitions inserted before it); DEER's boundary is an env step. Returns the ids
        given, ``range(first, end)``."""
        obs = _rows("obs", obs, self.obs_dim, np.float32)
        n = obs.shape[0]
        action = _rows("action", action, self.act_dim, np.float32)
        next_obs = _rows("next_obs", next_obs, self.obs_dim, np.float32)
        reward = _rows("reward", reward, None, np.float32)
        done = _rows("done", done, None, np.bool_)
        for name, a in (("action", action), ("next_obs", next_obs), ("reward", reward), ("done", done)):
            if a.shape[0] != n:
                raise ValueError(f"{name}: {a.shape[0]} rows for {n} observations")
        if step is None:
            step = self._core.inserted
        if int(step) < 0:
            raise ValueError(f"step: {step} must be >= 0")
        first, end = self._core.add(obs, action, reward, next_obs, done, int(step))
        return range(first, end)

    def sample_batches(self, batch_size, progress=0.0):
        """This update's batches, each a dict: obs, action, reward, next_obs, done (float32 1.0
        where terminated), index (uint64 ids for the priority update), weight (Eq. 18's importance
        weights, 1 where the sampler has none), critic_loss ("mse", "pal", "huber" or None),
        train_actor, update_priorities. LA3P gives three; the others one. ``progress`` in [0, 1]
        is the share of training done (PER's beta anneals over it)."""
        if not 0.0 <= float(progress) <= 1.0:
            raise ValueError(f"progress: {progress} must be in [0, 1]")
        return self._core.sample(int(batch_size), float(progress))

    def sample(self, batch_size, progress=0.0):
        """One batch (``sample_batches``'s only one); LA3P's three batches need ``sample_batches``."""
        batches = self.sample_batches(batch_size, progress)
        if len(batches) != 1:
            raise ValueError(f"sampler {self.sampler!r} gives {len(batches)} batches per update: use sample_batches")
        return batches[0]

    def update_priorities(self, index, abs_td):
        """PER's and LA3P's feedback: |TD| per sampled id (LA3P: the max over the twin critics).
        Returns how many were applied (ids overwritten since they were drawn are dropped)."""
        index = _rows("index", index, None, np.uint64)
        abs_td = np.abs(_rows("abs_td", abs_td, None, np.float32))
        if abs_td.shape != index.shape:
            raise ValueError(f"abs_td: {abs_td.shape[0]} values for {index.shape[0]} ids")
        return self._core.update_priorities(index, abs_td)

    def update_deer_priorities(self, index, abs_td, doe, boundary=None, score=0.0, eps=1e-6, scale=1.0):
        """DEER's feedback: priorities from |TD| and DoE by Eqs. 15-16 (then Eq. 17's alpha), for a
        DEER sampler. ``doe``: |min(Q1, Q2)(s, a) - min(Q1s, Q2s)(s, a)| against the critic
        snapshot (Eq. 10; the trainer computes both critics); ``boundary``: the newest change point
        as an env step (None before any: priority |TD| + eps); ``score``: the detector's latest
        score (Eq. 16's weight is score / ln 2, clamped into [0, 1]); ``eps`` is
        ``replay.deer.eps``; ``scale``: what the sigmoids divide DoE and |TD| by after a change
        point (1: the paper's rule)."""
        index = _rows("index", index, None, np.uint64)
        abs_td = np.abs(_rows("abs_td", abs_td, None, np.float32))
        doe = np.abs(_rows("doe", doe, None, np.float32))
        b = None if boundary is None else int(boundary)
        return self._core.update_deer_priorities(index, abs_td, doe, b, float(score), float(eps), float(scale))

    def get(self, index):
        """The held transitions ``index`` names, as a dict of arrays (``sample``'s, without
        weights); an id no longer held is an error naming it."""
        return self._core.get(_rows("index", index, None, np.uint64))

    def refresh_deer_priorities(self, priorities_of, boundary, score, eps=1e-6, scale=1.0, chunk=65536):
        """Recompute every held transition's DEER priority, as ``deer train`` does after each
        declared change point (and every ``replay.deer.priority_refresh_every`` steps after one):
        ``priorities_of(batch) -> (abs_td, doe)`` runs the trainer's live critic and its snapshot on
        ``get``'s dict for ``chunk`` ids at a time. Returns how many priorities were set."""
        ids, done = self.ids(), 0
        for start in range(0, len(ids), int(chunk)):
            part = ids[start:start + int(chunk)]
            abs_td, doe = priorities_of(self.get(part))
            done += self.update_deer_priorities(part, abs_td, doe, boundary, score, eps, scale)
        return done

    def probabilities(self):
        """Each held slot's leaf over the tree's total: PER's and DEER's sampling probabilities
        (for ``deer-flat``, the DEER tree it takes its part masses from; None for the samplers
        without one tree)."""
        return self._core.probabilities()

    def ids(self):
        """The insertion id held in each slot."""
        return self._core.ids()

    def __len__(self):
        return len(self._core)

    @property
    def sampler(self):
        return self._core.sampler

    @property
    def config(self):
        """The ``[replay]`` settings in force (defaults filled in)."""
        return json.loads(self._core.config)

    def state_dict(self):
        """The whole state as bytes in deer's checksummed checkpoint format (settings, ring,
        sampler, random stream): ``load_state_dict`` resumes the draws exactly."""
        return self._core.state_dict()

    def load_state_dict(self, state):
        self._core.load_state_dict(bytes(state))

    def save(self, path):
        """Write the state to ``path`` atomically (the previous file kept as ``path.prev``)."""
        return self._core.save(str(path))

    @classmethod
    def load(cls, path):
        self = cls.__new__(cls)
        self._core = _core.ReplayBuffer.load(str(path))
        return self


class CriticRing:
    """Copies of the critic on the detector's scoring cadence, so that at a declaration the
    snapshot of Eq. 10 is the critic as it was at the change point (Q_{i-1}, "the Q-function at
    time step T_{i-1}"), which the detector names ``window`` rewards after it: ``deer train``'s ring.

    ``record(t, critic)`` keeps a copy at stream index ``t`` (rewards pushed so far) when ``t`` is
    a multiple of ``score_every`` (call it after each push, before the step's update); it keeps
    ``ceil(window / score_every) + 2`` copies. ``at_or_before(t)`` gives ``(t_k, copy)``: the
    newest copy taken at or before ``t`` (the oldest held if all are newer; None if none).
    ``copy`` makes a copy: the default deep-copies (PyTorch: pass ``critic.state_dict()``); JAX's
    parameter pytrees are immutable, so ``copy=lambda p: p`` keeps them as they are.
    """

    def __init__(self, window=1000, score_every=50, copy=_copy.deepcopy):
        if int(window) < 1 or int(score_every) < 1:
            raise ValueError(f"window = {window} and score_every = {score_every} must be at least 1")
        self.score_every = int(score_every)
        self.keep = -(-int(window) // self.score_every) + 2
        self._copy = copy
        self._copies = []

    def record(self, t, critic):
        """Keep a copy of ``critic`` at stream index ``t`` if ``t`` is on the cadence; returns
        whether it was kept."""
        t = int(t)
        if t % self.score_every != 0 or (self._copies and t <= self._copies[-1][0]):
            return False
        self._copies.append((t, self._copy(critic)))
        del self._copies[:-self.keep]
        return True

    def at_or_before(self, t):
        for k, c in reversed(self._copies):
            if k <= int(t):
                return k, c
        return self._copies[0] if self._copies else None

    def __len__(self):
        return len(self._copies)


class ChangeDetector:
    """DEER's change detector over one reward stream (Section 4.1 of the paper): a classifier
    tells the last m rewards from the m before; a score (Eq. 14) at or over ``threshold`` declares
    a change point m rewards back. Settings are ``[replay.deer.detector]``'s keys with their
    defaults (window, segments, threshold, score_every, hidden, lr, l2, max_iter, quantiles, arm,
    arm_after, first_hold, plateau_window, plateau_tolerance)."""

    def __init__(self, seed=0, **settings):
        self._core = _core.ChangeDetector(json.dumps(settings), int(seed))

    def push(self, rewards):
        """Push rewards in stream order; returns the change points declared (stream indices)."""
        return [c for _, _, c in self.scores(rewards) if c is not None]

    def scores(self, rewards):
        """Push rewards; returns every score computed as (t, score, change_at or None)."""
        r = _rows("rewards", rewards, None, np.float64)
        if not np.all(np.isfinite(r)):
            raise ValueError("rewards: every reward must be finite")
        return self._core.push(r)

    @property
    def last_score(self):
        return self._core.last_score

    @property
    def config(self):
        return json.loads(self._core.config)

    def __len__(self):
        return len(self._core)

    def state_dict(self):
        return self._core.state_dict()

    def load_state_dict(self, state):
        self._core.load_state_dict(state)
