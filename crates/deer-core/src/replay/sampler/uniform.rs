//! Uniform replay: every held transition equally likely, unit weights, no priorities.

use std::ops::Range;

use anyhow::Result;

use super::{Sampler, SamplerKind, TrainBatch, check_batch, uniform_sample};
use crate::replay::storage::ReplayBuffer;
use crate::rng::Rng;

pub(super) struct Uniform;

impl Sampler for Uniform {
    fn kind(&self) -> SamplerKind {
        SamplerKind::Uniform
    }
    fn on_insert(&mut self, _: &ReplayBuffer, _: Range<u64>) -> Result<()> {
        Ok(())
    }
    fn sample(
        &mut self,
        buffer: &ReplayBuffer,
        batch: usize,
        _: f64,
        rng: &mut Rng,
    ) -> Result<Vec<TrainBatch>> {
        check_batch(buffer, batch)?;
        Ok(TrainBatch::one(uniform_sample(buffer, batch, rng), false))
    }
    fn save(&self, w: &mut crate::checkpoint::Writer, prefix: &str) {
        // the layout every sampler's checkpoint section has had
        w.array(&format!("{prefix}.seen_at_last_sample"), &[0u64]);
    }
    fn load(&mut self, r: &crate::checkpoint::Reader, prefix: &str) -> Result<()> {
        let [_] = r.fixed::<u64, 1>(&format!("{prefix}.seen_at_last_sample"))?;
        Ok(())
    }
}
