//! The replay ring: transitions as a struct of contiguous f32 arrays (plus the tags DEER needs).
//!
//! Every transition has an insertion id (0, 1, 2, ... over the buffer's life); it lives in slot
//! `id % capacity` until `capacity` newer ones arrive. Samples carry ids, so a priority computed for a
//! transition that has since been overwritten is recognised and dropped.

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    pub obs: Vec<f32>,
    pub action: Vec<f32>,
    pub reward: Vec<f32>,
    pub next_obs: Vec<f32>,
    /// Terminated (not truncated): a truncated transition still bootstraps from next_obs.
    pub terminated: Vec<u8>,
    /// Global env step at insertion.
    pub step: Vec<u64>,
    /// Physics phase the transition was simulated under.
    pub phase: Vec<u32>,
    /// Which env copy produced it.
    pub env_id: Vec<u32>,
    /// Transitions inserted over the buffer's life (the next insertion id).
    inserted: u64,
}

impl ReplayBuffer {
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize) -> Result<ReplayBuffer> {
        if capacity == 0 {
            bail!("replay.capacity must be at least 1");
        }
        let wide = |k: usize| {
            capacity
                .checked_mul(k)
                .ok_or_else(|| anyhow::anyhow!("replay.capacity = {capacity} is too large"))
        };
        let (o, a) = (wide(obs_dim)?, wide(act_dim)?);
        Ok(ReplayBuffer {
            capacity,
            obs_dim,
            act_dim,
            obs: crate::mem::zeroed(o)?,
            action: crate::mem::zeroed(a)?,
            reward: crate::mem::zeroed(capacity)?,
            next_obs: crate::mem::zeroed(o)?,
            terminated: crate::mem::zeroed(capacity)?,
            step: crate::mem::zeroed(capacity)?,
            phase: crate::mem::zeroed(capacity)?,
            env_id: crate::mem::zeroed(capacity)?,
            inserted: 0,
        })
    }

    /// The held transitions as plain arrays (slots [0, len)), for priority refreshes.
    pub fn transitions(&self) -> Transitions<'_> {
        let (n, o, a) = (self.len(), self.obs_dim, self.act_dim);
        let slots: Vec<usize> = (0..n).collect();
        Transitions {
            ids: if n == 0 { Vec::new() } else { self.ids_of(&slots) },
            obs: &self.obs[..n * o],
            action: &self.action[..n * a],
            reward: &self.reward[..n],
            next_obs: &self.next_obs[..n * o],
            terminated: &self.terminated[..n],
            step: &self.step[..n],
            obs_dim: o,
            act_dim: a,
        }
    }

    /// Store every array and the insertion count under `prefix` (checkpoints).
    pub fn save(&self, w: &mut crate::checkpoint::Writer, prefix: &str) {
        let n = self.len();
        let (o, a) = (self.obs_dim, self.act_dim);
        w.array(&format!("{prefix}.obs"), &self.obs[..n * o]);
        w.array(&format!("{prefix}.action"), &self.action[..n * a]);
        w.array(&format!("{prefix}.reward"), &self.reward[..n]);
        w.array(&format!("{prefix}.next_obs"), &self.next_obs[..n * o]);
        w.array(&format!("{prefix}.terminated"), &self.terminated[..n]);
        w.array(&format!("{prefix}.step"), &self.step[..n]);
        w.array(&format!("{prefix}.phase"), &self.phase[..n]);
        w.array(&format!("{prefix}.env_id"), &self.env_id[..n]);
        w.array(&format!("{prefix}.inserted"), &[self.inserted]);
    }

    /// Restore what `save` stored into a buffer of the same shape.
    pub fn load(&mut self, r: &crate::checkpoint::Reader, prefix: &str) -> Result<()> {
        [self.inserted] = r.fixed(&format!("{prefix}.inserted"))?;
        let n = self.len();
        let (o, a) = (self.obs_dim, self.act_dim);
        r.array_into(&format!("{prefix}.obs"), &mut self.obs[..n * o])?;
        r.array_into(&format!("{prefix}.action"), &mut self.action[..n * a])?;
        r.array_into(&format!("{prefix}.reward"), &mut self.reward[..n])?;
        r.array_into(&format!("{prefix}.next_obs"), &mut self.next_obs[..n * o])?;
        r.array_into(&format!("{prefix}.terminated"), &mut self.terminated[..n])?;
        r.array_into(&format!("{prefix}.step"), &mut self.step[..n])?;
        r.array_into(&format!("{prefix}.phase"), &mut self.phase[..n])?;
        r.array_into(&format!("{prefix}.env_id"), &mut self.env_id[..n])?;
        Ok(())
    }

    /// Bytes the arrays need for `capacity` transitions (what `new` allocates).
    pub fn bytes_for(capacity: usize, obs_dim: usize, act_dim: usize) -> usize {
        capacity.saturating_mul(4 * (2 * obs_dim + act_dim + 1) + 1 + 8 + 4 + 4)
    }
    pub fn memory_bytes(&self) -> usize {
        ReplayBuffer::bytes_for(self.capacity, self.obs_dim, self.act_dim)
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }
    /// Transitions held now.
    pub fn len(&self) -> usize {
        self.inserted.min(self.capacity as u64) as usize
    }
    pub fn is_empty(&self) -> bool {
        self.inserted == 0
    }
    /// Insertions so far (also the id the next one gets).
    pub fn inserted(&self) -> u64 {
        self.inserted
    }
    pub fn slot_of(&self, id: u64) -> usize {
        (id % self.capacity as u64) as usize
    }
    /// The id held by `slot` now (slots >= len hold none).
    pub fn id_at(&self, slot: usize) -> u64 {
        self.ids_of(&[slot])[0]
    }
    /// `id_at` for many slots (one division for the whole batch).
    pub(crate) fn ids_of(&self, slots: &[usize]) -> Vec<u64> {
        let cap = self.capacity as u64;
        let last = self.inserted - 1;
        let last_slot = last % cap;
        slots
            .iter()
            .map(|&s| {
                let s = s as u64;
                // how far back from the newest insertion this slot was written
                let back = if s <= last_slot {
                    last_slot - s
                } else {
                    last_slot + cap - s
                };
                last - back
            })
            .collect()
    }
    /// The env step transition `id` was inserted at (DEER's pre/post-change split); `id` must be held.
    pub fn step_of(&self, id: u64) -> u64 {
        self.step[self.slot_of(id)]
    }

    /// Whether transition `id` is still in the buffer (inserted and not overwritten).
    pub fn holds(&self, id: u64) -> bool {
        id < self.inserted && self.inserted - id <= self.capacity as u64
    }

    /// Insert a batch of transitions (copy-major arrays, as the vector env produces them); returns
    /// the ids given to them. Bad widths are an error before anything is written.
    #[allow(clippy::too_many_arguments)]
    pub fn push_batch(
        &mut self,
        obs: &[f32],
        action: &[f32],
        reward: &[f32],
        next_obs: &[f32],
        terminated: &[bool],
        phase: &[u32],
        global_step: u64,
    ) -> Result<std::ops::Range<u64>> {
        let n = reward.len();
        let (o, a) = (self.obs_dim, self.act_dim);
        if obs.len() != n * o
            || next_obs.len() != n * o
            || action.len() != n * a
            || terminated.len() != n
            || phase.len() != n
        {
            bail!(
                "push_batch: {n} rewards need {} obs, {} actions, {n} flags and phases; got {}, {}, {}, {}, {}",
                n * o,
                n * a,
                obs.len(),
                action.len(),
                next_obs.len(),
                terminated.len(),
                phase.len()
            );
        }
        let first = self.inserted;
        // consecutive ids fill consecutive slots: copy each run up to the ring's end whole
        let mut i = 0;
        while i < n {
            let s = self.slot_of(self.inserted);
            let run = (n - i).min(self.capacity - s);
            let (to, from) = (s..s + run, i..i + run);
            let rows = |w: usize| (s * w..(s + run) * w, i * w..(i + run) * w);
            let ((so, ro), (sa, ra)) = (rows(o), rows(a));
            self.obs[so.clone()].copy_from_slice(&obs[ro.clone()]);
            self.next_obs[so].copy_from_slice(&next_obs[ro]);
            self.action[sa].copy_from_slice(&action[ra]);
            self.reward[to.clone()].copy_from_slice(&reward[from.clone()]);
            self.phase[to.clone()].copy_from_slice(&phase[from.clone()]);
            self.step[to.clone()].fill(global_step);
            for (k, t) in from.zip(to) {
                self.terminated[t] = terminated[k] as u8;
                self.env_id[t] = k as u32;
            }
            self.inserted += run as u64;
            i += run;
        }
        Ok(first..self.inserted)
    }

    /// Copy the sampled slots' fields into contiguous batch arrays (every row's cache lines asked
    /// for first: the rows are unrelated, so their misses overlap instead of queueing row by row).
    pub fn gather(&self, slots: &[usize], out: &mut Batch) {
        let (o, a) = (self.obs_dim, self.act_dim);
        for &s in slots {
            crate::mem::prefetch(&self.obs, s * o, o);
            crate::mem::prefetch(&self.next_obs, s * o, o);
            crate::mem::prefetch(&self.action, s * a, a);
            crate::mem::prefetch(&self.reward, s, 1);
            crate::mem::prefetch(&self.terminated, s, 1);
        }
        out.clear();
        for &s in slots {
            out.obs.extend_from_slice(&self.obs[s * o..(s + 1) * o]);
            out.next_obs.extend_from_slice(&self.next_obs[s * o..(s + 1) * o]);
            out.action.extend_from_slice(&self.action[s * a..(s + 1) * a]);
            out.reward.push(self.reward[s]);
            out.done.push(self.terminated[s] as f32);
        }
    }
}

