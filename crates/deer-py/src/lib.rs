//! `deer_replay._core`: deer-core's replay buffer, samplers, DEER's priority rule and change detector
//! for Python (PyO3 with rust-numpy, built by maturin). The Python package (`python/deer_replay`)
//! wraps these classes: it turns keyword settings into the TOML tables' JSON, converts and checks
//! arrays with errors naming the argument, and documents the API. Everything numerical happens here,
//! in the same code the Rust trainer runs, so both give the same numbers for the same inputs.
//!
//! Memory: a sampled batch is gathered into new vectors that numpy then owns (`into_pyarray` moves
//! them, no second copy); nothing handed to Python points into the ring, so no view can outlive a
//! write. The GIL is released while a batch is drawn and gathered and while priorities are set.

use std::sync::{Mutex, MutexGuard};

use deer_core::adapt::detector::{Detector, DetectorConfig};
use deer_core::adapt::priority::{PriorityParams, Variant, score_weight};
use deer_core::checkpoint::{Reader, Writer};
use deer_core::replay::{self, Batch, CriticLoss, ReplayBuffer as Ring, ReplayConfig, Sampler};
use deer_core::rng::{Rng, streams};
use numpy::ndarray::{Ix1, Ix2};
use numpy::{
    IntoPyArray, PyArray1, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyInt, PyRange};

/// deer-core's errors as Python's ValueError, with their whole context chain.
fn value_error(e: anyhow::Error) -> PyErr {
    PyValueError::new_err(format!("{e:#}"))
}

/// Where two settings differ, as "key: ours vs theirs" for each differing top-level key (the JSON of
/// both): what a strict `load_state_dict` names.
fn differences<T: serde::Serialize>(ours: &T, theirs: &T) -> String {
    let (a, b) = (
        serde_json::to_value(ours).unwrap_or_default(),
        serde_json::to_value(theirs).unwrap_or_default(),
    );
    let (Some(a), Some(b)) = (a.as_object(), b.as_object()) else {
        return String::new();
    };
    a.iter()
        .filter(|(k, v)| b.get(*k) != Some(*v))
        .map(|(k, v)| {
            format!(
                "{k}: {v} here, {} in the state",
                b.get(k).cloned().unwrap_or_default()
            )
        })
        .collect::<Vec<_>>()
        .join("; ")
}

/// The first value of `x` that is not finite, as an error naming `what` and its position.
fn finite(what: &str, x: &[f32]) -> PyResult<()> {
    // the common case, all finite, in one branch-free pass the compiler vectorises (an f32 is not
    // finite when its exponent bits are all ones); the position only on failure
    if x.iter().fold(0u32, |bad, v| {
        bad | ((v.to_bits() & 0x7f80_0000 == 0x7f80_0000) as u32)
    }) == 0
    {
        return Ok(());
    }
    match x.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(PyValueError::new_err(format!(
            "{what}: {} at flat position {i} must be finite",
            x[i]
        ))),
    }
}

/// Ids given back for a priority update must have been inserted (an id overwritten since it was
/// drawn is dropped, as in the trainer; one never inserted is a caller's bug: slot positions
/// passed for ids, say).
fn inserted_ids(what: &str, ring: &Ring, ids: &[u64]) -> PyResult<()> {
    match ids.iter().find(|&&id| id >= ring.inserted()) {
        None => Ok(()),
        Some(id) => Err(PyValueError::new_err(format!(
            "{what}: id {id} was never inserted (ids so far: 0..{}; pass the batch's \"index\", not slot positions)",
            ring.inserted()
        ))),
    }
}

/// The checkpoint format's version of a buffer's state (`state_dict`).
const STATE_FORMAT: u32 = 1;

struct Inner {
    cfg: ReplayConfig,
    ring: Ring,
    sampler: Box<dyn Sampler>,
    rng: Rng,
    seed: u64,
}

/// A replay buffer with one of deer's samplers (`replay.sampler`).
#[pyclass(module = "deer_replay._core", name = "ReplayBuffer")]
struct PyReplay {
    inner: Mutex<Inner>,
}

/// The state behind a class's lock (a panic while it was held leaves it unusable: an error).
fn lock<'a, T>(m: &'a Mutex<T>, what: &str) -> PyResult<MutexGuard<'a, T>> {
    m.lock()
        .map_err(|_| PyRuntimeError::new_err(format!("the {what} is unusable after a panic")))
}

