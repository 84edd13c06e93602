//! Training samples made one step ahead: while the model trains on step k's sample, a
//! background thread renders step k + 1's, so the scene's renders fill the cores the
//! step leaves idle (its serial stretches and small GEMMs). Samples are a function of the
//! step alone, so a run is the same with or without it.

use std::sync::Arc;
use std::thread::JoinHandle;

use candle_core::{Error, Result};

use crate::lrm::TrainSample;

/// A sample maker for consecutive steps, working one step ahead.
pub struct Prefetch<F: Fn(usize) -> Result<TrainSample> + Send + Sync + 'static> {
    make: Arc<F>,
    /// The step being made in the background, and its thread.
    pending: Option<(usize, JoinHandle<Result<TrainSample>>)>,
}

impl<F: Fn(usize) -> Result<TrainSample> + Send + Sync + 'static> Prefetch<F> {
    /// Makes samples with `make(step)`.
    pub fn new(make: F) -> Self {
        Self { make: Arc::new(make), pending: None }
    }

    /// The sample of `step` (the one made ahead when the steps run in order, otherwise made
    /// now), and starts making `step + 1`'s.
    pub fn sample(&mut self, step: usize) -> Result<TrainSample> {
        let ready = match self.pending.take() {
            Some((k, handle)) => {
                let made = join(handle);
                (k == step).then_some(made)
            }
            None => None,
        };
        let sample = match ready {
            Some(made) => made?,
            None => (self.make)(step)?,
        };
        let make = Arc::clone(&self.make);
        let handle = std::thread::Builder::new()
            .name(format!("sample {}", step + 1))
            .spawn(move || make(step + 1))
            .map_err(Error::wrap)?;
        self.pending = Some((step + 1, handle));
        Ok(sample)
    }
}

impl<F: Fn(usize) -> Result<TrainSample> + Send + Sync + 'static> Drop for Prefetch<F> {
    fn drop(&mut self) {
        // The sample made ahead for a step that never runs: wait for it, so no render
        // outlives the run.
        if let Some((_, handle)) = self.pending.take() {
            let _ = join(handle);
        }
    }
}

fn join(handle: JoinHandle<Result<TrainSample>>) -> Result<TrainSample> {
    handle.join().unwrap_or_else(|_| Err(Error::Msg("the sample thread panicked".into())))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::TrainData;
    use crate::procedural::ProceduralSet;
    use std::sync::atomic::{AtomicUsize, Ordering};
    use ttt_scene::Resolution;

    fn same(a: &TrainSample, b: &TrainSample) -> bool {
        let d = (&a.images - &b.images).and_then(|d| d.abs()?.sum_all()?.to_scalar::<f32>()).unwrap();
        d == 0.0 && a.targets.len() == b.targets.len()
    }

    #[test]
    fn samples_are_the_steps_own_in_order_or_not() {
        let data = Arc::new(TrainData::Procedural { seed: 2, set: ProceduralSet::Classic, points: false });
        let made = Arc::new(AtomicUsize::new(0));
        let (d, m) = (Arc::clone(&data), Arc::clone(&made));
        let mut ahead = Prefetch::new(move |step| {
            m.fetch_add(1, Ordering::Relaxed);
            d.sample(step, 4, 2, Resolution::new(48, 32), 8)
        });
        let direct = |step| data.sample(step, 4, 2, Resolution::new(48, 32), 8).unwrap();
        for step in [0, 1, 2, 5, 6] {
            assert!(same(&ahead.sample(step).unwrap(), &direct(step)), "step {step}");
        }
        // 0, then 1 and 2 made ahead, 3 made ahead and dropped, 5 made now, 6 ahead, 7 ahead.
        drop(ahead);
        assert_eq!(made.load(Ordering::Relaxed), 7);
    }

    #[test]
    fn a_failing_sample_is_an_error_of_its_step() {
        let mut ahead = Prefetch::new(|step| {
            if step == 1 {
                Err(Error::Msg("no scene 1".into()))
            } else {
                TrainData::Procedural { seed: 2, set: ProceduralSet::Classic, points: false }.sample(
                    step,
                    4,
                    2,
                    Resolution::new(48, 32),
                    8,
                )
            }
        });
        assert!(ahead.sample(0).is_ok());
        let err = ahead.sample(1).err().map(|e| e.to_string());
        assert!(err.as_deref().is_some_and(|e| e.contains("no scene 1")), "{err:?}");
        assert!(ahead.sample(2).is_ok());
    }
}
