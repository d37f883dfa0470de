//! Sweep jobs: many missions on a bounded worker pool, with progress, results and cancellation.

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::model::FieldPath;
use crate::mpc::{ControllerKind, EstimatorKind};
use crate::sim::MissionResult;

use super::mission::{run_sweep_on, MissionSpec};
use super::session::mib;
use super::ServiceError;

/// Limits on missions and sweeps, checked before any work starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorkLimits {
    /// Most integration steps in one mission (duration / dt). Default 10⁷ (≈ 2.8 h at 1 ms).
    pub max_mission_steps: u64,
    /// Most missions in one sweep. Default 10,000.
    pub max_sweep_missions: usize,
    /// Most integration steps in one sweep, all missions together. Default 10⁹.
    pub max_sweep_steps: u64,
    /// Most sweeps running at once. Default 2.
    pub max_running_sweeps: usize,
    /// Most finished sweeps kept for their results (oldest dropped first). Default 32.
    pub max_kept_sweeps: usize,
    /// Worker threads for sweeps while no session is stepping. Default: every core.
    pub sweep_threads: usize,
    /// Worker threads for sweeps while sessions step (one stepped within the last
    /// [`STEPPING_WINDOW`]), so that controller steps keep the other cores; at most
    /// `sweep_threads`. A sweep changes between the two between chunks of 64 missions, a
    /// fraction of a second. Default: one less than the cores (at least one).
    pub sweep_threads_stepping: usize,
    /// Largest controller design one mission may build (bytes, estimated from its settings
    /// before anything is built), as [`super::Limits::max_design_bytes`] is for sessions.
    /// Default 64 MiB.
    pub max_design_bytes: usize,
    /// Largest recorded result one request may hold in memory (bytes, estimated from the
    /// mission before it runs: its trajectory points and controller samples,
    /// [`crate::sim::Recorded`]): one mission, the three of a comparison together, each
    /// mission of a sweep, and all of a sweep that keeps its trajectories. The JSON answer is
    /// about twice as large. Refusals name `record_every` (the decimation that would fit), or
    /// `duration` when the controller samples alone are over. Default 64 MiB.
    pub max_result_bytes: usize,
}

/// Default [`WorkLimits::max_result_bytes`]: 64 MiB, a 10-minute mission at the default
/// decimation (about 18 MiB) three times over.
pub const DEFAULT_MAX_RESULT_BYTES: usize = 64 << 20;

/// What a sweep keeps of each mission's result once it has flown.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[non_exhaustive]
pub enum Keep {
    /// Termination, metrics, final state and cable report; the trajectory and the controller
    /// samples are dropped as each mission finishes, so a sweep of many missions stays small.
    #[default]
    Summary,
    /// Everything, trajectories and samples included (the whole sweep within
    /// [`WorkLimits::max_result_bytes`]).
    Trajectories,
}

/// What `keep` does to a result, as a function.
pub(super) fn keeper(keep: Keep) -> &'static (dyn Fn(MissionResult) -> MissionResult + Sync) {
    match keep {
        Keep::Summary => &summary_only,
        Keep::Trajectories => &|r| r,
    }
}

/// `r` without its trajectory and samples ([`Keep::Summary`]).
fn summary_only(mut r: MissionResult) -> MissionResult {
    r.trajectory = crate::sim::Trajectory::default();
    r.samples = Vec::new();
    r
}

impl Default for WorkLimits {
    fn default() -> Self {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        Self {
            max_mission_steps: 10_000_000,
            max_sweep_missions: 10_000,
            max_sweep_steps: 1_000_000_000,
            max_running_sweeps: 2,
            max_kept_sweeps: 32,
            sweep_threads: cores,
            sweep_threads_stepping: cores.saturating_sub(1).max(1),
            max_design_bytes: super::session::DEFAULT_MAX_DESIGN_BYTES,
            max_result_bytes: DEFAULT_MAX_RESULT_BYTES,
        }
    }
}

/// Integration steps a mission will take.
fn mission_steps(spec: &MissionSpec) -> u64 {
    let m = &spec.mission;
    if m.dt > 0.0 && m.duration.is_finite() {
        (m.duration / m.dt).round().min(u64::MAX as f64) as u64
    } else {
        0
    }
}

