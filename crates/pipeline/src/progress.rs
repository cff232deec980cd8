//! How a run reports its stages: the CLI draws bars from it, library callers may ignore it.

/// Progress of a run, reported stage by stage; the CLI draws bars from it.
pub trait Progress {
    /// A new stage starts with `total` steps (0: unknown).
    fn stage(&mut self, name: &str, total: usize);
    /// `done` steps of the current stage are finished.
    fn advance(&mut self, done: usize);
    /// Whether the user asked to stop.
    fn cancelled(&self) -> bool {
        false
    }
}

/// Progress that goes nowhere (tests, library callers that do not care).
pub struct Silent;

impl Progress for Silent {
    fn stage(&mut self, _: &str, _: usize) {}
    fn advance(&mut self, _: usize) {}
}
