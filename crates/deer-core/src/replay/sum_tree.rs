//! An exact sum tree over non-negative priorities, with min and max alongside.
//!
//! Sums are f64 and every parent is recomputed from its children (never updated by deltas), so each
//! node is exactly the (sequentially rounded) sum of its children and no drift accumulates (float32
//! trees updated by deltas drift: reported against several public replay libraries). The descent never enters a zero-sum child, so a zero-priority leaf is
//! never sampled whatever updates came before.
//!
//! The tree is 8-ary: a node's eight children are one 64-byte cache line, so 1M leaves need 7
//! levels, and everything above the leaves (about 1/7 of them) stays in cache. Batched operations
//! walk the batch level by level, so the batch's leaf-line misses overlap.

use anyhow::{Context, Result, bail};

/// Children per node.
const B: usize = 8;

#[derive(Clone, Debug)]
pub struct SumTree {
    capacity: usize,
    /// `sum[0]` are the leaves (padded with zeros to a multiple of B); `sum[k][j]` is the sum of
    /// `sum[k - 1][B j .. B j + B]`; the last level has one node, the root.
    sum: Vec<Vec<f64>>,
    /// `minmax[k][j]` = (min over used leaves, max) under `sum[k][j]`, for k >= 1 (index k - 1).
    minmax: Vec<Vec<[f64; 2]>>,
    /// Leaves [0, used) count towards the minimum (the filled part of the buffer).
    used: usize,
}

/// Check that every priority is finite and >= 0, naming the first bad one.
pub(crate) fn check_priorities(p: &[f64]) -> Result<()> {
    if let Some(i) = p.iter().position(|x| !x.is_finite() || *x < 0.0) {
        bail!("priority {i} is {}: priorities must be finite and >= 0", p[i]);
    }
    Ok(())
}

/// Node j over the leaves `leaf[B j .. B j + B]`: (sum, [min over used leaves, max]).
#[inline(always)]
fn node_over_leaves(leaf: &[f64], j: usize, used: usize) -> (f64, [f64; 2]) {
    let ch = &leaf[B * j..B * j + B];
    let (mut s, mut lo, mut hi) = (0.0, f64::INFINITY, 0.0f64);
    for (i, &x) in ch.iter().enumerate() {
        s += x;
        if B * j + i < used {
            lo = lo.min(x);
        }
        hi = hi.max(x);
    }
    (s, [lo, hi])
}

/// Node j over internal children: (sum, [min, max]).
#[inline(always)]
fn node_over_nodes(sum: &[f64], mm: &[[f64; 2]], j: usize) -> (f64, [f64; 2]) {
    let (mut s, mut lo, mut hi) = (0.0, f64::INFINITY, 0.0f64);
    for i in B * j..B * j + B {
        s += sum[i];
        lo = lo.min(mm[i][0]);
        hi = hi.max(mm[i][1]);
    }
    (s, [lo, hi])
}

