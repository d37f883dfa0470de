//! Many missions in parallel (rayon), each isolated, results in index order.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicUsize, Ordering};

use rayon::prelude::*;

use super::policy::Policy;
use super::run::{run, MissionResult};
use super::{Mission, SimError};

/// Runs missions `0..n` in parallel on rayon's pool and returns their results in index order.
///
/// `make(i)` builds mission `i` and its policy (inside the worker, so policies need not be
/// shared). Each mission is isolated: an invalid spec or a failing `make` is that entry's `Err`,
/// a diverged mission is an `Ok` with its [`Termination`](super::Termination), and a panic in
/// `make` or the policy becomes [`SimError::Panicked`] for that index instead of tearing down
/// the sweep. `progress(done, n)` is called as each mission finishes; calls come from worker
/// threads and may arrive out of order, but every count from 1 to `n` is reported exactly once.
pub fn sweep<F>(
    n: usize,
    make: F,
    progress: Option<&(dyn Fn(usize, usize) + Sync)>,
) -> Vec<Result<MissionResult, SimError>>
where
    F: Fn(usize) -> Result<(Mission, Box<dyn Policy + Send>), SimError> + Sync,
{
    sweep_with(n, make, |r| r, progress)
}

/// [`sweep`], with each result passed through `keep` in its worker as soon as its mission has
/// finished: a caller that wants the metrics only can drop the trajectory and the samples
/// there, so a sweep holds one mission's recording per worker, not one per mission.
pub fn sweep_with<F, K>(
    n: usize,
    make: F,
    keep: K,
    progress: Option<&(dyn Fn(usize, usize) + Sync)>,
) -> Vec<Result<MissionResult, SimError>>
where
    F: Fn(usize) -> Result<(Mission, Box<dyn Policy + Send>), SimError> + Sync,
    K: Fn(MissionResult) -> MissionResult + Sync,
{
    let done = AtomicUsize::new(0);
    (0..n)
        .into_par_iter()
        .map(|i| {
            // The closure owns its mission and policy; nothing shared is left half-updated by a
            // panic, so asserting unwind safety is sound.
            let result = catch_unwind(AssertUnwindSafe(|| {
                let (mission, mut policy) = make(i)?;
                run(&mission, policy.as_mut()).map(&keep)
            }))
            .unwrap_or_else(|payload| Err(SimError::Panicked { index: i, message: panic_message(&*payload) }));
            let finished = done.fetch_add(1, Ordering::Relaxed) + 1;
            if let Some(report) = progress {
                report(finished, n);
            }
            result
        })
        .collect()
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "non-string panic payload".to_string()
    }
}