fn locked(m: &Mutex<Inner>) -> PyResult<MutexGuard<'_, Inner>> {
    lock(m, "replay buffer")
}

impl Inner {
    fn new(cfg: ReplayConfig, obs_dim: usize, act_dim: usize, seed: u64) -> anyhow::Result<Inner> {
        cfg.validate()?;
        Ok(Inner {
            ring: Ring::new(cfg.capacity, obs_dim, act_dim)?,
            sampler: replay::sampler::new(&cfg)?,
            rng: Rng::new(seed, streams::SAMPLE),
            cfg,
            seed,
        })
    }

    fn save(&self) -> anyhow::Result<Writer> {
        let mut w = Writer::new();
        w.array("format", &[STATE_FORMAT]);
        w.json("config", &self.cfg)?;
        w.array(
            "dims",
            &[self.ring.obs_dim() as u64, self.ring.act_dim() as u64, self.seed],
        );
        w.array("rng", &self.rng.state());
        self.ring.save(&mut w, "buffer");
        self.sampler.save(&mut w, "sampler");
        Ok(w)
    }

    fn load(r: &Reader) -> anyhow::Result<Inner> {
        let [format] = r.fixed::<u32, 1>("format")?;
        if format != STATE_FORMAT {
            anyhow::bail!("replay state format {format}; this deer_replay reads {STATE_FORMAT}");
        }
        let cfg: ReplayConfig = r.json("config")?;
        let [obs_dim, act_dim, seed] = r.fixed::<u64, 3>("dims")?;
        let mut inner = Inner::new(cfg, obs_dim as usize, act_dim as usize, seed)?;
        inner.rng = Rng::from_state(r.fixed("rng")?);
        inner.ring.load(r, "buffer")?;
        inner.sampler.load(r, "sampler")?;
        Ok(inner)
    }
}

fn loss_name(l: Option<CriticLoss>) -> Option<&'static str> {
    l.map(|l| match l {
        CriticLoss::Mse => "mse",
        CriticLoss::Pal { .. } => "pal",
        CriticLoss::Huber => "huber",
    })
}

/// One `add`'s arrays, as the core reads them.
struct Rows<'a> {
    obs: &'a [f32],
    action: &'a [f32],
    reward: &'a [f32],
    next_obs: &'a [f32],
    done: &'a [bool],
}

/// `x`'s values if it is a numpy array of exactly `T`, `D` dimensions, C-contiguous and (where
/// given, 2-D) of shape `shape`; None otherwise (no conversion is tried). A copy, as rust-numpy's
/// `to_vec` makes it under the GIL: for the few rows of one env step that is cheaper than
/// registering a read-only borrow (measured: docs/python.md).
fn exact<T: numpy::Element, D: numpy::ndarray::Dimension>(
    x: &Bound<'_, PyAny>,
    shape: Option<[usize; 2]>,
) -> Option<Vec<T>> {
    let a = x.cast::<numpy::PyArray<T, D>>().ok()?;
    if !a.is_c_contiguous() || shape.is_some_and(|s| a.shape() != s) {
        return None;
    }
    a.to_vec().ok()
}

/// Check and insert one `add`'s rows (finite values, steps never going down), then tell the
/// sampler; returns the ids [first, end).
fn insert(g: &mut Inner, rows: &Rows<'_>, step: Option<u64>) -> PyResult<(u64, u64)> {
    let Inner { ring, sampler, .. } = g;
    finite("obs", rows.obs)?;
    finite("action", rows.action)?;
    finite("reward", rows.reward)?;
    finite("next_obs", rows.next_obs)?;
    let step = step.unwrap_or(ring.inserted());
    if !ring.is_empty() {
        let newest = ring.step_of(ring.inserted() - 1);
        if step < newest {
            return Err(PyValueError::new_err(format!(
                "step: {step} is before the newest transition's step {newest} (steps never go down)"
            )));
        }
    }
    // the Python buffer has one physics phase (0): a vector env's step needs no allocation for it
    const ZEROS: [u32; 64] = [0; 64];
    let n = rows.reward.len();
    let many;
    let phases = match n <= ZEROS.len() {
        true => &ZEROS[..n],
        false => {
            many = vec![0; n];
            &many[..]
        }
    };
    let ids = ring
        .push_batch(
            rows.obs,
            rows.action,
            rows.reward,
            rows.next_obs,
            rows.done,
            phases,
            step,
        )
        .map_err(value_error)?;
    sampler.on_insert(ring, ids.clone()).map_err(value_error)?;
    Ok((ids.start, ids.end))
}

