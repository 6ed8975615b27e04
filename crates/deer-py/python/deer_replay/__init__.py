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
import os
import math
import operator
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, TypedDict, Union

import numpy as np
import numpy.typing as npt

from . import _core

__version__: str = _core.__version__  # the crate's version (crates/deer-py/Cargo.toml), the wheel's too

__all__ = ["__version__", "ReplayBuffer", "ChangeDetector", "CriticRing", "Batch", "SAMPLERS", "DEER_SAMPLERS"]

#: What an array argument takes: a numpy array, or anything ``np.asarray`` reads (lists, tensors
#: on the CPU).
ArrayLike = npt.ArrayLike


class Batch(TypedDict):
    """One drawn batch (``ReplayBuffer.sample``): row-major float32 arrays of n rows, the ids for
    the priority update and Eq. 18's importance weights; ``get`` returns the first six keys."""

    obs: npt.NDArray[np.float32]
    action: npt.NDArray[np.float32]
    reward: npt.NDArray[np.float32]
    next_obs: npt.NDArray[np.float32]
    done: npt.NDArray[np.float32]
    index: npt.NDArray[np.uint64]
    weight: npt.NDArray[np.float32]
    critic_loss: Optional[str]
    train_actor: bool
    update_priorities: bool

#: Every sampler by name (``replay.sampler``).
SAMPLERS = tuple(_core.sampler_names())
#: The samplers whose priorities DEER's rule sets (``update_deer_priorities``).
DEER_SAMPLERS = tuple(s for s in SAMPLERS if s.startswith("deer"))


def _int(name: str, x: Any, minimum: Optional[int] = None) -> int:
    """``x`` as a Python int: an integer (Python's or numpy's), never a float, string or bool
    truncated or read as one."""
    if isinstance(x, (bool, np.bool_)):
        raise TypeError(f"{name}: expected an integer, got a boolean ({x!r})")
    try:
        v = operator.index(x)
    except TypeError:
        raise TypeError(f"{name}: expected an integer, got {type(x).__name__} {x!r}") from None
    if minimum is not None and v < minimum:
        raise ValueError(f"{name}: {v} must be at least {minimum}")
    return v


# numpy's kinds a numeric field takes: signed, unsigned, float (bool, complex, strings and objects
# are refused rather than cast)
_NUMERIC = "iuf"


def _rows(name: str, x: Any, width: Optional[int], dtype: Any) -> np.ndarray:
    """``x`` as a contiguous (n, width) array of ``dtype`` (one transition may be given flat), or
    with ``width`` None as a contiguous 1-D array (one value may be given as a scalar). Integers
    and floats are converted; booleans, complex numbers, strings and objects are refused, as is
    any other shape."""
    if type(x) is np.ndarray and x.dtype == dtype and x.flags.c_contiguous:
        a = x  # already what the core reads: no conversion (the common case in a training loop)
    else:
        a = np.asarray(x)
        if a.dtype.kind not in _NUMERIC:
            raise TypeError(f"{name}: expected real numbers, got dtype {a.dtype}")
        a = np.ascontiguousarray(a, dtype=dtype)
    if width is None:
        if a.ndim > 1:
            raise ValueError(f"{name}: expected shape (n,), got {a.shape}")
        return a.reshape(-1)
    if a.ndim == 1:
        a = a.reshape(1, -1)
    if a.ndim != 2 or a.shape[1] != width:
        raise ValueError(f"{name}: expected shape (n, {width}) or ({width},), got {np.shape(x)}")
    return a


def _ids(name: str, x: Any) -> np.ndarray:
    """Ids as a contiguous uint64 array: integers only (a float, a boolean mask or a nested list is
    refused, never cast), none negative."""
    if type(x) is np.ndarray and x.dtype == np.uint64 and x.ndim == 1 and x.flags.c_contiguous:
        return x
    a = np.asarray(x)
    if a.dtype.kind not in "iu" or a.ndim > 1:
        raise TypeError(f"{name}: expected a 1-D array of integer ids, got dtype {a.dtype}, shape {a.shape}")
    if a.dtype.kind == "i" and a.size and a.min() < 0:
        raise ValueError(f"{name}: id {a.min()} is negative")
    return np.ascontiguousarray(a.reshape(-1), dtype=np.uint64)


def _flags(name: str, x: Any) -> np.ndarray:
    """Termination flags as a contiguous bool array: booleans, or integers that are 0 or 1 (a
    string, a float or NaN is refused, never read as terminated)."""
    if type(x) is np.ndarray and x.dtype == np.bool_ and x.ndim <= 1 and x.flags.c_contiguous:
        return x.reshape(-1)
    a = np.asarray(x)
    if a.ndim > 1:
        raise ValueError(f"{name}: expected shape (n,), got {a.shape}")
    if a.dtype.kind in "iu":
        if not np.isin(a, (0, 1)).all():
            raise ValueError(f"{name}: integer flags must be 0 or 1")
    elif a.dtype.kind != "b":
        raise TypeError(f"{name}: expected booleans (or 0/1 integers), got dtype {a.dtype}")
    return np.ascontiguousarray(a.reshape(-1), dtype=np.bool_)