/// The transitions of slots [0, len) as plain arrays (what a priority refresh reads, on the CPU
/// and, mirrored, on a GPU), with each slot's insertion id.
#[derive(Clone, Debug)]
pub struct Transitions<'a> {
    pub obs: &'a [f32],
    pub action: &'a [f32],
    pub reward: &'a [f32],
    pub next_obs: &'a [f32],
    pub terminated: &'a [u8],
    /// Global env step at insertion (DEER's pre/post-change split).
    pub step: &'a [u64],
    pub ids: Vec<u64>,
    pub obs_dim: usize,
    pub act_dim: usize,
}

impl<'a> Transitions<'a> {
    pub fn len(&self) -> usize {
        self.reward.len()
    }
    /// The first `k` transitions (all of them if there are fewer).
    pub fn head(&self, k: usize) -> Transitions<'a> {
        let (k, od, ad) = (k.min(self.len()), self.obs_dim, self.act_dim);
        Transitions {
            obs: &self.obs[..k * od],
            action: &self.action[..k * ad],
            reward: &self.reward[..k],
            next_obs: &self.next_obs[..k * od],
            terminated: &self.terminated[..k],
            step: &self.step[..k],
            ids: self.ids[..k.min(self.ids.len())].to_vec(),
            obs_dim: od,
            act_dim: ad,
        }
    }
    pub fn is_empty(&self) -> bool {
        self.reward.is_empty()
    }
}