#[pymethods]
impl PyReplay {
    /// `config`: the `[replay]` table as JSON (capacity, sampler, per, la3p).
    #[new]
    fn new(config: &str, obs_dim: usize, act_dim: usize, seed: u64) -> PyResult<PyReplay> {
        let cfg: ReplayConfig = serde_json::from_str(config)
            .map_err(|e| PyValueError::new_err(format!("replay settings: {e}")))?;
        let inner = Inner::new(cfg, obs_dim, act_dim, seed).map_err(value_error)?;
        Ok(PyReplay {
            inner: Mutex::new(inner),
        })
    }

    /// Insert n transitions (row-major (n, dim) float32 arrays, contiguous); `step` is the env step
    /// they were collected at (DEER's boundary compares with it; None: the transitions inserted
    /// before them). Returns the ids [first, end).
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (obs, action, reward, next_obs, done, step=None))]
    fn add(
        &self,
        obs: PyReadonlyArray2<f32>,
        action: PyReadonlyArray2<f32>,
        reward: PyReadonlyArray1<f32>,
        next_obs: PyReadonlyArray2<f32>,
        done: PyReadonlyArray1<bool>,
        step: Option<u64>,
    ) -> PyResult<(u64, u64)> {
        let rows = Rows {
            obs: obs.as_slice()?,
            action: action.as_slice()?,
            reward: reward.as_slice()?,
            next_obs: next_obs.as_slice()?,
            done: done.as_slice()?,
        };
        insert(&mut *locked(&self.inner)?, &rows, step)
    }

    /// `add` for arguments already as the core reads them (the call a training loop makes every
    /// env step): contiguous float32 obs, action, next_obs of shape (n, width), float32 reward and
    /// bool done of shape (n,), step None or a Python int >= 0. Anything else gives None with
    /// nothing inserted (the wrapper converts it and calls `add`, whose errors name the argument).
    /// Returns the ids as a `range`: one call, no conversion.
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (obs, action, reward, next_obs, done, step=None))]
    fn add_exact<'py>(
        &self,
        obs: &Bound<'py, PyAny>,
        action: &Bound<'py, PyAny>,
        reward: &Bound<'py, PyAny>,
        next_obs: &Bound<'py, PyAny>,
        done: &Bound<'py, PyAny>,
        step: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Option<Bound<'py, PyRange>>> {
        let done_py = done.py();
        let step = match step {
            None => None,
            // an int, not a bool (a subclass of int) or a numpy integer: those take `add`'s checks
            Some(s) if s.is_exact_instance_of::<PyInt>() => match s.extract::<u64>() {
                Ok(v) => Some(v),
                Err(_) => return Ok(None),
            },
            Some(_) => return Ok(None),
        };
        let mut g = locked(&self.inner)?;
        let (o, a) = (g.ring.obs_dim(), g.ring.act_dim());
        let (Some(reward), Some(done)) = (exact::<f32, Ix1>(reward, None), exact::<bool, Ix1>(done, None))
        else {
            return Ok(None);
        };
        let n = reward.len();
        let (Some(obs), Some(action), Some(next_obs)) = (
            exact::<f32, Ix2>(obs, Some([n, o])),
            exact::<f32, Ix2>(action, Some([n, a])),
            exact::<f32, Ix2>(next_obs, Some([n, o])),
        ) else {
            return Ok(None);
        };
        if done.len() != n {
            return Ok(None);
        }
        let rows = Rows {
            obs: &obs,
            action: &action,
            reward: &reward,
            next_obs: &next_obs,
            done: &done,
        };
        let (first, end) = insert(&mut g, &rows, step)?;
        let id =
            |v: u64| isize::try_from(v).map_err(|_| PyRuntimeError::new_err(format!("id {v} overflows")));
        PyRange::new(done_py, id(first)?, id(end)?).map(Some)
    }

    /// Draw this update's batches (`progress`: the share of training done, for PER's beta):
    /// a list of dicts of numpy arrays and the loss each batch asks for.
    fn sample<'py>(
        &self,
        py: Python<'py>,
        batch_size: usize,
        progress: f64,
    ) -> PyResult<Vec<Bound<'py, PyDict>>> {
        let (obs_dim, act_dim, drawn) = py.detach(|| -> PyResult<_> {
            let mut g = locked(&self.inner)?;
            let Inner {
                ring, sampler, rng, ..
            } = &mut *g;
            let batches = sampler
                .sample(ring, batch_size, progress, rng)
                .map_err(value_error)?;
            let drawn: Vec<_> = batches
                .into_iter()
                .map(|b| {
                    let mut out = Batch::default();
                    ring.gather(&b.sample.slots, &mut out);
                    (b, out)
                })
                .collect();
            Ok((ring.obs_dim(), ring.act_dim(), drawn))
        })?;
        drawn
            .into_iter()
            .map(|(b, data)| {
                let d = transitions(py, data, b.sample.ids, obs_dim, act_dim)?;
                d.set_item("weight", b.sample.weights.into_pyarray(py))?;
                d.set_item("critic_loss", loss_name(b.critic_loss))?;
                d.set_item("train_actor", b.train_actor)?;
                d.set_item("update_priorities", b.update_priorities)?;
                Ok(d)
            })
            .collect()
    }

    /// The transitions of held ids (a whole-buffer refresh reads them in chunks of `ids()`), as
    /// `sample`'s arrays without weights; an id no longer held is an error naming it.
    fn get<'py>(&self, py: Python<'py>, index: PyReadonlyArray1<u64>) -> PyResult<Bound<'py, PyDict>> {
        let ids = index.as_slice()?.to_vec();
        let (obs_dim, act_dim, data) = py.detach(|| -> PyResult<_> {
            let g = locked(&self.inner)?;
            if let Some(id) = ids.iter().find(|&&id| !g.ring.holds(id)) {
                return Err(PyValueError::new_err(format!(
                    "get: id {id} is not held (the buffer holds ids {}..{})",
                    g.ring.inserted() - g.ring.len() as u64,
                    g.ring.inserted()
                )));
            }
            let slots: Vec<usize> = ids.iter().map(|&id| g.ring.slot_of(id)).collect();
            let mut out = Batch::default();
            g.ring.gather(&slots, &mut out);
            Ok((g.ring.obs_dim(), g.ring.act_dim(), out))
        })?;
        transitions(py, data, ids, obs_dim, act_dim)
    }

    /// PER's, LA3P's feedback: |TD| for sampled ids. Returns how many were applied (ids overwritten
    /// since they were drawn are dropped).
    fn update_priorities(
        &self,
        py: Python<'_>,
        index: PyReadonlyArray1<u64>,
        abs_td: PyReadonlyArray1<f32>,
    ) -> PyResult<usize> {
        let (ids, td) = (index.as_slice()?.to_vec(), abs_td.as_slice()?.to_vec());
        py.detach(|| {
            let mut g = locked(&self.inner)?;
            let Inner { ring, sampler, .. } = &mut *g;
            inserted_ids("update_priorities", ring, &ids)?;
            finite("abs_td", &td)?;
            sampler.update(ring, &ids, &td).map_err(value_error)
        })
    }

    /// DEER's feedback (Eqs. 15-16 then 17): each id's priority from its |TD|, its DoE (Eq. 10,
    /// computed by the trainer from the live critic and the snapshot), the newest change point
    /// (`boundary`: an env step, None before any), the detector's live score and DEER's eps; the
    /// sigmoids read DoE / scale and |TD| / scale after a change point (scale 1: the paper's rule).
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (index, abs_td, doe, boundary, score, eps, scale))]
    fn update_deer_priorities(
        &self,
        py: Python<'_>,
        index: PyReadonlyArray1<u64>,
        abs_td: PyReadonlyArray1<f32>,
        doe: PyReadonlyArray1<f32>,
        boundary: Option<u64>,
        score: f64,
        eps: f64,
        scale: f64,
    ) -> PyResult<usize> {
        let ids = index.as_slice()?.to_vec();
        let (td, doe) = (abs_td.as_slice()?.to_vec(), doe.as_slice()?.to_vec());
        if td.len() != ids.len() || doe.len() != ids.len() {
            return Err(PyValueError::new_err(format!(
                "update_deer_priorities: {} ids, {} abs_td and {} doe values: need one of each per id",
                ids.len(),
                td.len(),
                doe.len()
            )));
        }
        for (name, v) in [("eps", eps), ("scale", scale)] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(PyValueError::new_err(format!(
                    "{name}: {v} must be finite and > 0"
                )));
            }
        }
        if !score.is_finite() {
            return Err(PyValueError::new_err(format!("score: {score} must be finite")));
        }
        finite("abs_td", &td)?;
        finite("doe", &doe)?;
        py.detach(|| {
            let mut g = locked(&self.inner)?;
            let Inner {
                ring, sampler, cfg, ..
            } = &mut *g;
            inserted_ids("update_deer_priorities", ring, &ids)?;
            if let (Some(b), true) = (boundary, !ring.is_empty()) {
                let newest = ring.step_of(ring.inserted() - 1);
                if b > newest + 1 {
                    return Err(PyValueError::new_err(format!(
                        "boundary: {b} is past every inserted step (the newest is {newest}): a change point is at or before the data"
                    )));
                }
            }
            let Some(variant) = Variant::of(cfg.sampler) else {
                return Err(PyValueError::new_err(format!(
                    "update_deer_priorities needs a DEER sampler (deer, deer-no-dw, deer-td-only, deer-doe-only, deer-flat); this buffer's is {}",
                    cfg.sampler.name()
                )));
            };
            let rule = PriorityParams {
                variant,
                boundary,
                s_weight: score_weight(score),
                eps,
                alpha: cfg.per.alpha,
                scale,
            };
            deer_priorities(ring, sampler.as_mut(), &rule, &ids, &td, &doe).map_err(value_error)
        })
    }

    /// Each held slot's leaf over the tree's total, slots [0, len): PER's and DEER's sampling
    /// probabilities (deer-flat: the DEER tree it takes its part masses from); None for the
    /// samplers without one tree.
    fn probabilities<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyArray1<f64>>>> {
        let g = locked(&self.inner)?;
        let Some(p) = g.sampler.priorities_ref() else {
            return Ok(None);
        };
        let tree = p.tree();
        let total = tree.total();
        let v: Vec<f64> = (0..g.ring.len()).map(|s| tree.get(s) / total).collect();
        Ok(Some(v.into_pyarray(py)))
    }

    /// The insertion id held in each slot [0, len).
    fn ids<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<u64>>> {
        let g = locked(&self.inner)?;
        let v: Vec<u64> = (0..g.ring.len()).map(|s| g.ring.id_at(s)).collect();
        Ok(v.into_pyarray(py))
    }

    fn __len__(&self) -> PyResult<usize> {
        Ok(locked(&self.inner)?.ring.len())
    }

    #[getter]
    fn inserted(&self) -> PyResult<u64> {
        Ok(locked(&self.inner)?.ring.inserted())
    }

    #[getter]
    fn obs_dim(&self) -> PyResult<usize> {
        Ok(locked(&self.inner)?.ring.obs_dim())
    }

    #[getter]
    fn act_dim(&self) -> PyResult<usize> {
        Ok(locked(&self.inner)?.ring.act_dim())
    }

    #[getter]
    fn sampler(&self) -> PyResult<&'static str> {
        Ok(locked(&self.inner)?.cfg.sampler.name())
    }

    /// The `[replay]` settings in force, as JSON.
    #[getter]
    fn config(&self) -> PyResult<String> {
        serde_json::to_string(&locked(&self.inner)?.cfg).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    /// The whole state (settings, ring, sampler, random stream) in deer's checksummed checkpoint
    /// format: loading it resumes the draws exactly.
    fn state_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let w = locked(&self.inner)?.save().map_err(value_error)?;
        Ok(PyBytes::new(py, &w.to_bytes()))
    }

    /// Load a state of a buffer with this one's settings and dims (strict, as PyTorch's
    /// `load_state_dict`): a state of another buffer is refused naming what differs; `from_state`
    /// takes a state's own settings.
    fn load_state_dict(&self, state: &[u8]) -> PyResult<()> {
        let r = Reader::from_bytes("replay state", state).map_err(value_error)?;
        let loaded = Inner::load(&r).map_err(value_error)?;
        let mut g = locked(&self.inner)?;
        let mut diff = differences(&g.cfg, &loaded.cfg);
        for (name, here, there) in [
            ("obs_dim", g.ring.obs_dim(), loaded.ring.obs_dim()),
            ("act_dim", g.ring.act_dim(), loaded.ring.act_dim()),
        ] {
            if here != there {
                diff.push_str(&format!(
                    "{}{name}: {here} here, {there} in the state",
                    if diff.is_empty() { "" } else { "; " }
                ));
            }
        }
        if !diff.is_empty() {
            return Err(PyValueError::new_err(format!(
                "load_state_dict: the state is of another buffer ({diff}); ReplayBuffer.from_state_dict(state) makes a buffer with its settings"
            )));
        }
        *g = loaded;
        Ok(())
    }

    /// A buffer with a state's own settings, dims and contents.
    #[staticmethod]
    fn from_state(state: &[u8]) -> PyResult<PyReplay> {
        let r = Reader::from_bytes("replay state", state).map_err(value_error)?;
        Ok(PyReplay {
            inner: Mutex::new(Inner::load(&r).map_err(value_error)?),
        })
    }

    /// Write the state to `path` atomically (the previous file kept as `path.prev`).
    fn save(&self, path: std::path::PathBuf) -> PyResult<u64> {
        let w = locked(&self.inner)?.save().map_err(value_error)?;
        w.save(&path).map_err(value_error)
    }

    #[staticmethod]
    fn load(path: std::path::PathBuf) -> PyResult<PyReplay> {
        let r = Reader::open(&path).map_err(value_error)?;
        Ok(PyReplay {
            inner: Mutex::new(Inner::load(&r).map_err(value_error)?),
        })
    }
}