impl WorkLimits {
    /// Refuses a mission that is too long, whose controller design is over the budget, or
    /// whose recorded result would be over the result budget, before it is built.
    pub fn check_mission(&self, spec: &MissionSpec, at: &FieldPath) -> Result<(), ServiceError> {
        self.check_flown(spec, at, 1)
    }

    /// [`check_mission`](Self::check_mission) for `copies` flights of the mission held at
    /// once (3 for a comparison).
    fn check_flown(&self, spec: &MissionSpec, at: &FieldPath, copies: usize) -> Result<(), ServiceError> {
        super::session::check_design(&spec.controller, self.max_design_bytes, at)?;
        let steps = mission_steps(spec);
        if steps > self.max_mission_steps {
            return Err(ServiceError::invalid(
                FieldPath::new("duration").under(at),
                format!("at most {} integration steps (duration / dt)", self.max_mission_steps),
                format!("{steps} steps"),
            ));
        }
        // An invalid mission has no estimate; its validation names the field.
        if let Some(recorded) = spec.mission.recorded(spec.controller.ts) {
            self.check_recorded(spec, &recorded, copies, at)?;
        }
        Ok(())
    }

    /// Refuses `copies` recordings of a mission over [`max_result_bytes`](Self::max_result_bytes),
    /// naming the decimation that would fit.
    fn check_recorded(
        &self,
        spec: &MissionSpec,
        recorded: &crate::sim::Recorded,
        copies: usize,
        at: &FieldPath,
    ) -> Result<(), ServiceError> {
        use crate::sim::Recorded;
        let budget = self.max_result_bytes;
        if recorded.bytes().saturating_mul(copies) <= budget {
            return Ok(());
        }
        let samples = recorded.sample_bytes().saturating_mul(copies);
        let per_flight = if copies > 1 { format!(" for each of {copies} control laws") } else { String::new() };
        // Points that fit beside the samples; record_every = ceil(steps / (points - 2)).
        let points = (budget.saturating_sub(samples) / (Recorded::POINT_BYTES * copies)).saturating_sub(2);
        if points == 0 {
            return Err(ServiceError::invalid(
                FieldPath::new("duration").under(at),
                format!(
                    "a duration short enough that its controller samples{per_flight} fit the server's result \
                     budget of {:.0} MiB (--max-result-mb), whatever record_every",
                    mib(budget)
                ),
                format!("{} s ({} samples, {:.1} MiB)", spec.mission.duration, recorded.samples, mib(samples)),
            ));
        }
        let needed = recorded.steps.div_ceil(points).max(spec.mission.record_every + 1);
        Err(ServiceError::invalid(
            FieldPath::new("record_every").under(at),
            format!(
                "at least {needed}, so that the recorded result{per_flight} fits the server's budget of \
                 {:.0} MiB (--max-result-mb); or shorten duration",
                mib(budget)
            ),
            format!(
                "{} ({} points, {:.1} MiB recorded)",
                spec.mission.record_every,
                recorded.points,
                mib(recorded.bytes().saturating_mul(copies))
            ),
        ))
    }

    /// Refuses a comparison (the mission flown by each of `laws`, held together) over the
    /// limits, as [`check_mission`](Self::check_mission). Each law is counted at the shortest
    /// sampling time among them ([`MissionSpec::with_kind`]: the nonlinear law runs faster),
    /// which bounds what they record together.
    pub fn check_compare(&self, spec: &MissionSpec, laws: &[ControllerKind]) -> Result<(), ServiceError> {
        let flown = laws.iter().map(|&k| spec.with_kind(k)).min_by(|a, b| a.controller.ts.total_cmp(&b.controller.ts));
        self.check_flown(flown.as_ref().unwrap_or(spec), &FieldPath::root(), laws.len().max(1))
    }

    /// Refuses a sweep of `count` missions when that is too many: callers with the missions
    /// still undecoded check this first, so that an oversized list is never decoded.
    pub fn check_sweep_size(&self, count: usize) -> Result<(), ServiceError> {
        if count == 0 || count > self.max_sweep_missions {
            return Err(ServiceError::invalid(
                "missions",
                format!("1 ..= {} missions", self.max_sweep_missions),
                format!("{count} missions"),
            ));
        }
        Ok(())
    }