/// A gathered training batch (row-major, one row per sampled transition).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Batch {
    pub obs: Vec<f32>,
    pub action: Vec<f32>,
    pub reward: Vec<f32>,
    pub next_obs: Vec<f32>,
    /// 1.0 where the transition terminated (no bootstrap), else 0.0.
    pub done: Vec<f32>,
}

impl Batch {
    pub fn clear(&mut self) {
        self.obs.clear();
        self.action.clear();
        self.reward.clear();
        self.next_obs.clear();
        self.done.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn push(b: &mut ReplayBuffer, r: f32) -> u64 {
        b.push_batch(&[r, r], &[r], &[r], &[r + 1.0, r + 1.0], &[false], &[0], 0)
            .unwrap()
            .start
    }

    /// A batch pushed whole (it wraps the ring mid-batch, or is longer than the ring) leaves the
    /// ring as the same rows pushed one at a time do, every field and id alike.
    #[test]
    fn a_batch_that_wraps_is_its_rows_pushed_one_by_one() {
        let (o, a) = (3, 2);
        type Row = (Vec<f32>, Vec<f32>, f32, Vec<f32>, bool, u32);
        let row = |k: usize| -> Row {
            let v = k as f32;
            (
                vec![v, v + 0.1, v + 0.2],
                vec![-v, -v - 0.5],
                v * 10.0,
                vec![v + 1.0, v + 1.1, v + 1.2],
                k.is_multiple_of(3),
                k as u32 % 4,
            )
        };
        for (before, n) in [(3, 4), (0, 12), (4, 1), (2, 5)] {
            let (mut whole, mut single) = (
                ReplayBuffer::new(5, o, a).unwrap(),
                ReplayBuffer::new(5, o, a).unwrap(),
            );
            for k in 0..before {
                let (ob, ac, r, no, d, p) = row(k);
                for b in [&mut whole, &mut single] {
                    b.push_batch(&ob, &ac, &[r], &no, &[d], &[p], 7).unwrap();
                }
            }
            let rows: Vec<_> = (before..before + n).map(row).collect();
            let cat = |f: &dyn Fn(&Row) -> Vec<f32>| rows.iter().flat_map(f).collect::<Vec<f32>>();
            let ids = whole
                .push_batch(
                    &cat(&|r| r.0.clone()),
                    &cat(&|r| r.1.clone()),
                    &cat(&|r| vec![r.2]),
                    &cat(&|r| r.3.clone()),
                    &rows.iter().map(|r| r.4).collect::<Vec<_>>(),
                    &rows.iter().map(|r| r.5).collect::<Vec<_>>(),
                    9,
                )
                .unwrap();
            assert_eq!(ids, before as u64..(before + n) as u64);
            for (k, r) in rows.iter().enumerate() {
                let mut one = single.clone();
                one.push_batch(&r.0, &r.1, &[r.2], &r.3, &[r.4], &[r.5], 9)
                    .unwrap();
                // the batch's k-th row was its env copy k
                let s = one.slot_of(one.inserted() - 1);
                one.env_id[s] = k as u32;
                single = one;
            }
            assert_eq!(
                (&whole.obs, &whole.action, &whole.reward, &whole.next_obs),
                (&single.obs, &single.action, &single.reward, &single.next_obs),
                "before {before}, n {n}"
            );
            assert_eq!(
                (
                    &whole.terminated,
                    &whole.step,
                    &whole.phase,
                    &whole.env_id,
                    whole.inserted()
                ),
                (
                    &single.terminated,
                    &single.step,
                    &single.phase,
                    &single.env_id,
                    single.inserted()
                ),
                "before {before}, n {n}"
            );
        }
    }

    #[test]
    fn wraps_and_tracks_ids() {
        let mut b = ReplayBuffer::new(3, 2, 1).unwrap();
        assert!(b.is_empty());
        for i in 0..5 {
            assert_eq!(push(&mut b, i as f32), i);
        }
        assert_eq!(b.len(), 3);
        // slots hold ids 3, 4, 2
        assert_eq!((b.id_at(0), b.id_at(1), b.id_at(2)), (3, 4, 2));
        assert_eq!(b.reward, vec![3.0, 4.0, 2.0]);
        assert_eq!(&b.next_obs[2..4], &[5.0, 5.0]);
        assert!(!b.holds(1) && b.holds(2) && b.holds(4) && !b.holds(5));
    }

    #[test]
    fn memory_is_what_the_arrays_need() {
        let b = ReplayBuffer::new(1000, 27, 8).unwrap();
        let arrays = 4 * (b.obs.len() + b.next_obs.len() + b.action.len() + b.reward.len())
            + b.terminated.len()
            + 8 * b.step.len()
            + 4 * (b.phase.len() + b.env_id.len());
        assert_eq!(b.memory_bytes(), arrays);
        assert_eq!(ReplayBuffer::bytes_for(1_000_000, 27, 8), 269_000_000);
    }

    #[test]
    fn gather_copies_rows() {
        let mut b = ReplayBuffer::new(3, 2, 1).unwrap();
        for i in 0..3 {
            push(&mut b, i as f32);
        }
        let mut out = Batch::default();
        b.gather(&[2, 0], &mut out);
        assert_eq!(out.obs, vec![2.0, 2.0, 0.0, 0.0]);
        assert_eq!(out.next_obs, vec![3.0, 3.0, 1.0, 1.0]);
        assert_eq!(
            (out.action.clone(), out.reward.clone(), out.done.clone()),
            (vec![2.0, 0.0], vec![2.0, 0.0], vec![0.0, 0.0])
        );
    }

    #[test]
    fn bad_widths_write_nothing() {
        let mut b = ReplayBuffer::new(3, 2, 1).unwrap();
        assert!(
            b.push_batch(&[0.0], &[0.0], &[0.0], &[0.0, 0.0], &[false], &[0], 0)
                .is_err()
        );
        assert_eq!(b.inserted(), 0);
    }
}