/// Gathered transitions and their ids as a dict of numpy arrays (the vectors handed over, not copied):
/// what `sample` and `get` return.
fn transitions(
    py: Python<'_>,
    data: Batch,
    ids: Vec<u64>,
    obs_dim: usize,
    act_dim: usize,
) -> PyResult<Bound<'_, PyDict>> {
    let n = ids.len();
    // each 2-D array made with its shape (a reshape would be a second array object over it)
    let rows = |v: Vec<f32>, width: usize| {
        numpy::ndarray::Array2::from_shape_vec((n, width), v)
            .map(|a| a.into_pyarray(py))
            .map_err(|e| PyRuntimeError::new_err(format!("gathered batch: {e}")))
    };
    let d = PyDict::new(py);
    d.set_item("obs", rows(data.obs, obs_dim)?)?;
    d.set_item("action", rows(data.action, act_dim)?)?;
    d.set_item("reward", data.reward.into_pyarray(py))?;
    d.set_item("next_obs", rows(data.next_obs, obs_dim)?)?;
    d.set_item("done", data.done.into_pyarray(py))?;
    d.set_item("index", ids.into_pyarray(py))?;
    Ok(d)
}

/// Set DEER's priorities of the held ids from their |TD| and DoE (the rule the trainer applies after
/// each update), and hand the boundary to a sampler that samples by it (the mechanism control).
fn deer_priorities(
    ring: &Ring,
    sampler: &mut dyn Sampler,
    rule: &PriorityParams,
    ids: &[u64],
    td: &[f32],
    doe: &[f32],
) -> anyhow::Result<usize> {
    let p: Vec<f64> = ids
        .iter()
        .zip(td.iter().zip(doe))
        .map(|(&id, (&t, &d))| {
            let at = if ring.holds(id) { ring.step_of(id) } else { 0 };
            rule.priority(at, d as f64, t as f64)
        })
        .collect();
    if let Some(i) = p.iter().position(|x| !x.is_finite()) {
        anyhow::bail!(
            "priority of id {} is {} (abs_td {}, doe {})",
            ids[i],
            p[i],
            td[i],
            doe[i]
        );
    }
    let prio = sampler
        .priorities()
        .ok_or_else(|| anyhow::anyhow!("this sampler keeps no priorities"))?;
    prio.set_boundary(rule.boundary);
    prio.set_priorities(ring, ids, &p)
}