    /// Refuses a sweep that is too large, before any mission starts: too many missions or
    /// steps, a mission over the limits of [`check_mission`](Self::check_mission), or (when it
    /// keeps trajectories) more recorded result in all than the result budget.
    pub fn check_sweep(&self, specs: &[MissionSpec], keep: Keep) -> Result<(), ServiceError> {
        self.check_sweep_size(specs.len())?;
        let mut total: u64 = 0;
        let mut recorded: usize = 0;
        for (i, s) in specs.iter().enumerate() {
            self.check_mission(s, &FieldPath::new("missions").index(i))?;
            total = total.saturating_add(mission_steps(s));
            if keep == Keep::Trajectories {
                recorded = recorded.saturating_add(s.mission.recorded(s.controller.ts).map_or(0, |r| r.bytes()));
            }
        }
        if recorded > self.max_result_bytes {
            return Err(ServiceError::invalid(
                "missions",
                format!(
                    "at most {:.0} MiB of recorded trajectories and samples in a sweep that keeps them \
                     (--max-result-mb): raise record_every, fly fewer missions, or keep the metrics only",
                    mib(self.max_result_bytes)
                ),
                format!("{:.1} MiB", mib(recorded)),
            ));
        }
        if total > self.max_sweep_steps {
            return Err(ServiceError::invalid(
                "missions",
                format!("at most {} integration steps in all", self.max_sweep_steps),
                format!("{total} steps"),
            ));
        }
        Ok(())
    }
}

/// How a sweep job stands.
#[derive(Debug, Clone)]
pub struct SweepStatus {
    /// Job id.
    pub id: String,
    /// Missions in the sweep.
    pub total: usize,
    /// Missions finished so far.
    pub done: usize,
    /// `running`, `finished` or `cancelled`.
    pub state: &'static str,
    /// Seconds since the job started.
    pub elapsed_s: f64,
    /// Per-mission results in input order, once finished.
    pub results: Option<Arc<Vec<Result<MissionResult, ServiceError>>>>,
    /// The control law and estimator of each mission, in input order (what a result document
    /// names beside the metrics).
    pub flown: Arc<[(ControllerKind, EstimatorKind)]>,
    /// What the sweep keeps of each result.
    pub keep: Keep,
}

struct Job {
    total: usize,
    flown: Arc<[(ControllerKind, EstimatorKind)]>,
    keep: Keep,
    done: AtomicUsize,
    cancelled: AtomicBool,
    started: Instant,
    results: Mutex<Option<Arc<Vec<Result<MissionResult, ServiceError>>>>>,
}

/// The sweep jobs of one server, behind a cheap-clone handle.
#[derive(Clone)]
pub struct SweepJobs {
    // One lock for the job table, held only to insert, look up or drop entries; progress is
    // atomic so that polling never waits on a running sweep.
    jobs: Arc<Mutex<Vec<(String, Arc<Job>)>>>,
    pools: Pools,
    limits: WorkLimits,
    /// Put before every sweep id (`name.`), empty without an instance name.
    id_prefix: Arc<str>,
}

impl std::fmt::Debug for SweepJobs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SweepJobs").field("limits", &self.limits).finish_non_exhaustive()
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// How long after a controller step the sessions count as stepping ([`Activity`]).
pub const STEPPING_WINDOW: Duration = Duration::from_millis(500);

/// When a controller step last ran: sweeps run on every core while no session steps, and give
/// a core back while sessions do ([`WorkLimits::sweep_threads_stepping`]).
#[derive(Debug)]
pub struct Activity {
    origin: Instant,
    /// Nanoseconds after `origin` of the last step; 0 for none yet.
    last_step_ns: AtomicU64,
}

impl Default for Activity {
    fn default() -> Self {
        Self { origin: Instant::now(), last_step_ns: AtomicU64::new(0) }
    }
}

impl Activity {
    /// A step runs now.
    pub fn step(&self) {
        let ns = u64::try_from(self.origin.elapsed().as_nanos()).unwrap_or(u64::MAX).max(1);
        self.last_step_ns.store(ns, Ordering::Relaxed);
    }

    /// Whether a step ran within [`STEPPING_WINDOW`] before `now`.
    pub fn stepping_at(&self, now: Instant) -> bool {
        match self.last_step_ns.load(Ordering::Relaxed) {
            0 => false,
            ns => now.saturating_duration_since(self.origin + Duration::from_nanos(ns)) < STEPPING_WINDOW,
        }
    }
}

