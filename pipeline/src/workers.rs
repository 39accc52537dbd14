//! Independent tasks (one local reconstruction per star) on `threads` worker threads, each task
//! alone on its worker's own one-thread rayon pool.
//!
//! Why not `par_iter` on the run's pool: a star's bundle adjustment runs on a one-thread pool so
//! that its result does not depend on the schedule, and a rayon worker that waits for another
//! pool keeps stealing jobs of its own pool — other stars — onto the same stack. With 1,000
//! stars (street scene) that nesting overflowed the worker's stack. A plain thread that calls
//! `install` blocks instead of stealing, so here every star starts on an empty stack, and the
//! rayon code inside it (RANSAC, BA) runs on its worker's pool alone.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// `f(item)` for every item on `threads` workers; results in the order of `items` (so the
/// output does not depend on which worker ran what).
pub fn map_on_workers<T, R, F>(items: &[T], threads: usize, f: F) -> Result<Vec<R>, String>
where
    T: Sync,
    R: Send,
    F: Fn(&T) -> R + Sync,
{
    let next = AtomicUsize::new(0);
    let slots: Mutex<Vec<Option<R>>> = Mutex::new((0..items.len()).map(|_| None).collect());
    let workers = threads.clamp(1, items.len().max(1));
    std::thread::scope(|scope| -> Result<(), String> {
        let handles: Vec<_> = (0..workers)
            .map(|w| {
                let (next, slots, f) = (&next, &slots, &f);
                std::thread::Builder::new()
                    .name(format!("gluemap-star-{w}"))
                    .spawn_scoped(scope, move || -> Result<(), String> {
                        let pool = rayon::ThreadPoolBuilder::new()
                            .num_threads(1)
                            .thread_name(move |_| format!("gluemap-star-{w}-pool"))
                            .build()
                            .map_err(|e| format!("cannot start a worker pool: {e}"))?;
                        loop {
                            let i = next.fetch_add(1, Ordering::Relaxed);
                            let Some(item) = items.get(i) else { return Ok(()) };
                            let r = pool.install(|| f(item));
                            slots.lock().map_err(|_| "a worker panicked".to_string())?[i] = Some(r);
                        }
                    })
                    .map_err(|e| format!("cannot start a worker thread: {e}"))
            })
            .collect::<Result<_, _>>()?;
        for h in handles {
            match h.join() {
                Ok(r) => r?,
                Err(panic) => std::panic::resume_unwind(panic),
            }
        }
        Ok(())
    })?;
    let slots = slots.into_inner().map_err(|_| "a worker panicked".to_string())?;
    Ok(slots.into_iter().map(|r| r.expect("every item ran")).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rayon::prelude::*;

    #[test]
    fn results_keep_the_input_order_and_each_task_has_a_one_thread_pool() {
        let items: Vec<usize> = (0..200).collect();
        let out = map_on_workers(&items, 3, |&i| (i * i, rayon::current_num_threads())).unwrap();
        assert_eq!(out.len(), 200);
        for (i, (sq, threads)) in out.iter().enumerate() {
            assert_eq!((*sq, *threads), (i * i, 1));
        }
        assert!(map_on_workers::<usize, usize, _>(&[], 4, |&i| i).unwrap().is_empty());
    }

    /// Thousands of tasks that each wait on another one-thread pool (as a star's bundle
    /// adjustment does): every task starts at the same stack depth of its worker, none runs
    /// nested inside another's wait (which `par_iter` on a shared pool does).
    #[test]
    fn tasks_that_wait_on_other_pools_do_not_nest() {
        let items: Vec<usize> = (0..2000).collect();
        let out = map_on_workers(&items, 2, |&i| {
            let marker = 0u8;
            let depth = std::hint::black_box(&marker) as *const u8 as usize;
            let inner = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
            let s: usize = inner.install(|| (0..64usize).into_par_iter().map(|k| k + i).sum());
            (std::thread::current().name().unwrap_or("").to_string(), depth, s)
        })
        .unwrap();
        assert_eq!(out[10].2, (0..64).map(|k| k + 10).sum::<usize>());
        let mut by_worker: std::collections::BTreeMap<String, (usize, usize)> = Default::default();
        for (name, depth, _) in &out {
            let e = by_worker.entry(name.clone()).or_insert((*depth, *depth));
            e.0 = e.0.min(*depth);
            e.1 = e.1.max(*depth);
        }
        for (name, (lo, hi)) in by_worker {
            assert!(hi - lo < 16 * 1024, "{name}: tasks started {} bytes apart on the stack", hi - lo);
        }
    }
}