/// DEER's reward-stream change detector (Section 4.1 of the paper), usable on its own.
#[pyclass(module = "deer_replay._core", name = "ChangeDetector")]
struct PyDetector {
    inner: Mutex<Detector>,
}

#[pymethods]
impl PyDetector {
    /// `config`: the `[replay.deer.detector]` table as JSON.
    #[new]
    fn new(config: &str, seed: u64) -> PyResult<PyDetector> {
        let cfg: DetectorConfig = serde_json::from_str(config)
            .map_err(|e| PyValueError::new_err(format!("detector settings: {e}")))?;
        cfg.validate("").map_err(value_error)?;
        cfg.check_memory("").map_err(value_error)?;
        let d = Detector::new(&cfg, seed).map_err(value_error)?;
        Ok(PyDetector { inner: Mutex::new(d) })
    }

    /// Push rewards in stream order; returns each score computed, as (t, score, change_at), with
    /// change_at the declared change point's stream index (None when none was declared).
    fn push(&self, py: Python<'_>, rewards: PyReadonlyArray1<f64>) -> PyResult<Vec<(u64, f64, Option<u64>)>> {
        let r = rewards.as_slice()?.to_vec();
        py.detach(|| {
            let mut d = self.guard()?;
            Ok(r.iter()
                .filter_map(|&x| d.push(x))
                .map(|p| (p.t, p.score, p.change_at))
                .collect())
        })
    }

