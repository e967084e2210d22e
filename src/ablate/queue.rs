//! The order a table's runs train in when several train at once.
//!
//! A CQL run and the QDT runs of its dataset and seed share one cached CQL stage, trained once
//! under a lock. Taken in the table's order (CQL, DT, QDT, … per dataset), the QDT run starts
//! beside its CQL run and waits on that lock for most of a CQL run, holding a core idle. So
//! the runs that train a stage go first (CQL is also the longest run of the quick preset, and
//! a long run first shortens the end of the table, when one worker has nothing left), and a
//! worker passes over a run whose stage another worker is training while anything else is left.

use std::collections::VecDeque;

use qtbench_agent::Method;

/// A shared stage: the dataset and seed whose CQL run CQL and QDT both read.
pub(crate) type StageKey = (String, u64);

/// What the queue needs to know of a run.
pub(crate) trait Staged {
    /// The stage this run reads or trains, if any.
    fn stage(&self) -> Option<StageKey>;
    /// Whether this run trains its stage itself as its result (a CQL run), rather than reading
    /// it as a starting point.
    fn trains_stage(&self) -> bool;
}

/// Whether a run of `method` trains a stage as its result (CQL's, which QDT reads).
pub(crate) fn trains_stage(method: Method) -> bool {
    method == Method::Cql
}

/// `order` with the runs that train a stage moved to the front, stably: the order workers
/// take runs in (and `ablate slurm` times a shard by).
pub(crate) fn stage_trainers_first<T>(
    order: impl IntoIterator<Item = T>,
    trains_stage: impl Fn(&T) -> bool,
) -> VecDeque<T> {
    let (mut first, rest): (VecDeque<T>, VecDeque<T>) =
        order.into_iter().partition(|run| trains_stage(run));
    first.extend(rest);
    first
}

/// Runs in the order workers take them, and the stages being trained right now.
pub(crate) struct RunQueue<T> {
    waiting: VecDeque<T>,
    training: Vec<StageKey>,
}

impl<T: Staged> RunQueue<T> {
    /// The runs in `order`, stage-training runs moved to the front ([`stage_trainers_first`]).
    pub(crate) fn new(order: impl IntoIterator<Item = T>) -> Self {
        Self {
            waiting: stage_trainers_first(order, T::trains_stage),
            training: Vec::new(),
        }
    }

    /// Replaces the waiting runs (in this order: they are the runs another process held).
    pub(crate) fn refill(&mut self, runs: impl IntoIterator<Item = T>) {
        self.waiting = runs.into_iter().collect();
    }

    /// The next run to start: the first whose stage nobody is training, else the first (it
    /// will wait on the stage's lock, as it would have anyway). Its stage counts as in
    /// training until [`RunQueue::finished`] is called with the returned key.
    pub(crate) fn take(&mut self) -> Option<(T, Option<StageKey>)> {
        let free = self.waiting.iter().position(|job| {
            job.stage()
                .is_none_or(|stage| !self.training.contains(&stage))
        });
        let job = self.waiting.remove(free.unwrap_or(0))?;
        let stage = job.stage();
        if let Some(stage) = &stage {
            self.training.push(stage.clone());
        }
        Some((job, stage))
    }

    /// The run that held `stage` has finished (or failed).
    pub(crate) fn finished(&mut self, stage: Option<StageKey>) {
        if let Some(stage) = stage {
            if let Some(i) = self.training.iter().position(|s| *s == stage) {
                self.training.swap_remove(i);
            }
        }
    }

    pub(crate) fn len(&self) -> usize {
        self.waiting.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Clone, PartialEq)]
    struct Run(&'static str, &'static str, u64);

    impl Staged for Run {
        fn stage(&self) -> Option<StageKey> {
            matches!(self.0, "cql" | "qdt").then(|| (self.1.to_string(), self.2))
        }
        fn trains_stage(&self) -> bool {
            self.0 == "cql"
        }
    }

    fn table_order() -> Vec<Run> {
        let mut runs = Vec::new();
        for seed in 0..2 {
            for dataset in ["open", "umaze"] {
                for method in ["cql", "dt", "qdt", "qt"] {
                    runs.push(Run(method, dataset, seed));
                }
            }
        }
        runs
    }

    #[test]
    fn stage_training_runs_go_first_and_the_rest_keep_their_order() {
        let mut queue = RunQueue::new(table_order());
        let mut order = Vec::new();
        while let Some((run, stage)) = queue.take() {
            queue.finished(stage);
            order.push(format!("{}-{}-{}", run.0, run.1, run.2));
        }
        assert_eq!(
            order,
            [
                "cql-open-0",
                "cql-umaze-0",
                "cql-open-1",
                "cql-umaze-1",
                "dt-open-0",
                "qdt-open-0",
                "qt-open-0",
                "dt-umaze-0",
                "qdt-umaze-0",
                "qt-umaze-0",
                "dt-open-1",
                "qdt-open-1",
                "qt-open-1",
                "dt-umaze-1",
                "qdt-umaze-1",
                "qt-umaze-1",
            ]
        );
    }

    #[test]
    fn a_run_whose_stage_is_in_training_waits_while_anything_else_is_left() {
        let runs = vec![
            Run("cql", "open", 0),
            Run("qdt", "open", 0),
            Run("dt", "open", 0),
            Run("qdt", "open", 1),
        ];
        let mut queue = RunQueue::new(runs);
        let (cql, cql_stage) = queue.take().unwrap();
        assert_eq!(cql, Run("cql", "open", 0));
        // Its QDT is passed over for the DT behind it; another seed's QDT is not blocked.
        let (dt, dt_stage) = queue.take().unwrap();
        assert_eq!(dt, Run("dt", "open", 0));
        assert_eq!(dt_stage, None);
        let (other, other_stage) = queue.take().unwrap();
        assert_eq!(other, Run("qdt", "open", 1));
        // Only the blocked one is left: it goes (and waits on the lock) rather than idling.
        let (blocked, _) = queue.take().unwrap();
        assert_eq!(blocked, Run("qdt", "open", 0));
        assert!(queue.take().is_none());
        queue.finished(cql_stage);
        queue.finished(other_stage);
        queue.finished(dt_stage);
    }

    #[test]
    fn a_finished_stage_frees_its_readers() {
        let runs = vec![
            Run("cql", "open", 0),
            Run("qdt", "open", 0),
            Run("qt", "open", 0),
        ];
        let mut queue = RunQueue::new(runs);
        let (_, stage) = queue.take().unwrap();
        queue.finished(stage);
        let (next, _) = queue.take().unwrap();
        assert_eq!(next, Run("qdt", "open", 0));
        assert_eq!(queue.len(), 1);
    }

    #[test]
    fn two_readers_of_one_stage_never_start_side_by_side_while_others_wait() {
        // Two QDT cells of one dataset and seed in a table without a CQL column: the first
        // to start trains the stage, the second reads it.
        let runs = vec![
            Run("qdt", "open", 0),
            Run("qdt", "open", 0),
            Run("dt", "open", 0),
        ];
        let mut queue = RunQueue::new(runs);
        let (_, first) = queue.take().unwrap();
        let (second, _) = queue.take().unwrap();
        assert_eq!(second, Run("dt", "open", 0));
        queue.finished(first);
        let (third, _) = queue.take().unwrap();
        assert_eq!(third, Run("qdt", "open", 0));
    }
}
