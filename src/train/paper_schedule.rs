//! The official QT code's evaluation schedule, scaled to a run: short evaluations spread evenly
//! over training, whose best is the statistic the paper reports.

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

/// The first reset seed of the schedule's episodes, far above the main evaluation's
/// (`1000 + 100 · seed + e`), so no episode of one is an episode of the other.
const FIRST_RESET_SEED: u64 = 1_000_000_000;

/// Reset seeds one run's schedule may use: `evaluations × episodes` must fit.
const SEEDS_PER_RUN: u64 = 10_000;

/// `evaluations` evaluations of `episodes` episodes each, at evenly spaced steps of the run,
/// as the official code evaluates 10 episodes after each of its iterations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) struct PaperSchedule {
    pub(crate) evaluations: usize,
    pub(crate) episodes: usize,
}

impl PaperSchedule {
    /// A schedule, refused when it evaluates nothing or needs more reset seeds than a run has.
    pub(crate) fn new(evaluations: usize, episodes: usize) -> Result<Self> {
        if evaluations == 0 || episodes == 0 {
            bail!("--paper-evals and --paper-eval-episodes must be positive");
        }
        if (evaluations * episodes) as u64 > SEEDS_PER_RUN {
            bail!(
                "--paper-evals {evaluations} × --paper-eval-episodes {episodes} asks for more than \
                 {SEEDS_PER_RUN} evaluation episodes"
            );
        }
        Ok(Self {
            evaluations,
            episodes,
        })
    }

    /// The steps it evaluates at in a run of `run_steps`: ⌈i · run_steps / n⌉ for i = 1..=n,
    /// so the last is the run's last step and a run shorter than n evaluates every step.
    pub(crate) fn steps(&self, run_steps: usize) -> Vec<usize> {
        let n = self.evaluations.min(run_steps);
        (1..=n).map(|i| (i * run_steps).div_ceil(n)).collect()
    }

    /// The reset seed of episode 0 of evaluation `index` (0-based) in a run seeded `run_seed`:
    /// each evaluation meets new start states, as the official code's environment, reset
    /// without a seed, does.
    pub(crate) fn first_seed(&self, run_seed: u64, index: usize) -> u64 {
        FIRST_RESET_SEED + run_seed * SEEDS_PER_RUN + (index * self.episodes) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_official_maze_cadence_scaled_to_a_quick_run() {
        let schedule = PaperSchedule::new(51, 10).unwrap();
        let steps = schedule.steps(3_000);
        assert_eq!(steps.len(), 51);
        // ⌈3000/51⌉ = 59, ⌈6000/51⌉ = 118, …, the last at the run's end.
        assert_eq!(&steps[..3], &[59, 118, 177]);
        assert_eq!(steps[50], 3_000);
        assert!(steps.windows(2).all(|w| w[0] < w[1]));
        // The official run itself: 51 iterations of 1000 steps.
        let official = schedule.steps(51_000);
        assert_eq!(official, (1..=51).map(|i| i * 1_000).collect::<Vec<_>>());
        // A run shorter than the schedule evaluates each step once.
        assert_eq!(schedule.steps(4), vec![1, 2, 3, 4]);
    }

    #[test]
    fn evaluations_never_share_episodes() {
        let schedule = PaperSchedule::new(101, 10).unwrap();
        let first = schedule.first_seed(2, 0);
        assert_eq!(schedule.first_seed(2, 1), first + 10);
        // The last episode of seed 2's schedule is below seed 3's first.
        assert!(schedule.first_seed(2, 100) + 9 < schedule.first_seed(3, 0));
        // Far above the main evaluation's seeds of any run seed below 10^6.
        assert!(first > 1_000 + 100 * 1_000_000);
    }

    #[test]
    fn an_empty_or_oversized_schedule_is_refused() {
        assert!(PaperSchedule::new(0, 10).is_err());
        assert!(PaperSchedule::new(10, 0).is_err());
        assert!(PaperSchedule::new(1_001, 10).is_err());
        assert!(PaperSchedule::new(1_000, 10).is_ok());
    }
}