    /// The latest score (0 before the first).
    #[getter]
    fn last_score(&self) -> PyResult<f64> {
        Ok(self.guard()?.last_score())
    }

    /// Rewards pushed so far.
    fn __len__(&self) -> PyResult<usize> {
        Ok(self.guard()?.len() as usize)
    }

    /// The detector's settings in force, as JSON.
    #[getter]
    fn config(&self) -> PyResult<String> {
        serde_json::to_string(self.guard()?.config()).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    /// Its whole state (recent rewards, arming, random stream) as JSON: loading it continues the
    /// stream exactly.
    fn state_dict(&self) -> PyResult<String> {
        serde_json::to_string(&*self.guard()?).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    /// Load a state of a detector with this one's settings (strict, as PyTorch's
    /// `load_state_dict`), checked as the constructor checks its settings; `from_state` takes a
    /// state's own settings.
    fn load_state_dict(&self, state: &str) -> PyResult<()> {
        let d = checked_state(state)?;
        let mut g = self.guard()?;
        let diff = differences(g.config(), d.config());
        if !diff.is_empty() {
            return Err(PyValueError::new_err(format!(
                "load_state_dict: the state is of another detector ({diff}); ChangeDetector.from_state_dict(state) makes one with its settings"
            )));
        }
        *g = d;
        Ok(())
    }

    /// A detector with a state's own settings, checked as the constructor checks them.
    #[staticmethod]
    fn from_state(state: &str) -> PyResult<PyDetector> {
        Ok(PyDetector {
            inner: Mutex::new(checked_state(state)?),
        })
    }
}

/// A detector's state from its JSON, its settings and contents checked (`Detector::check_state`).
fn checked_state(state: &str) -> PyResult<Detector> {
    let d: Detector =
        serde_json::from_str(state).map_err(|e| PyValueError::new_err(format!("detector state: {e}")))?;
    d.check_state("")
        .map_err(|e| PyValueError::new_err(format!("detector state: {e:#}")))?;
    Ok(d)
}

impl PyDetector {
    fn guard(&self) -> PyResult<MutexGuard<'_, Detector>> {
        lock(&self.inner, "detector")
    }
}

/// The sampler names and the detector's defaults, for the Python package's checks and docs.
#[pyfunction]
fn sampler_names() -> Vec<&'static str> {
    replay::SamplerKind::ALL.iter().map(|k| k.name()).collect()
}

#[pyfunction]
fn default_detector_config() -> PyResult<String> {
    serde_json::to_string(&DetectorConfig::default()).map_err(|e| PyRuntimeError::new_err(e.to_string()))
}

#[pyfunction]
fn default_replay_config() -> PyResult<String> {
    serde_json::to_string(&ReplayConfig::default()).map_err(|e| PyRuntimeError::new_err(e.to_string()))
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<PyReplay>()?;
    m.add_class::<PyDetector>()?;
    m.add_function(wrap_pyfunction!(sampler_names, m)?)?;
    m.add_function(wrap_pyfunction!(default_detector_config, m)?)?;
    m.add_function(wrap_pyfunction!(default_replay_config, m)?)?;
    Ok(())
}