/// Hint the CPU to fetch `p` into cache (a no-op off x86-64).
#[inline(always)]
fn prefetch<T>(p: *const T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: prefetching never faults, whatever the address.
    unsafe {
        std::arch::x86_64::_mm_prefetch(p as *const i8, std::arch::x86_64::_MM_HINT_T0)
    };
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

/// Among the B children sums, the last one with mass whose preceding prefix is <= u: the child
/// holding u (or, where u is at or past the total by rounding, the last child with mass). Returns
/// (child, u minus the mass before it). Sequential sums, as the parent's, so u < parent implies a hit.
#[inline(always)]
fn pick(ch: &[f64], u: f64) -> (usize, f64) {
    let (mut c, mut rest, mut acc) = (0, u, 0.0);
    for (i, &x) in ch.iter().enumerate() {
        let take = x > 0.0 && acc <= u;
        c = if take { i } else { c };
        rest = if take { u - acc } else { rest };
        acc += x;
    }
    (c, rest)
}

impl SumTree {
    pub fn new(capacity: usize) -> Result<SumTree> {
        if capacity == 0 {
            bail!("sum tree capacity must be at least 1");
        }
        let mut sum = vec![crate::mem::zeroed::<f64>(capacity.div_ceil(B) * B)?];
        let mut minmax = Vec::new();
        loop {
            let nodes = sum.last().unwrap().len() / B;
            let padded = if nodes == 1 { 1 } else { nodes.div_ceil(B) * B };
            sum.push(crate::mem::zeroed(padded)?);
            let mut mm = Vec::new();
            mm.try_reserve_exact(padded)
                .map_err(|_| anyhow::anyhow!("out of memory: a sum tree of {capacity} leaves"))?;
            mm.resize(padded, [f64::INFINITY, 0.0]);
            minmax.push(mm);
            if padded == 1 {
                break;
            }
        }
        Ok(SumTree {
            capacity,
            sum,
            minmax,
            used: 0,
        })
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }
    pub fn total(&self) -> f64 {
        self.sum.last().unwrap()[0]
    }
    /// The smallest priority among the used leaves (+inf when none is used).
    pub fn min(&self) -> f64 {
        self.minmax.last().unwrap()[0][0]
    }
    pub fn max(&self) -> f64 {
        self.minmax.last().unwrap()[0][1]
    }
    pub fn get(&self, index: usize) -> f64 {
        self.sum[0][index]
    }
    pub fn used(&self) -> usize {
        self.used
    }
    /// Bytes a tree of `capacity` leaves holds (what `new` allocates, about 8 * 1.3 B per leaf).
    pub fn bytes_for(capacity: usize) -> u64 {
        let leaves = capacity.div_ceil(B) * B;
        (leaves as u64).saturating_mul(8) + (leaves as u64 / (B as u64 - 1) + 2) * 24
    }

    /// Bytes held by all levels.
    pub fn memory_bytes(&self) -> usize {
        self.sum.iter().map(|l| l.len() * 8).sum::<usize>()
            + self.minmax.iter().map(|l| l.len() * 16).sum::<usize>()
    }

    /// Store the leaves and the used count (the inner levels are rebuilt on load, exactly: every
    /// node is a function of its children).
    pub fn save(&self, w: &mut crate::checkpoint::Writer, prefix: &str) {
        w.array(&format!("{prefix}.leaves"), &self.sum[0][..self.capacity]);
        w.array(&format!("{prefix}.used"), &[self.used as u64]);
    }

    pub fn load(&mut self, r: &crate::checkpoint::Reader, prefix: &str) -> Result<()> {
        let leaves = r.array::<f64>(&format!("{prefix}.leaves"))?;
        let [used] = r.fixed::<u64, 1>(&format!("{prefix}.used"))?;
        if leaves.len() != self.capacity {
            bail!(
                "{prefix}: the stored tree has {} leaves, this run's has {}",
                leaves.len(),
                self.capacity
            );
        }
        if used as usize > self.capacity {
            bail!(
                "{prefix}.used = {used}: more leaves in use than the tree's capacity {}",
                self.capacity
            );
        }
        check_priorities(&leaves).with_context(|| format!("{prefix}.leaves"))?;
        self.used = used as usize;
        self.rebuild(&leaves)
    }

    /// Mark leaves [0, used) as holding data (they enter the minimum even at priority 0).
    pub fn set_used(&mut self, used: usize) {
        assert!(used <= self.capacity);
        if used == self.used {
            return;
        }
        let (lo, hi) = (self.used.min(used), self.used.max(used));
        self.used = used;
        let idx: Vec<usize> = (lo..hi).step_by(B).chain(std::iter::once(hi - 1)).collect();
        self.fix_parents(&idx);
    }

    /// Recompute level k's node j from level k - 1.
    #[inline(always)]
    fn pull(&mut self, k: usize, j: usize) {
        let (s, m) = if k == 1 {
            node_over_leaves(&self.sum[0], j, self.used)
        } else {
            node_over_nodes(&self.sum[k - 1], &self.minmax[k - 2], j)
        };
        self.sum[k][j] = s;
        self.minmax[k - 1][j] = m;
    }

    /// Recompute every ancestor of the given leaves, level by level, each parent once.
    fn fix_parents(&mut self, leaves: &[usize]) {
        let mut nodes: Vec<usize> = leaves.iter().map(|&i| i / B).collect();
        nodes.sort_unstable();
        nodes.dedup();
        for k in 1..self.sum.len() {
            for &j in &nodes {
                self.pull(k, j);
            }
            for j in nodes.iter_mut() {
                *j /= B;
            }
            nodes.dedup();
        }
    }

    /// Set leaves `indices[j]` to `priorities[j]` (later entries win on repeats), all or nothing.
    pub fn set_batch(&mut self, indices: &[usize], priorities: &[f64]) -> Result<()> {
        if indices.len() != priorities.len() {
            bail!("{} indices but {} priorities", indices.len(), priorities.len());
        }
        check_priorities(priorities)?;
        if let Some(&k) = indices.iter().find(|&&k| k >= self.capacity) {
            bail!("index {k} is out of range for capacity {}", self.capacity);
        }
        for (&k, &p) in indices.iter().zip(priorities) {
            self.sum[0][k] = p;
        }
        if !indices.is_empty() {
            self.fix_parents(indices);
        }
        Ok(())
    }

    pub fn set(&mut self, index: usize, priority: f64) -> Result<()> {
        self.set_batch(&[index], &[priority])
    }

    /// Replace every leaf from `priorities` (length <= capacity; the rest become 0), in O(n); the
    /// level over the leaves (7/8 of the work) is built in two halves on two threads.
    pub fn rebuild(&mut self, priorities: &[f64]) -> Result<()> {
        if priorities.len() > self.capacity {
            bail!("{} priorities for capacity {}", priorities.len(), self.capacity);
        }
        check_priorities(priorities)?;
        let used = self.used;
        let (leaves, upper) = self.sum.split_at_mut(1);
        let leaf = &mut leaves[0];
        leaf[..priorities.len()].copy_from_slice(priorities);
        leaf[priorities.len()..].fill(0.0);
        let leaf = &leaves[0];
        let (s1, m1) = (&mut upper[0], &mut self.minmax[0]);
        let n1 = leaf.len() / B;
        let build = |s: &mut [f64], m: &mut [[f64; 2]], first: usize| {
            for (i, (s, m)) in s.iter_mut().zip(m.iter_mut()).enumerate() {
                (*s, *m) = node_over_leaves(leaf, first + i, used);
            }
        };
        if n1 >= 1 << 12 {
            let h = n1 / 2;
            let (sa, sb) = s1[..n1].split_at_mut(h);
            let (ma, mb) = m1[..n1].split_at_mut(h);
            rayon::join(|| build(sa, ma, 0), || build(sb, mb, h));
        } else {
            build(&mut s1[..n1], &mut m1[..n1], 0);
        }
        for k in 2..self.sum.len() {
            for j in 0..self.sum[k].len() {
                if B * j < self.sum[k - 1].len() {
                    self.pull(k, j);
                }
            }
        }
        Ok(())
    }

    /// The sum of leaves [0, i) (i <= capacity) from the nodes over them: O(B log n).
    pub fn prefix(&self, i: usize) -> f64 {
        assert!(
            i <= self.capacity,
            "prefix({i}) of a tree of {} leaves",
            self.capacity
        );
        let mut acc = 0.0;
        let mut j = i;
        for level in &self.sum[..self.sum.len() - 1] {
            acc += level[j / B * B..j].iter().sum::<f64>();
            j /= B;
        }
        acc
    }

    /// The leaf where the running sum first exceeds `u` (u is clamped into [0, total)). Never a leaf
    /// of priority 0 unless the whole tree is 0.
    pub fn find(&self, u: f64) -> usize {
        let mut out = [0usize];
        self.find_batch(&[u], &mut out);
        out[0]
    }

    /// `find` for a whole batch, one level at a time, prefetching each element's next child line.
    pub fn find_batch(&self, us: &[f64], out: &mut [usize]) {
        assert_eq!(us.len(), out.len());
        let mut u: Vec<f64> = us.iter().map(|&x| x.max(0.0)).collect();
        out.fill(0);
        for k in (0..self.sum.len() - 1).rev() {
            let level = &self.sum[k];
            for (j, u) in out.iter_mut().zip(u.iter_mut()) {
                let (c, rest) = pick(&level[B * *j..B * *j + B], *u);
                *j = B * *j + c;
                *u = rest;
                if k > 0 {
                    prefetch(self.sum[k - 1].as_ptr().wrapping_add(B * *j));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_capacity_and_values() {
        assert!(SumTree::new(0).is_err());
        let mut t = SumTree::new(5).unwrap();
        t.set_batch(&[0, 1], &[1.0, 2.0]).unwrap();
        for bad in [f64::NAN, f64::INFINITY, -1.0] {
            let e = t.set_batch(&[2, 3], &[1.0, bad]).unwrap_err().to_string();
            assert!(e.contains("priority 1"), "{e}");
        }
        assert!(t.set(5, 1.0).is_err());
        // nothing changed by the failed calls
        assert_eq!((t.total(), t.get(2), t.get(3)), (3.0, 0.0, 0.0));
    }

    #[test]
    fn prefix_sums_match_the_leaves() {
        let n = 1000;
        let mut t = SumTree::new(n).unwrap();
        let p: Vec<f64> = (0..n).map(|i| ((i * 37) % 11) as f64 * 0.25).collect();
        t.rebuild(&p).unwrap();
        for i in [0, 1, 7, 8, 9, 63, 64, 65, 511, 512, 999, 1000] {
            let exact: f64 = p[..i].iter().sum();
            assert!(
                (t.prefix(i) - exact).abs() < 1e-9,
                "prefix({i}) = {} != {exact}",
                t.prefix(i)
            );
        }
    }

    #[test]
    fn empty_tree_and_fixed_queries() {
        let mut t = SumTree::new(3).unwrap();
        assert_eq!(t.total(), 0.0);
        t.set_used(3);
        t.set_batch(&[0, 1, 2], &[1.0, 0.0, 3.0]).unwrap();
        assert_eq!(t.find(0.0), 0);
        assert_eq!(t.find(0.999), 0);
        assert_eq!(t.find(1.0), 2); // skips the zero leaf
        assert_eq!(t.find(3.999), 2);
        assert_eq!(t.find(4.0), 2); // prefix equal to the total
        assert_eq!(t.find(1e9), 2);
        assert_eq!((t.min(), t.max()), (0.0, 3.0));
    }
}
