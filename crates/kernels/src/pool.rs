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

/// Sets, for each that the user has not set, the environment the runtime is tuned and measured
/// with:
/// - `RAYON_NUM_THREADS`, one per CPU: candle asks for the thread count on every matrix
///   product, and without the variable it re-reads the CPU mask from /proc each time
///   (thousands of file opens per training step);
/// - `CANDLE_BARRIER_POOL_SPIN_LIMIT=0`: candle runs its own element-wise ops on a pool of its
///   own whose workers busy-wait 25,000 rounds after each op. With rayon's workers kept awake
///   between kernels (the carried rayon-core), that thread took a core's time from them; parked
///   at once instead, the compact forward ran 31.9–33.5 against 33.5–39.0 ms (five
///   alternating runs of 20) and 32.9–35.6 against 33.6–42.1 ms (eight).
///
/// # Safety
///
/// It writes the process environment: call it first thing in `main`, before any other thread
/// exists.
#[allow(unsafe_code)]
pub unsafe fn set_thread_defaults() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        let n = std::thread::available_parallelism().map_or(1, |n| n.get());
        // SAFETY: the caller guarantees no other thread reads or writes the environment.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", n.to_string()) };
    }
    if std::env::var_os("CANDLE_BARRIER_POOL_SPIN_LIMIT").is_none() {
        // SAFETY: as above.
        unsafe { std::env::set_var("CANDLE_BARRIER_POOL_SPIN_LIMIT", "0") };
    }
}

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
