//! The worker pattern of `campaign` and `compare`: independent runs handed out one at a time
//! to a fixed number of threads (a long run does not hold up a whole share of the jobs), with
//! the results in job order so the summaries do not depend on the threads' timing.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;

/// Runs `work` on every job over `threads` threads; `progress(done, total)` once before the
/// first (0 done) and after each. The first error stops the workers from taking new jobs and
/// is returned.
pub(crate) fn run_jobs<J: Sync, R: Send, E: Send>(
    jobs: &[J],
    threads: usize,
    work: impl Fn(&J) -> Result<R, E> + Sync,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Vec<R>, E> {
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let results: Mutex<Vec<(usize, R)>> = Mutex::new(Vec::with_capacity(jobs.len()));
    let error: Mutex<Option<E>> = Mutex::new(None);
    progress(0, jobs.len());
    std::thread::scope(|s| {
        for _ in 0..threads.clamp(1, jobs.len().max(1)) {
            s.spawn(|| loop {
                if failed.load(Ordering::SeqCst) {
                    break;
                }
                let k = next.fetch_add(1, Ordering::SeqCst);
                let Some(job) = jobs.get(k) else {
                    break;
                };
                match work(job) {
                    Ok(r) => results.lock().expect("no poisoned lock").push((k, r)),
                    Err(e) => {
                        failed.store(true, Ordering::SeqCst);
                        error.lock().expect("no poisoned lock").get_or_insert(e);
                        break;
                    }
                }
                progress(done.fetch_add(1, Ordering::SeqCst) + 1, jobs.len());
            });
        }
    });
    if let Some(e) = error.into_inner().expect("no poisoned lock") {
        return Err(e);
    }
    let mut results = results.into_inner().expect("no poisoned lock");
    results.sort_by_key(|(k, _)| *k);
    Ok(results.into_iter().map(|(_, r)| r).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_come_back_in_job_order_and_errors_stop_the_run() {
        let jobs: Vec<u64> = (0..40).collect();
        let out: Result<Vec<u64>, ()> = run_jobs(&jobs, 3, |j| Ok(j * j), &|_, _| {});
        assert_eq!(out.unwrap(), jobs.iter().map(|j| j * j).collect::<Vec<_>>());
        let err: Result<Vec<u64>, u64> = run_jobs(
            &jobs,
            2,
            |&j| if j == 7 { Err(j) } else { Ok(j) },
            &|_, _| {},
        );
        assert_eq!(err, Err(7));
    }
}