/// The two worker pools of the sweeps and the activity that picks between them.
#[derive(Clone)]
struct Pools {
    idle: Arc<rayon::ThreadPool>,
    stepping: Arc<rayon::ThreadPool>,
    activity: Arc<Activity>,
}

impl Pools {
    fn new(limits: &WorkLimits) -> Self {
        let build = |n: usize| {
            Arc::new(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(n)
                    .thread_name(|i| format!("sweep-{i}"))
                    .build()
                    .expect("building a thread pool with a positive thread count"),
            )
        };
        let all = limits.sweep_threads.max(1);
        let fewer = limits.sweep_threads_stepping.clamp(1, all);
        let idle = build(all);
        let stepping = if fewer == all { idle.clone() } else { build(fewer) };
        Self { idle, stepping, activity: Arc::new(Activity::default()) }
    }

    /// The pool for work starting now.
    fn now(&self) -> &rayon::ThreadPool {
        if self.activity.stepping_at(Instant::now()) {
            &self.stepping
        } else {
            &self.idle
        }
    }
}

impl SweepJobs {
    /// A job table with its own worker pools.
    pub fn new(limits: WorkLimits) -> Self {
        Self { jobs: Arc::new(Mutex::new(Vec::new())), pools: Pools::new(&limits), limits, id_prefix: "".into() }
    }

    /// Sweeps that give a core back while the steps `activity` records run (the service
    /// passes its sessions' activity).
    pub fn yielding_to(mut self, activity: Arc<Activity>) -> Self {
        self.pools.activity = activity;
        self
    }

    /// Worker threads a sweep chunk starting now would use.
    pub fn threads_now(&self) -> usize {
        self.pools.now().current_num_threads()
    }

    /// Starts every later sweep id with `prefix` (see [`super::Service::with_instance`]).
    pub(crate) fn set_id_prefix(&mut self, prefix: &str) {
        self.id_prefix = prefix.into();
    }

    /// The limits in force.
    pub fn limits(&self) -> WorkLimits {
        self.limits
    }

    /// Runs one mission on the sweep pool (blocking the caller), after the length check.
    pub fn run_one(&self, spec: &MissionSpec) -> Result<MissionResult, ServiceError> {
        self.limits.check_mission(spec, &FieldPath::root())?;
        self.pools.now().install(|| super::mission::run_mission(spec))
    }

    /// Flies `spec` once per compared control law ([`run_compare`](super::mission::run_compare))
    /// on the sweep pool (blocking the caller), after the length check. The check is of one
    /// mission: the three laws fly in parallel, so the wall time is that of one.
    pub fn run_compare(&self, spec: &MissionSpec) -> Result<Vec<(ControllerKind, MissionResult)>, ServiceError> {
        self.limits.check_compare(spec, &super::mission::COMPARED)?;
        self.pools.now().install(|| super::mission::run_compare(spec))
    }

    /// Starts a sweep in the background and returns its id; refused before any work when it
    /// is too large or too many sweeps are running. `keep` says what it keeps of each result.
    pub fn start(&self, specs: Vec<MissionSpec>, keep: Keep) -> Result<String, ServiceError> {
        self.limits.check_sweep(&specs, keep)?;
        let job = Arc::new(Job {
            total: specs.len(),
            flown: specs.iter().map(|s| (s.controller.kind, s.controller.estimator)).collect(),
            keep,
            done: AtomicUsize::new(0),
            cancelled: AtomicBool::new(false),
            started: Instant::now(),
            results: Mutex::new(None),
        });
        let id = {
            let mut jobs = lock(&self.jobs);
            let running = jobs.iter().filter(|(_, j)| lock(&j.results).is_none()).count();
            if running >= self.limits.max_running_sweeps {
                return Err(ServiceError::ResourceExhausted {
                    what: "running sweeps".into(),
                    limit: self.limits.max_running_sweeps as u64,
                });
            }
            // Keep the table bounded: drop the oldest finished jobs first.
            while jobs.len() >= self.limits.max_kept_sweeps + self.limits.max_running_sweeps {
                match jobs.iter().position(|(_, j)| lock(&j.results).is_some()) {
                    Some(i) => {
                        jobs.remove(i);
                    }
                    None => break,
                }
            }
            let id = format!("{}{}", self.id_prefix, super::session::new_id());
            jobs.push((id.clone(), job.clone()));
            id
        };
        let pools = self.pools.clone();
        std::thread::Builder::new()
            .name("sweep-driver".into())
            .spawn(move || {
                let progress = |done: usize, _total: usize| {
                    job.done.fetch_max(done, Ordering::Relaxed);
                };
                let cancelled = &job.cancelled;
                let specs: Vec<MissionSpec> = specs;
                let results = run_sweep_cancellable(&specs, &progress, cancelled, keep, &pools);
                *lock(&job.results) = Some(Arc::new(results));
            })
            .map_err(|e| ServiceError::Internal(format!("starting a sweep thread: {e}")))?;
        Ok(id)
    }

