//! Where the runtime's work should run: on a worker of rayon's global thread pool.
//!
//! Every kernel here splits its work with rayon (and gemm does too). Called from a thread
//! outside the pool, such as a program's main thread, each split is injected into the pool
//! while the caller sleeps on a lock until the workers are done: a futex wake-up and a sleep
//! per operation, thousands of them in one U-Net forward. Called from a worker, a split is a
//! `join` whose first half runs on the calling thread itself. On this project's 2-core
//! benchmark machine that handoff was a fifth of an SD-size U-Net forward at 256².

/// Stack of each worker. candle's autograd walks the graph recursively, one frame per op
/// along its longest path; that work used to run on the main thread (8 MiB of stack) and a
/// rayon worker gets 2 MiB by default. 64 MiB of address space, committed only as it is
/// touched, leaves room for graphs much deeper than today's.
const WORKER_STACK_BYTES: usize = 64 << 20;

/// Builds rayon's global pool with workers whose stacks suit [`on_pool`]'s work: as many
/// workers as `RAYON_NUM_THREADS` says, or one per CPU. Call it once, first thing in `main`;
/// when the pool already exists (another part of the program used rayon first) it is kept.
pub fn init_global_pool() {
    // An error only says the global pool was built already, which leaves it usable.
    let _ = rayon::ThreadPoolBuilder::new().stack_size(WORKER_STACK_BYTES).build_global();
}

/// Runs `f` on a worker of rayon's global pool and returns what it returns, so that the
/// parallel kernels it calls split their work without a cross-thread handoff each time.
pub fn on_pool<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    rayon::scope(|_| f())
}

#[cfg(test)]
mod tests {
    #[test]
    fn work_runs_on_a_pool_worker_and_returns_its_value() {
        assert!(rayon::current_thread_index().is_none(), "a test thread is outside the pool");
        let (inside, value) = super::on_pool(|| (rayon::current_thread_index().is_some(), 6 * 7));
        assert!(inside);
        assert_eq!(value, 42);
    }
}
