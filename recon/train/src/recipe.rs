//! Which schedule and how many input views each training step uses.
//!
//! `Mixed` alternates `full` steps (even) with `ar` steps (odd); `ar` steps
//! cycle through every whole number of chunks up to the input count
//! (4, then 8 input views with 8 inputs in 4-view chunks), so streaming is
//! trained at each length. The cycle counts `ar` steps only: counting all
//! steps would pair odd steps with one length forever.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use ttt_model::Schedule;

use crate::procedural::ProceduralSet;

/// The schedule choice of a training run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ScheduleRecipe {
    /// Every step uses the `full` schedule with all input views.
    Full,
    /// Every step uses `ar` with a cycling number of chunks.
    Ar,
    /// `full` on even steps, `ar` on odd ones.
    Mixed,
}

impl ScheduleRecipe {
    /// The name used on the command line and in the model card.
    pub fn name(self) -> &'static str {
        match self {
            ScheduleRecipe::Full => "full",
            ScheduleRecipe::Ar => "ar",
            ScheduleRecipe::Mixed => "mixed",
        }
    }
}

/// What a run trains on, kept in the checkpoint so that a resume continues with the same data
/// and losses unless told otherwise.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DataRecipe {
    /// A posed dataset's folder; procedural scenes when `None`.
    pub dataset: Option<PathBuf>,
    /// The procedural scenes (without a dataset).
    pub procedural: ProceduralSet,
    pub schedule: ScheduleRecipe,
    pub input_views: usize,
    pub target_views: usize,
    /// Weight of the point loss (procedural scenes only; 0 is off).
    pub point_loss: f32,
}

impl Default for DataRecipe {
    fn default() -> Self {
        Self {
            dataset: None,
            procedural: ProceduralSet::Classic,
            schedule: ScheduleRecipe::Mixed,
            input_views: 8,
            target_views: 4,
            point_loss: 0.0,
        }
    }
}

/// A recipe: schedule, input views and chunk size.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TrainRecipe {
    pub schedule: ScheduleRecipe,
    /// Input views of a `full` step, and the most an `ar` step takes.
    pub input_views: usize,
    /// Views per `ar` chunk (the config's `miniupdate_views`).
    pub chunk: usize,
}

impl TrainRecipe {
    /// The index among `ar` steps of `step`, if it is one.
    fn ar_index(&self, step: usize) -> Option<usize> {
        match self.schedule {
            ScheduleRecipe::Full => None,
            ScheduleRecipe::Ar => Some(step),
            ScheduleRecipe::Mixed => (step % 2 == 1).then_some(step / 2),
        }
    }

    /// The schedule of `step`.
    pub fn schedule_at(&self, step: usize) -> Schedule {
        if self.ar_index(step).is_some() {
            Schedule::Ar
        } else {
            Schedule::Full
        }
    }

    /// The input views of `step`: all for `full`, a cycling whole number of chunks for `ar`.
    pub fn input_views_at(&self, step: usize) -> usize {
        let chunk = self.chunk.max(1);
        match self.ar_index(step) {
            None => self.input_views,
            Some(i) => {
                let chunks = (self.input_views / chunk).max(1);
                (chunk * (1 + i % chunks)).min(self.input_views)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn recipe(schedule: ScheduleRecipe) -> TrainRecipe {
        TrainRecipe { schedule, input_views: 8, chunk: 4 }
    }

    #[test]
    fn mixed_alternates_and_ar_steps_take_4_then_8_views() {
        let r = recipe(ScheduleRecipe::Mixed);
        let got: Vec<(Schedule, usize)> = (0..8).map(|s| (r.schedule_at(s), r.input_views_at(s))).collect();
        use Schedule::{Ar, Full};
        assert_eq!(got, [(Full, 8), (Ar, 4), (Full, 8), (Ar, 8), (Full, 8), (Ar, 4), (Full, 8), (Ar, 8)]);
    }

    #[test]
    fn ar_cycles_every_chunk_count_and_full_takes_all() {
        let ar = TrainRecipe { schedule: ScheduleRecipe::Ar, input_views: 12, chunk: 4 };
        assert_eq!((0..6).map(|s| ar.input_views_at(s)).collect::<Vec<_>>(), [4, 8, 12, 4, 8, 12]);
        assert!((0..6).all(|s| ar.schedule_at(s) == Schedule::Ar));
        let full = recipe(ScheduleRecipe::Full);
        assert!((0..6).all(|s| full.schedule_at(s) == Schedule::Full && full.input_views_at(s) == 8));
    }

    #[test]
    fn fewer_inputs_than_a_chunk_still_streams_them_all() {
        let r = TrainRecipe { schedule: ScheduleRecipe::Ar, input_views: 3, chunk: 4 };
        assert!((0..4).all(|s| r.input_views_at(s) == 3));
    }
}