    fn find(&self, id: &str) -> Result<Arc<Job>, ServiceError> {
        lock(&self.jobs)
            .iter()
            .find(|(k, _)| k == id)
            .map(|(_, j)| j.clone())
            .ok_or_else(|| ServiceError::NotFound { what: "sweep", id: id.to_string() })
    }

    /// Where a sweep stands (with its results once finished).
    pub fn status(&self, id: &str) -> Result<SweepStatus, ServiceError> {
        let job = self.find(id)?;
        let results = lock(&job.results).clone();
        let state = match (&results, job.cancelled.load(Ordering::Relaxed)) {
            (_, true) => "cancelled",
            (Some(_), false) => "finished",
            (None, false) => "running",
        };
        Ok(SweepStatus {
            id: id.to_string(),
            total: job.total,
            done: job.done.load(Ordering::Relaxed),
            state,
            elapsed_s: job.started.elapsed().as_secs_f64(),
            results,
            flown: job.flown.clone(),
            keep: job.keep,
        })
    }

    /// Cancels a sweep: missions not yet started are skipped (reported as cancelled).
    pub fn cancel(&self, id: &str) -> Result<(), ServiceError> {
        self.find(id)?.cancelled.store(true, Ordering::Relaxed);
        Ok(())
    }

    /// Drops a sweep's record (cancelling it if still running).
    pub fn remove(&self, id: &str) -> Result<(), ServiceError> {
        let job = self.find(id)?;
        job.cancelled.store(true, Ordering::Relaxed);
        lock(&self.jobs).retain(|(k, _)| k != id);
        Ok(())
    }

    /// Cancels every running sweep (at shutdown, once no client can fetch their results):
    /// missions not yet started are skipped, and the sweeps end as `cancelled`. Returns how
    /// many were running.
    pub fn cancel_all(&self) -> usize {
        let jobs = lock(&self.jobs);
        let running: Vec<_> = jobs.iter().filter(|(_, j)| lock(&j.results).is_none()).collect();
        for (_, job) in &running {
            job.cancelled.store(true, Ordering::Relaxed);
        }
        running.len()
    }
}

/// [`super::run_sweep`] that skips the missions not yet started once `cancelled` is set.
fn run_sweep_cancellable(
    specs: &[MissionSpec],
    progress: &(dyn Fn(usize, usize) + Sync),
    cancelled: &AtomicBool,
    keep: Keep,
    pools: &Pools,
) -> Vec<Result<MissionResult, ServiceError>> {
    let keep = keeper(keep);
    // Missions are short (milliseconds), so checking between chunks is prompt enough (for
    // cancellation and for giving a core back to steps) and keeps run_sweep's own parallel
    // scheduling.
    const CHUNK: usize = 64;
    // One cache for the whole sweep, so a design is built once, not once per chunk.
    let designs = super::sweep_designs();
    let mut out = Vec::with_capacity(specs.len());
    for chunk in specs.chunks(CHUNK) {
        if cancelled.load(Ordering::Relaxed) {
            out.extend(chunk.iter().map(|_| Err(ServiceError::Cancelled)));
            continue;
        }
        let base = out.len();
        let total = specs.len();
        let offset_progress = |done: usize, _t: usize| progress(base + done, total);
        // Each chunk on the pool for now: all cores, or one fewer while sessions step.
        out.extend(pools.now().install(|| run_sweep_on(chunk, Some(&offset_progress), &designs, keep)));
    }
    out
}
