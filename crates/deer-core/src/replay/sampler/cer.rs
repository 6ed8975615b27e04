//! CER (Zhang and Sutton 2017): a uniform batch whose last places hold every transition inserted
//! since the previous sample.

use std::ops::Range;

use anyhow::Result;

use super::{Sampler, SamplerKind, TrainBatch, check_batch, uniform_sample};
use crate::replay::storage::ReplayBuffer;
use crate::rng::Rng;

#[derive(Default)]
pub(super) struct Cer {
    /// Insertions seen at the previous sample.
    seen_at_last_sample: u64,
}

impl Sampler for Cer {
    fn kind(&self) -> SamplerKind {
        SamplerKind::Cer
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
        let newest = (buffer.inserted() - self.seen_at_last_sample).min(batch as u64) as usize;
        let mut s = uniform_sample(buffer, batch - newest, rng);
        for id in buffer.inserted() - newest as u64..buffer.inserted() {
            s.slots.push(buffer.slot_of(id));
            s.ids.push(id);
            s.weights.push(1.0);
        }
        self.seen_at_last_sample = buffer.inserted();
        Ok(TrainBatch::one(s, false))
    }
    fn save(&self, w: &mut crate::checkpoint::Writer, prefix: &str) {
        w.array(
            &format!("{prefix}.seen_at_last_sample"),
            &[self.seen_at_last_sample],
        );
    }
    fn load(&mut self, r: &crate::checkpoint::Reader, prefix: &str) -> Result<()> {
        [self.seen_at_last_sample] = r.fixed(&format!("{prefix}.seen_at_last_sample"))?;
        Ok(())
    }
}