def _settings(what: str, table: Any) -> Any:
    """A settings table as the JSON the core reads: numpy scalars as Python numbers, a value that
    is not finite refused naming its key."""
    if not isinstance(table, dict):
        raise TypeError(f"{what}: expected a dict of settings, got {type(table).__name__}")

    def plain(key, v):
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"{key}: {v} must be finite")
        if isinstance(v, dict):
            return {k: plain(f"{key}.{k}" if key else k, x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [plain(key, x) for x in v]
        return v

    return plain(what, table)


class _ThroughState:
    """pickle, ``copy.copy`` and ``copy.deepcopy`` through ``state_dict`` and the class's
    ``from_state_dict``: a copy shares nothing with the original and continues it exactly."""

    def __reduce__(self):
        return (type(self).from_state_dict, (self.state_dict(),))

    def __copy__(self):
        return type(self).from_state_dict(self.state_dict())

    def __deepcopy__(self, memo):
        return self.__copy__()


class ReplayBuffer(_ThroughState):
    """A ring of transitions with one of deer's samplers.

    ``capacity``, ``sampler`` and the tables ``per`` (alpha, beta_start, beta_end, eps,
    is_normalisation) and ``la3p`` (alpha, min_priority, prioritized_fraction, inverse_eps) are
    ``[replay]``'s keys with their defaults; an unknown key is an error naming the valid ones.
    ``seed`` seeds the sampler's random stream.
    """

    def __init__(
        self,
        capacity: int,
        obs_dim: int,
        act_dim: int,
        sampler: str = "uniform",
        seed: int = 0,
        per: Optional[Dict[str, Any]] = None,
        la3p: Optional[Dict[str, Any]] = None,
    ) -> None:
        if sampler not in SAMPLERS:
            raise ValueError(f"sampler: {sampler!r} is not one of {', '.join(SAMPLERS)}")
        cfg = {"capacity": _int("capacity", capacity, 1), "sampler": sampler}
        for key, table in (("per", per), ("la3p", la3p)):
            if table is not None:
                cfg[key] = _settings(key, table)
        dims = (_int("obs_dim", obs_dim, 1), _int("act_dim", act_dim, 1), _int("seed", seed, 0))
        self._core = _core.ReplayBuffer(json.dumps(cfg), *dims)

    @property
    def obs_dim(self) -> int:
        return self._core.obs_dim

    @property
    def act_dim(self) -> int:
        return self._core.act_dim

    def add(
        self,
        obs: ArrayLike,
        action: ArrayLike,
        reward: ArrayLike,
        next_obs: ArrayLike,
        done: ArrayLike,
        step: Optional[int] = None,
    ) -> range:
        """Insert one transition (1-D obs and action) or n (arrays of n rows). ``done`` is
        termination, not truncation (a truncated episode's last transition still bootstraps, as
        Gymnasium's ``terminated``). ``step``: the env step it was collected at (default: the
        number of transitions inserted before it); DEER's boundary is an env step. Returns the ids
        given, ``range(first, end)``."""
        # a training loop's arrays are usually already what the core reads: one call checks them
        ids = self._core.add_exact(obs, action, reward, next_obs, done, step)
        if ids is not None:
            return ids
        o = _rows("obs", obs, self.obs_dim, np.float32)
        n = o.shape[0]
        a = _rows("action", action, self.act_dim, np.float32)
        o2 = _rows("next_obs", next_obs, self.obs_dim, np.float32)
        r = _rows("reward", reward, None, np.float32)
        d = _flags("done", done)
        for name, x in (("action", a), ("next_obs", o2), ("reward", r), ("done", d)):
            if x.shape[0] != n:
                raise ValueError(f"{name}: {x.shape[0]} rows for {n} observations")
        at = None if step is None else _int("step", step, 0)
        first, end = self._core.add(o, a, r, o2, d, at)
        return range(first, end)

    def sample_batches(self, batch_size: int, progress: float = 0.0) -> List[Batch]:
        """This update's batches, each a dict: obs, action, reward, next_obs, done (float32 1.0
        where terminated), index (uint64 ids for the priority update), weight (Eq. 18's importance
        weights, 1 where the sampler has none), critic_loss ("mse", "pal", "huber" or None),
        train_actor, update_priorities. LA3P gives three; the others one. ``progress`` in [0, 1]
        is the share of training done (PER's beta anneals over it)."""
        if not 0.0 <= float(progress) <= 1.0:
            raise ValueError(f"progress: {progress} must be in [0, 1]")
        return self._core.sample(_int("batch_size", batch_size, 1), float(progress))  # type: ignore[return-value]

    def sample(self, batch_size: int, progress: float = 0.0) -> Batch:
        """One batch (``sample_batches``'s only one); LA3P's three batches need ``sample_batches``."""
        if type(batch_size) is int and batch_size >= 1 and type(progress) is float and 0.0 <= progress <= 1.0:
            batches = self._core.sample(batch_size, progress)  # already checked: the common call
        else:
            batches = self.sample_batches(batch_size, progress)
        if len(batches) != 1:
            raise ValueError(f"sampler {self.sampler!r} gives {len(batches)} batches per update: use sample_batches")
        return batches[0]

    def update_priorities(self, index: ArrayLike, abs_td: ArrayLike) -> int:
        """PER's and LA3P's feedback: |TD| per sampled id (LA3P: the max over the twin critics).
        Returns how many were applied (ids overwritten since they were drawn are dropped; an id
        never inserted is an error)."""
        ids = _ids("index", index)
        td = np.abs(_rows("abs_td", abs_td, None, np.float32))
        if td.shape != ids.shape:
            raise ValueError(f"abs_td: {td.shape[0]} values for {ids.shape[0]} ids")
        return self._core.update_priorities(ids, td)

    def update_deer_priorities(
        self,
        index: ArrayLike,
        abs_td: ArrayLike,
        doe: ArrayLike,
        boundary: Optional[int] = None,
        score: float = 0.0,
        eps: float = 1e-6,
        scale: float = 1.0,
    ) -> int:
        """DEER's feedback: priorities from |TD| and DoE by Eqs. 15-16 (then Eq. 17's alpha), for a
        DEER sampler. ``doe``: |min(Q1, Q2)(s, a) - min(Q1s, Q2s)(s, a)| against the critic
        snapshot (Eq. 10; the trainer computes both critics); ``boundary``: the newest change point
        as an env step (None before any: priority |TD| + eps); ``score``: the detector's latest
        score (Eq. 16's weight is score / ln 2, clamped into [0, 1]); ``eps`` is
        ``replay.deer.eps``; ``scale``: what the sigmoids divide DoE and |TD| by after a change
        point (1: the paper's rule). ``boundary`` is at most one past the newest inserted step."""
        ids = _ids("index", index)
        td = np.abs(_rows("abs_td", abs_td, None, np.float32))
        de = np.abs(_rows("doe", doe, None, np.float32))
        b = None if boundary is None else _int("boundary", boundary, 0)
        return self._core.update_deer_priorities(ids, td, de, b, float(score), float(eps), float(scale))

    def get(self, index: ArrayLike) -> Dict[str, np.ndarray]:
        """The held transitions ``index`` names, as a dict of arrays (``sample``'s, without
        weights); an id no longer held is an error naming it."""
        return self._core.get(_ids("index", index))

    def refresh_deer_priorities(
        self,
        priorities_of: Callable[[Dict[str, np.ndarray]], Tuple[ArrayLike, ArrayLike]],
        boundary: Optional[int],
        score: float,
        eps: float = 1e-6,
        scale: float = 1.0,
        chunk: int = 65536,
    ) -> int:
        """Recompute every held transition's DEER priority, as ``deer train`` does after each
        declared change point (and every ``replay.deer.priority_refresh_every`` steps after one):
        ``priorities_of(batch) -> (abs_td, doe)`` runs the trainer's live critic and its snapshot on
        ``get``'s dict for ``chunk`` ids at a time, returning two arrays of one value per id.
        Returns how many priorities were set. All or nothing: every chunk is computed and checked
        before any priority is set, so a callback that raises (or an interrupt) leaves the
        priorities as they were."""
        chunk = _int("chunk", chunk, 1)
        ids = self.ids()
        tds: List[np.ndarray] = []
        does: List[np.ndarray] = []
        for start in range(0, len(ids), chunk):
            part = ids[start:start + chunk]
            got = priorities_of(self.get(part))
            if not isinstance(got, tuple) or len(got) != 2:
                raise TypeError("priorities_of: must return a pair (abs_td, doe)")
            for name, x, into in (("abs_td", got[0], tds), ("doe", got[1], does)):
                a = _rows(f"priorities_of's {name}", x, None, np.float32)
                if a.shape != part.shape:
                    raise ValueError(f"priorities_of's {name}: {a.shape[0]} values for {part.shape[0]} ids")
                into.append(a)
        if not len(ids):
            return 0
        return self.update_deer_priorities(ids, np.concatenate(tds), np.concatenate(does), boundary, score, eps, scale)

    def probabilities(self) -> Optional[npt.NDArray[np.float64]]:
        """Each held slot's leaf over the tree's total: PER's and DEER's sampling probabilities
        (for ``deer-flat``, the DEER tree it takes its part masses from; None for the samplers
        without one tree)."""
        return self._core.probabilities()

    def ids(self) -> npt.NDArray[np.uint64]:
        """The insertion id held in each slot."""
        return self._core.ids()

    def __len__(self) -> int:
        return len(self._core)

    @property
    def sampler(self) -> str:
        return self._core.sampler

    @property
    def config(self) -> Dict[str, Any]:
        """The ``[replay]`` settings in force (defaults filled in)."""
        return json.loads(self._core.config)

    def state_dict(self) -> bytes:
        """The whole state as bytes in deer's checksummed checkpoint format (settings, ring,
        sampler, random stream): ``load_state_dict`` resumes the draws exactly."""
        return self._core.state_dict()

    def load_state_dict(self, state: bytes) -> None:
        """Load a state of a buffer with these settings and dims (strict, as PyTorch's): one of
        another buffer is refused naming what differs (``from_state_dict`` takes its settings)."""
        self._core.load_state_dict(bytes(state))

    @classmethod
    def from_state_dict(cls, state: bytes) -> "ReplayBuffer":
        """A buffer with a state's own settings, dims and contents."""
        self = cls.__new__(cls)
        self._core = _core.ReplayBuffer.from_state(bytes(state))
        return self


    def save(self, path: Union[str, "os.PathLike[str]"]) -> int:
        """Write the state to ``path`` atomically (the previous file kept as ``path.prev``)."""
        return self._core.save(str(path))

    @classmethod
    def load(cls, path: Union[str, "os.PathLike[str]"]) -> "ReplayBuffer":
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

    def __init__(self, window: int = 1000, score_every: int = 50, copy: Callable[[Any], Any] = _copy.deepcopy) -> None:
        if int(window) < 1 or int(score_every) < 1:
            raise ValueError(f"window = {window} and score_every = {score_every} must be at least 1")
        self.score_every = int(score_every)
        self.keep = -(-int(window) // self.score_every) + 2
        self._copy = copy
        self._copies: List[Tuple[int, Any]] = []

    def record(self, t: int, critic: Any) -> bool:
        """Keep a copy of ``critic`` at stream index ``t`` if ``t`` is on the cadence; returns
        whether it was kept."""
        t = int(t)
        if t % self.score_every != 0 or (self._copies and t <= self._copies[-1][0]):
            return False
        self._copies.append((t, self._copy(critic)))
        del self._copies[:-self.keep]
        return True

    def at_or_before(self, t: int) -> Optional[Tuple[int, Any]]:
        for k, c in reversed(self._copies):
            if k <= int(t):
                return k, c
        return self._copies[0] if self._copies else None

    def __len__(self) -> int:
        return len(self._copies)


class ChangeDetector(_ThroughState):
    """DEER's change detector over one reward stream (Section 4.1 of the paper): a classifier
    tells the last m rewards from the m before; a score (Eq. 14) at or over ``threshold`` declares
    a change point m rewards back. Settings are ``[replay.deer.detector]``'s keys with their
    defaults (window, segments, threshold, score_every, hidden, lr, l2, max_iter, quantiles, arm,
    arm_after, first_hold, plateau_window, plateau_tolerance)."""

    def __init__(self, seed: int = 0, **settings: Any) -> None:
        self._core = _core.ChangeDetector(json.dumps(_settings("", settings)), _int("seed", seed, 0))

    def push(self, rewards: ArrayLike) -> List[int]:
        """Push rewards in stream order; returns the change points declared (stream indices)."""
        return [c for _, _, c in self.scores(rewards) if c is not None]

    def scores(self, rewards: ArrayLike) -> List[Tuple[int, float, Optional[int]]]:
        """Push rewards; returns every score computed as (t, score, change_at or None)."""
        r = _rows("rewards", rewards, None, np.float64)
        if not np.all(np.isfinite(r)):
            raise ValueError("rewards: every reward must be finite")
        return self._core.push(r)

    @property
    def last_score(self) -> float:
        return self._core.last_score

    @property
    def config(self) -> Dict[str, Any]:
        return json.loads(self._core.config)

    def __len__(self) -> int:
        return len(self._core)

    def state_dict(self) -> str:
        return self._core.state_dict()

    def load_state_dict(self, state: str) -> None:
        """Load a state of a detector with these settings (strict, as PyTorch's), checked as the
        constructor checks its settings (``from_state_dict`` takes a state's own settings)."""
        self._core.load_state_dict(state)

    @classmethod
    def from_state_dict(cls, state: str) -> "ChangeDetector":
        """A detector with a state's own settings, checked as the constructor checks them."""
        self = cls.__new__(cls)
        self._core = _core.ChangeDetector.from_state(state)
        return self
