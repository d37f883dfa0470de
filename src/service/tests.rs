//! Session and sweep contracts: ids, exactly-once steps, unchanged state on rejection, limits.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::*;
use crate::model::FieldPath;
use crate::mpc::{ControllerKind, EstimatorKind, Settings, Status};

fn outputs() -> Vec<f64> {
    vec![0.0; 8]
}

fn step(k: u64) -> StepInput {
    StepInput { k, outputs: outputs(), state: None, reference: None, bounds: None }
}

/// A clock that moves only when told to.
#[derive(Clone)]
struct ManualClock {
    start: Instant,
    offset_ms: Arc<AtomicU64>,
}

impl Clock for ManualClock {
    fn now(&self) -> Instant {
        self.start + Duration::from_millis(self.offset_ms.load(Ordering::SeqCst))
    }
}

#[test]
fn ids_are_128_bit_hex_and_unique() {
    let s = Sessions::new(Limits::default());
    let a = s.create(SessionConfig::default()).unwrap();
    let b = s.create(SessionConfig::default()).unwrap();
    assert_eq!(a.id.len(), 32);
    assert!(a.id.chars().all(|c| c.is_ascii_hexdigit() && !c.is_ascii_uppercase()));
    assert_ne!(a.id, b.id);
    assert_eq!(a.secret.len(), 64);
    assert!(a.secret.chars().all(|c| c.is_ascii_hexdigit() && !c.is_ascii_uppercase()));
    assert_ne!(a.secret, b.secret);
    assert_eq!(a.info.id, a.id);
    assert_eq!(s.list().len(), 2);
}

#[test]
fn steps_advance_exactly_once_and_retries_return_the_cached_reply() {
    let s = Sessions::new(Limits::default());
    let id = s.create(SessionConfig::default()).unwrap();
    let r0 = s.step(&id.id, &id.secret, &step(0)).unwrap();
    let r1 = s.step(&id.id, &id.secret, &step(1)).unwrap();
    assert_eq!(s.get(&id.id, &id.secret).unwrap().next_k, 2);
    // Retrying index 1, even with different data, returns the same reply and does not advance.
    let mut again = step(1);
    again.outputs[0] = 5.0;
    assert_eq!(s.step(&id.id, &id.secret, &again).unwrap(), r1);
    assert_eq!(s.get(&id.id, &id.secret).unwrap().next_k, 2);
    // An earlier answered index (in the retry window) is that step's reply.
    assert_eq!(s.step(&id.id, &id.secret, &step(0)).unwrap(), r0);
    // Skipped indices are refused, naming k and the indices that would be answered.
    for k in [3, 100, u64::MAX] {
        let e = s.step(&id.id, &id.secret, &step(k)).unwrap_err();
        assert!(matches!(e, ServiceError::FailedPrecondition { .. }), "{e:?}");
        assert_eq!(e.field(), "k");
        assert!(e.to_string().contains("the next step index 2, or 0..=1 to retry"), "{e}");
    }
    assert_ne!(r0.u, r1.u);
    assert_eq!(r0.k, 0);
}

#[test]
fn a_rejected_step_leaves_the_session_as_it_was() {
    let s = Sessions::new(Limits::default());
    let a = s.create(SessionConfig::default()).unwrap();
    let b = s.create(SessionConfig::default()).unwrap();
    s.step(&a.id, &a.secret, &step(0)).unwrap();
    s.step(&b.id, &b.secret, &step(0)).unwrap();
    let bad = [
        (StepInput { outputs: vec![0.0; 7], ..step(1) }, "outputs"),
        (StepInput { outputs: vec![0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0], ..step(1) }, "outputs[2]"),
        (StepInput { state: Some(vec![0.0; 15]), ..step(1) }, "state"),
        (StepInput { reference: Some(StepReference::Setpoint(vec![1.0; 9])), ..step(1) }, "reference.setpoint"),
        (StepInput { reference: Some(StepReference::Preview(vec![])), ..step(1) }, "reference.preview"),
        (StepInput { reference: Some(StepReference::Preview(vec![vec![0.0; 8], vec![0.0; 3]])), ..step(1) }, "reference.preview[1]"),
    ];
    for (input, field) in bad {
        let e = s.step(&a.id, &a.secret, &input).unwrap_err();
        // As the transports name it: channels by index.
        assert_eq!(e.field().indexed(), field, "{e}");
    }
    // Session a took the same accepted steps as b, so they must still agree.
    assert_eq!(s.step(&a.id, &a.secret, &step(1)).unwrap().u, s.step(&b.id, &b.secret, &step(1)).unwrap().u);
}

#[test]
fn full_state_sessions_require_the_state() {
    let s = Sessions::new(Limits::default());
    let mut settings = Settings::tuned();
    settings.estimator = EstimatorKind::FullState;
    let id = s.create(SessionConfig { settings, ..SessionConfig::default() }).unwrap();
    let e = s.step(&id.id, &id.secret, &step(0)).unwrap_err();
    assert_eq!(e.field(), "state");
    let ok = s.step(&id.id, &id.secret, &StepInput { state: Some(vec![0.0; 16]), ..step(0) }).unwrap();
    assert_eq!(ok.k, 0);
}

#[test]
fn invalid_settings_are_refused_at_creation_by_field() {
    let s = Sessions::new(Limits::default());
    let mut settings = Settings::tuned();
    settings.nu = 20;
    let e = s.create(SessionConfig { settings, ..SessionConfig::default() }).unwrap_err();
    assert_eq!(e.field(), "controller.nu");
    assert!(s.is_empty());
}

#[test]
fn reset_and_delete() {
    let s = Sessions::new(Limits::default());
    let id = s.create(SessionConfig::default()).unwrap();
    let first = s.step(&id.id, &id.secret, &step(0)).unwrap();
    s.step(&id.id, &id.secret, &step(1)).unwrap();
    assert_eq!(s.reset(&id.id, &id.secret).unwrap().next_k, 0);
    let replay = s.step(&id.id, &id.secret, &step(0)).unwrap();
    assert_eq!((replay.u, replay.status), (first.u, first.status), "a reset session replays from the start");
    s.delete(&id.id, &id.secret).unwrap();
    assert!(matches!(s.get(&id.id, &id.secret), Err(ServiceError::NotFound { .. })));
    assert!(matches!(s.step(&id.id, &id.secret, &step(0)), Err(ServiceError::NotFound { .. })));
    assert!(matches!(s.delete(&id.id, &id.secret), Err(ServiceError::NotFound { .. })));
}

#[test]
fn the_session_limit_is_enforced() {
    let s = Sessions::new(Limits { max_sessions: 2, ..Limits::default() });
    s.create(SessionConfig::default()).unwrap();
    s.create(SessionConfig::default()).unwrap();
    let e = s.create(SessionConfig::default()).unwrap_err();
    assert!(matches!(e, ServiceError::ResourceExhausted { limit: 2, .. }), "{e:?}");
}

#[test]
fn the_session_limit_is_checked_before_the_controller_is_built() {
    // A sampling time of 10⁶ s passes every cheap check, but its design fails to build.
    let mut settings = Settings::tuned();
    settings.ts = 1e6;
    let build_fails = SessionConfig { settings, ..SessionConfig::default() };
    let s = Sessions::new(Limits { max_sessions: 1, ..Limits::default() });
    assert!(matches!(s.create(build_fails.clone()), Err(ServiceError::Controller(_))), "the build runs below the limit");
    s.create(SessionConfig::default()).unwrap();
    let e = s.create(build_fails).unwrap_err();
    assert!(matches!(e, ServiceError::ResourceExhausted { limit: 1, .. }), "built before the limit was checked: {e:?}");
    // Settings that fail their cheap check still say so at the limit.
    let mut settings = Settings::tuned();
    settings.ny = 100_000;
    assert_eq!(s.create(SessionConfig { settings, ..SessionConfig::default() }).unwrap_err().field(), "controller.ny");
    assert_eq!(s.len(), 1);
}

#[test]
fn a_design_past_the_size_limit_is_refused_before_it_is_built_naming_the_horizon() {
    let sized = |ny: usize, nu: usize| {
        let mut s = Settings::tuned();
        (s.ny, s.nu) = (ny, nu);
        s
    };
    // The estimate orders designs as their memory does (the default holds two: its own and
    // one on the shorter cable of its filter's bank).
    assert!(Settings::tuned().design_bytes() < 1 << 20, "{}", Settings::tuned().design_bytes());
    assert!(sized(50, 3).design_bytes() < 4 << 20, "{}", sized(50, 3).design_bytes());
    assert!(sized(200, 200).design_bytes() > 64 << 20, "{}", sized(200, 200).design_bytes());
    let s = Sessions::new(Limits::default());
    let big = SessionConfig { settings: sized(200, 200), ..SessionConfig::default() };
    let started = Instant::now();
    let e = s.create(big).unwrap_err();
    assert_eq!(e.field(), "controller.nu", "{e:?}");
    assert!(e.to_string().contains("MiB"), "{e}");
    // Refused from the estimate, not after a build of over a second.
    assert!(started.elapsed() < Duration::from_millis(500));
    assert_eq!(s.len(), 0);
    s.create(SessionConfig { settings: sized(50, 3), ..SessionConfig::default() }).unwrap();
    // A server may lower the limit; a long horizon alone then names ny.
    let tight = Sessions::new(Limits { max_design_bytes: 1 << 16, ..Limits::default() });
    let e = tight.create(SessionConfig { settings: sized(50, 3), ..SessionConfig::default() }).unwrap_err();
    assert_eq!(e.field(), "controller.ny", "{e:?}");
}

#[test]
fn a_mission_or_sweep_past_the_design_limit_is_refused_before_it_is_built() {
    let jobs = SweepJobs::new(WorkLimits::default());
    let mut big = MissionSpec::paper();
    (big.controller.ny, big.controller.nu) = (200, 200);
    big.mission.duration = 0.5;
    let started = Instant::now();
    let e = jobs.run_one(&big).unwrap_err();
    assert_eq!(e.field(), "controller.nu", "{e:?}");
    assert!(e.to_string().contains("MiB"), "{e}");
    let e = jobs.run_compare(&big).unwrap_err();
    assert_eq!(e.field(), "controller.nu", "{e:?}");
    let e = jobs.start(vec![short_spec(0.5), big], Keep::Summary).unwrap_err();
    assert_eq!(e.field(), "missions[1].controller.nu", "{e:?}");
    // From the estimate: three builds of over a second each would be far slower.
    assert!(started.elapsed() < Duration::from_millis(1500), "{:?}", started.elapsed());
}

#[test]
fn concurrent_creates_never_pass_the_limit() {
    let s = Sessions::new(Limits { max_sessions: 5, ..Limits::default() });
    let created = AtomicU64::new(0);
    let kept = std::sync::Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..4 {
            scope.spawn(|| {
                for _ in 0..10 {
                    if let Ok(new) = s.create(SessionConfig::default()) {
                        created.fetch_add(1, Ordering::SeqCst);
                        kept.lock().unwrap().push(new);
                    }
                }
            });
        }
    });
    assert_eq!(created.load(Ordering::SeqCst), 5);
    assert_eq!(s.len(), 5);
    // Every reserved place was handed back: deleting one lets exactly one more in.
    let any = kept.lock().unwrap().pop().unwrap();
    s.delete(&any.id, &any.secret).unwrap();
    s.create(SessionConfig::default()).unwrap();
    assert!(s.create(SessionConfig::default()).is_err());
}

#[test]
fn absurd_magnitudes_are_refused_by_field_before_they_reach_the_controller() {
    let s = Sessions::new(Limits::default());
    let mut reference = SessionConfig::default().reference;
    reference[4] = 1e300;
    let e = s.create(SessionConfig { reference, ..SessionConfig::default() }).unwrap_err();
    assert_eq!(e.field(), "reference.theta");
    assert_eq!(e.field().indexed(), "reference[4]");
    let id = s.create(SessionConfig::default()).unwrap();
    let big = |i: usize, v: f64| {
        let mut o = outputs();
        o[i] = v;
        o
    };
    let cases = [
        (StepInput { outputs: big(0, 1.7e308), ..step(0) }, "outputs[0]"),
        (StepInput { outputs: big(7, -(MAX_ABS_VALUE * 1.01)), ..step(0) }, "outputs[7]"),
        (StepInput { state: Some(vec![1e300; 16]), ..step(0) }, "state[0]"),
        (StepInput { reference: Some(StepReference::Setpoint(big(2, 1e300))), ..step(0) }, "reference.setpoint[2]"),
        (StepInput { reference: Some(StepReference::Preview(vec![outputs(), big(5, 1e300)])), ..step(0) }, "reference.preview[1][5]"),
    ];
    for (input, field) in cases {
        assert_eq!(s.step(&id.id, &id.secret, &input).unwrap_err().field().indexed(), field);
    }
    // The bound itself is accepted, and the reply is a number.
    let r = s.step(&id.id, &id.secret, &StepInput { outputs: big(0, MAX_ABS_VALUE), ..step(0) }).unwrap();
    assert!(r.u.iter().all(|u| u.is_finite()), "{:?}", r.u);
}

#[test]
fn a_malformed_retry_is_refused_and_the_largest_index_is_a_precondition_failure() {
    let s = Sessions::new(Limits::default());
    let id = s.create(SessionConfig::default()).unwrap();
    let first = s.step(&id.id, &id.secret, &step(0)).unwrap();
    // A retry of k = 0 answers the cached reply only when the request itself is valid.
    let e = s.step(&id.id, &id.secret, &StepInput { outputs: vec![0.0; 7], ..step(0) }).unwrap_err();
    assert_eq!(e.field(), "outputs");
    assert_eq!(s.step(&id.id, &id.secret, &step(0)).unwrap(), first);
    // k + 1 overflows here: it is a stale index like any other, not a panic.
    let e = s.step(&id.id, &id.secret, &step(u64::MAX)).unwrap_err();
    assert!(matches!(e, ServiceError::FailedPrecondition { .. }), "{e:?}");
    let fresh = s.create(SessionConfig::default()).unwrap();
    assert!(matches!(s.step(&fresh.id, &fresh.secret, &step(u64::MAX)), Err(ServiceError::FailedPrecondition { .. })));
    assert_eq!(s.get(&id.id, &id.secret).unwrap().next_k, 1);
}

#[test]
fn idle_sessions_are_evicted_after_the_ttl_and_used_ones_kept() {
    let clock = ManualClock { start: Instant::now(), offset_ms: Arc::new(AtomicU64::new(0)) };
    let s = Sessions::with_clock(Limits { idle_ttl: Duration::from_secs(60), ..Limits::default() }, clock.clone());
    let idle = s.create(SessionConfig::default()).unwrap();
    let busy = s.create(SessionConfig::default()).unwrap();
    clock.offset_ms.store(50_000, Ordering::SeqCst);
    s.step(&busy.id, &busy.secret, &step(0)).unwrap();
    assert_eq!(s.evict_idle(), 0);
    clock.offset_ms.store(61_000, Ordering::SeqCst);
    assert_eq!(s.evict_idle(), 1);
    assert!(s.get(&idle.id, &idle.secret).is_err());
    assert_eq!(s.get(&busy.id, &busy.secret).unwrap().idle, Duration::from_secs(11));
}

#[test]
fn a_deadline_is_reported_as_a_status() {
    let s = Sessions::new(Limits::default());
    let id = s.create(SessionConfig { deadline: Some(Duration::ZERO), ..SessionConfig::default() }).unwrap();
    let r = s.step(&id.id, &id.secret, &step(0)).unwrap();
    assert_eq!(r.status, Status::Deadline);
    assert_eq!(r.u[0], Settings::tuned().params.hover_thrust());
}

fn short_spec(seconds: f64) -> MissionSpec {
    let mut spec = MissionSpec::paper();
    spec.mission.duration = seconds;
    spec
}

#[test]
fn sweeps_run_in_the_background_and_report_progress_and_results() {
    let jobs = SweepJobs::new(WorkLimits::default());
    let specs: Vec<MissionSpec> = (0..5).map(|_| short_spec(0.5)).collect();
    let id = jobs.start(specs, Keep::Summary).unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    let status = loop {
        let st = jobs.status(&id).unwrap();
        assert!(st.done <= st.total);
        if st.state == "finished" {
            break st;
        }
        assert!(Instant::now() < deadline, "sweep did not finish");
        std::thread::sleep(Duration::from_millis(10));
    };
    assert_eq!(status.total, 5);
    assert_eq!(status.done, 5);
    let results = status.results.unwrap();
    assert_eq!(results.len(), 5);
    assert!(results.iter().all(|r| r.as_ref().is_ok_and(|r| r.termination.is_completed())));
    jobs.remove(&id).unwrap();
    assert!(jobs.status(&id).is_err());
}

#[test]
fn absurd_work_is_refused_before_it_starts() {
    let jobs = SweepJobs::new(WorkLimits::default());
    let e = jobs.run_one(&short_spec(1e9)).unwrap_err();
    assert_eq!(e.field(), "duration");
    let e = jobs.start(vec![], Keep::Summary).unwrap_err();
    assert_eq!(e.field(), "missions");
    let limits = WorkLimits { max_sweep_missions: 3, ..WorkLimits::default() };
    let jobs = SweepJobs::new(limits);
    let e = jobs.start((0..4).map(|_| short_spec(0.1)).collect(), Keep::Summary).unwrap_err();
    assert_eq!(e.field(), "missions");
    let e = jobs.start(vec![short_spec(0.1), short_spec(1e9)], Keep::Summary).unwrap_err();
    assert_eq!(e.field(), "missions[1].duration");
    // The count alone, for callers that have not decoded the missions yet.
    assert_eq!(limits.check_sweep_size(4).unwrap_err().field(), "missions");
    assert_eq!(limits.check_sweep_size(0).unwrap_err().field(), "missions");
    limits.check_sweep_size(3).unwrap();
}

/// The `at least N` an error's message proposes.
fn proposed(e: &ServiceError) -> usize {
    let text = e.to_string();
    let after = text.split("at least ").nth(1).unwrap_or_else(|| panic!("no `at least` in: {text}"));
    after.split(|c: char| !c.is_ascii_digit()).next().unwrap().parse().unwrap()
}

#[test]
fn a_result_over_the_budget_is_refused_naming_the_decimation_that_fits() {
    // 1 MiB: the paper's 10-s mission records about 0.4 MiB.
    let limits = WorkLimits { max_result_bytes: 1 << 20, ..WorkLimits::default() };
    let mut long = short_spec(60.0);
    let e = limits.check_mission(&long, &FieldPath::root()).unwrap_err();
    assert_eq!(e.field(), "record_every", "{e}");
    assert!(e.to_string().contains("--max-result-mb"), "{e}");
    // What it proposes fits, and one less does not (the samples are the same either way).
    let needed = proposed(&e);
    long.mission.record_every = needed;
    limits.check_mission(&long, &FieldPath::root()).unwrap();
    long.mission.record_every = needed - 1;
    assert_eq!(limits.check_mission(&long, &FieldPath::root()).unwrap_err().field(), "record_every");
    // A comparison holds three results: a mission may fit alone and not as three.
    let twenty = short_spec(20.0);
    limits.check_mission(&twenty, &FieldPath::root()).unwrap();
    let three = [ControllerKind::Mpc, ControllerKind::MpcUnconstrained, ControllerKind::Lqr];
    let e = limits.check_compare(&twenty, &three).unwrap_err();
    assert_eq!(e.field(), "record_every");
    assert!(proposed(&e) > twenty.mission.record_every && e.to_string().contains("each of 3"), "{e}");
    // The nonlinear law records ten times the samples (Ts = 0.01 s): a budget that two
    // flights at Ts = 0.1 s fit (600 samples each) is refused when one of them is it.
    let per_sample = crate::sim::Recorded::SAMPLE_BYTES;
    let samples = WorkLimits { max_result_bytes: 4000 * per_sample, ..WorkLimits::default() };
    let mut minute = short_spec(60.0);
    minute.mission.record_every = 60_000;
    samples.check_compare(&minute, &[ControllerKind::Mpc, ControllerKind::Lqr]).unwrap();
    let e = samples.check_compare(&minute, &[ControllerKind::Mpc, ControllerKind::Nonlinear]).unwrap_err();
    assert_eq!(e.field(), "duration", "{e}");
    assert!(e.to_string().contains("each of 2"), "{e}");
    // When the controller samples alone are over (36,000 at Ts = 0.1 s), no decimation
    // helps: the duration is named.
    let e = limits.check_mission(&short_spec(3600.0), &FieldPath::root()).unwrap_err();
    assert_eq!(e.field(), "duration", "{e}");
    // In a sweep, the mission is named inside the list.
    let jobs = SweepJobs::new(limits);
    let e = jobs.start(vec![short_spec(0.1), short_spec(60.0)], Keep::Summary).unwrap_err();
    assert_eq!(e.field(), "missions[1].record_every");
    // Missions that fit one by one may not fit together when the sweep keeps trajectories; a
    // sweep that keeps the metrics only is not limited by their sum.
    let many: Vec<MissionSpec> = (0..4).map(|_| short_spec(10.0)).collect();
    assert_eq!(jobs.start(many.clone(), Keep::Trajectories).unwrap_err().field(), "missions");
    let id = jobs.start(many, Keep::Summary).unwrap();
    jobs.remove(&id).unwrap();
}

#[test]
fn a_summary_sweep_drops_the_recordings_and_a_trajectory_sweep_keeps_them() {
    let jobs = SweepJobs::new(WorkLimits::default());
    for keep in [Keep::Summary, Keep::Trajectories] {
        let id = jobs.start(vec![short_spec(0.3), short_spec(0.2)], keep).unwrap();
        let deadline = Instant::now() + Duration::from_secs(60);
        let status = loop {
            let st = jobs.status(&id).unwrap();
            if st.results.is_some() {
                break st;
            }
            assert!(Instant::now() < deadline, "sweep did not finish");
            std::thread::sleep(Duration::from_millis(10));
        };
        assert_eq!(status.keep, keep);
        for r in status.results.unwrap().iter() {
            let r = r.as_ref().unwrap();
            assert!(r.termination.is_completed() && r.metrics.solver.samples > 0, "{keep:?}");
            let kept = !r.trajectory.is_empty() && !r.samples.is_empty();
            let dropped = r.trajectory.is_empty() && r.samples.is_empty();
            assert!(if keep == Keep::Trajectories { kept } else { dropped }, "{keep:?}");
        }
        jobs.remove(&id).unwrap();
    }
}

#[test]
fn too_many_running_sweeps_are_refused() {
    let jobs = SweepJobs::new(WorkLimits { max_running_sweeps: 1, ..WorkLimits::default() });
    let id = jobs.start((0..200).map(|_| short_spec(1.0)).collect(), Keep::Summary).unwrap();
    let e = jobs.start(vec![short_spec(0.1)], Keep::Summary).unwrap_err();
    assert!(matches!(e, ServiceError::ResourceExhausted { .. }), "{e:?}");
    jobs.cancel(&id).unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let st = jobs.status(&id).unwrap();
        if st.results.is_some() {
            assert_eq!(st.state, "cancelled");
            let cancelled = st.results.unwrap().iter().filter(|r| matches!(r, Err(ServiceError::Cancelled))).count();
            assert!(cancelled > 0, "cancelling skipped no mission");
            break;
        }
        assert!(Instant::now() < deadline);
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn a_session_answers_only_to_its_own_secret() {
    let s = Sessions::new(Limits::default());
    let a = s.create(SessionConfig::default()).unwrap();
    let b = s.create(SessionConfig::default()).unwrap();
    s.step(&a.id, &a.secret, &step(0)).unwrap();
    let before = s.get(&a.id, &a.secret).unwrap();
    for secret in [b.secret.as_str(), "", &a.secret[..63], &a.secret.to_uppercase()] {
        let denied = |r: Result<(), ServiceError>| {
            let e = r.unwrap_err();
            assert!(matches!(&e, ServiceError::PermissionDenied { id } if *id == a.id), "{e:?}");
            assert_eq!(e.field(), "secret");
        };
        denied(s.get(&a.id, secret).map(|_| ()));
        denied(s.step(&a.id, secret, &step(1)).map(|_| ()));
        denied(s.step(&a.id, secret, &step(0)).map(|_| ()));
        denied(s.reset(&a.id, secret).map(|_| ()));
        denied(s.delete(&a.id, secret));
    }
    let after = s.get(&a.id, &a.secret).unwrap();
    assert_eq!((after.next_k, after.last_status), (before.next_k, before.last_status));
    // An unknown id is still "not found", whatever the secret.
    assert!(matches!(s.get("0123", &a.secret), Err(ServiceError::NotFound { .. })));
    s.delete(&a.id, &a.secret).unwrap();
    assert_eq!(s.len(), 1);
}

/// A scratch store file, removed when dropped.
struct TempStore(std::path::PathBuf);

impl TempStore {
    fn new(name: &str) -> Self {
        let p = std::env::temp_dir().join(format!("payload-mpc-sessions-{}-{name}.redb", std::process::id()));
        let _ = std::fs::remove_file(&p);
        Self(p)
    }
}

impl Drop for TempStore {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Measurements that depend on k and on the previous input, as a plant's would, so that a
/// restored estimator or previous input that differed by one bit would show in the inputs.
fn closed_loop_input(k: u64, last_u: Option<&crate::model::Input>) -> StepInput {
    let t = k as f64 * 0.1;
    let push = last_u.map_or(0.0, |u| (u[0] - 4.2) * 1e-3 + u[2] * 1e-1);
    let outputs = vec![0.3 * t.min(2.0) + push, 0.5 * t.min(2.0), 0.8 * t.min(3.0), 0.0, push, -push, 0.02 * t.sin(), 0.03 * t.cos()];
    StepInput { k, outputs, state: None, reference: None, bounds: None }
}

fn same_reply(a: &StepReply, b: &StepReply) -> bool {
    // The solve time is a measurement of this run; everything else must match to the bit.
    let bits = |r: &StepReply| {
        let mut v: Vec<u64> = r.u.iter().chain(r.body_torques.iter()).map(|x| x.to_bits()).collect();
        v.extend(r.diagnostics.d_hat.iter().chain(r.diagnostics.du.iter()).map(|x| x.to_bits()));
        v
    };
    a.k == b.k
        && a.status == b.status
        && a.diagnostics.path == b.diagnostics.path
        && a.diagnostics.active == b.diagnostics.active
        && a.diagnostics.iterations == b.diagnostics.iterations
        && bits(a) == bits(b)
}

#[test]
fn durable_sessions_come_back_after_a_restart_and_step_bit_identically() {
    for estimator in [EstimatorKind::Kalman, EstimatorKind::IndependentModel] {
        let store = TempStore::new(&format!("restart-{}", estimator.name()));
        let mut settings = Settings::tuned();
        settings.estimator = estimator;
        let config = SessionConfig { settings, ..SessionConfig::default() };
        // The uninterrupted run, in memory.
        let mem = Sessions::new(Limits::default());
        let m = mem.create(config.clone()).unwrap();
        let mut reference = Vec::new();
        for k in 0..60 {
            let input = closed_loop_input(k, reference.last().map(|r: &StepReply| &r.u));
            reference.push(mem.step(&m.id, &m.secret, &input).unwrap());
        }
        assert!(reference.iter().any(|r| !r.diagnostics.active.is_empty()), "the run never reached a constraint");
        // The same run, stopped after step 29 and continued by a second store on the file.
        let (id, secret, answered) = {
            let durable = Sessions::durable(Limits::default(), SystemClock, &store.0).unwrap();
            let d = durable.create(config.clone()).unwrap();
            let mut last = None;
            for k in 0..30 {
                let r = durable.step(&d.id, &d.secret, &closed_loop_input(k, last.as_ref().map(|r: &StepReply| &r.u))).unwrap();
                assert!(same_reply(&r, &reference[k as usize]), "k = {k} differs before the restart");
                last = Some(r);
            }
            (d.id, d.secret, last.unwrap())
        };
        let durable = Sessions::durable(Limits::default(), SystemClock, &store.0).unwrap();
        let info = durable.get(&id, &secret).unwrap();
        assert_eq!((info.next_k, info.settings), (30, config.settings.clone()));
        assert!(matches!(durable.get(&id, "wrong"), Err(ServiceError::PermissionDenied { .. })), "the secret survives");
        // The retry of the last acknowledged step is the cached reply, solve time included.
        let retry = durable.step(&id, &secret, &closed_loop_input(29, Some(&reference[28].u))).unwrap();
        assert_eq!(retry, answered);
        for k in 30..60 {
            let r = durable.step(&id, &secret, &closed_loop_input(k, Some(&reference[k as usize - 1].u))).unwrap();
            assert!(same_reply(&r, &reference[k as usize]), "{estimator:?}: k = {k} differs after the restart");
        }
    }
}

#[test]
fn every_reply_in_the_window_can_be_retried_also_after_a_restart_and_older_ones_are_refused() {
    let store = TempStore::new("window");
    let steps = REPLY_WINDOW as u64 + 20;
    let (id, secret, answered) = {
        let s = Sessions::durable(Limits::default(), SystemClock, &store.0).unwrap();
        let a = s.create(SessionConfig::default()).unwrap();
        let mut answered: Vec<StepReply> = Vec::new();
        for k in 0..steps {
            answered.push(s.step(&a.id, &a.secret, &closed_loop_input(k, answered.last().map(|r| &r.u))).unwrap());
        }
        (a.id, a.secret, answered)
    };
    // A pipelining client that lost its connection (or the server) resumes from whatever it
    // last received: every one of the last REPLY_WINDOW replies comes back exactly, solve time
    // included, and nothing advances.
    let oldest = steps - REPLY_WINDOW as u64;
    for restarted in [false, true] {
        let s = Sessions::durable(Limits::default(), SystemClock, &store.0).unwrap();
        for k in oldest..steps {
            let again = s.step(&id, &secret, &closed_loop_input(k, None)).unwrap();
            assert_eq!(again, answered[k as usize], "k = {k} (restarted twice: {restarted})");
        }
        for k in [0, oldest - 1] {
            let e = s.step(&id, &secret, &step(k)).unwrap_err();
            let expected = format!("the next step index {steps}, or {oldest}..={} to retry", steps - 1);
            assert!(e.field() == "k" && e.to_string().contains(&expected), "k = {k}: {e}");
        }
        assert_eq!(s.get(&id, &secret).unwrap().next_k, steps);
    }
    // A reset forgets them: the indices start again from 0, and none of the old is answered.
    let s = Sessions::durable(Limits::default(), SystemClock, &store.0).unwrap();
    s.reset(&id, &secret).unwrap();
    let e = s.step(&id, &secret, &step(5)).unwrap_err();
    assert!(e.to_string().contains("the next step index 0"), "{e}");
    drop(s);
    let s = Sessions::durable(Limits::default(), SystemClock, &store.0).unwrap();
    assert!(s.step(&id, &secret, &step(steps - 1)).is_err(), "a reset's forgotten replies came back after a restart");
}

#[test]
fn a_gap_in_the_kept_replies_is_refused_at_restart_naming_the_session() {
    use redb::ReadableDatabase as _;
    let store = TempStore::new("reply-gap");
    let id = {
        let s = Sessions::durable(Limits::default(), SystemClock, &store.0).unwrap();
        let a = s.create(SessionConfig::default()).unwrap();
        for k in 0..5 {
            s.step(&a.id, &a.secret, &step(k)).unwrap();
        }
        a.id
    };
    // Drop the reply of step 2 (its record and tag are valid; the set is not).
    {
        let db = redb::Database::create(&store.0).unwrap();
        let replies = redb::TableDefinition::<(&str, u64), &[u8]>::new("replies");
        assert!(db.begin_read().unwrap().open_table(replies).unwrap().get((id.as_str(), 2)).unwrap().is_some());
        let txn = db.begin_write().unwrap();
        txn.open_table(replies).unwrap().remove((id.as_str(), 2)).unwrap();
        txn.commit().unwrap();
    }
    let e = Sessions::durable(Limits::default(), SystemClock, &store.0).unwrap_err();
    assert!(e.reason.contains(&format!("session {id}")), "{e}");
    assert!(e.reason.contains("[0, 1, 3, 4]") && e.reason.contains("ending at step 4"), "{e}");
}

#[test]
fn a_change_the_store_cannot_record_is_refused_and_not_applied() {
    let store = TempStore::new("closed");
    let s = Sessions::durable(Limits::default(), SystemClock, &store.0).unwrap();
    let a = s.create(SessionConfig::default()).unwrap();
    let first = s.step(&a.id, &a.secret, &step(0)).unwrap();
    s.close_store();
    for e in [
        s.step(&a.id, &a.secret, &step(1)).map(|_| ()),
        s.reset(&a.id, &a.secret).map(|_| ()),
        s.delete(&a.id, &a.secret),
        s.create(SessionConfig::default()).map(|_| ()),
    ] {
        assert!(matches!(e, Err(ServiceError::Unavailable(_))), "{e:?}");
    }
    let info = s.get(&a.id, &a.secret).unwrap();
    assert_eq!((info.next_k, s.len()), (1, 1), "a refused change was applied");
    // The retry of the recorded step still answers from memory, unchanged.
    assert_eq!(s.step(&a.id, &a.secret, &step(0)).unwrap(), first);
    drop(s);
    // And the file holds the session as last acknowledged.
    let again = Sessions::durable(Limits::default(), SystemClock, &store.0).unwrap();
    assert_eq!(again.get(&a.id, &a.secret).unwrap().next_k, 1);
}

#[test]
fn deleted_and_evicted_sessions_do_not_come_back() {
    let store = TempStore::new("evict");
    let clock = ManualClock { start: Instant::now(), offset_ms: Arc::new(AtomicU64::new(0)) };
    let (gone, evicted, kept) = {
        let s = Sessions::durable(Limits { idle_ttl: Duration::from_secs(10), ..Limits::default() }, clock.clone(), &store.0).unwrap();
        let gone = s.create(SessionConfig::default()).unwrap();
        let evicted = s.create(SessionConfig::default()).unwrap();
        s.delete(&gone.id, &gone.secret).unwrap();
        clock.offset_ms.store(8_000, Ordering::SeqCst);
        let kept = s.create(SessionConfig::default()).unwrap();
        clock.offset_ms.store(16_000, Ordering::SeqCst);
        assert_eq!(s.evict_idle(), 1);
        (gone, evicted, kept)
    };
    let s = Sessions::durable(Limits::default(), SystemClock, &store.0).unwrap();
    assert_eq!(s.len(), 1);
    assert!(s.get(&kept.id, &kept.secret).is_ok());
    assert!(matches!(s.get(&gone.id, &gone.secret), Err(ServiceError::NotFound { .. })));
    assert!(matches!(s.get(&evicted.id, &evicted.secret), Err(ServiceError::NotFound { .. })));
}

#[test]
fn an_instance_name_prefixes_session_and_sweep_ids() {
    let svc = Service::default().with_instance("edge-2").unwrap();
    let s = svc.sessions.create(SessionConfig::default()).unwrap();
    let (name, rest) = s.id.split_once('.').unwrap();
    assert_eq!((name, rest.len()), ("edge-2", 32));
    svc.sessions.step(&s.id, &s.secret, &step(0)).unwrap();
    let sweep = svc.jobs.start(vec![short_spec(0.1)], Keep::Summary).unwrap();
    assert!(sweep.starts_with("edge-2.") && sweep.len() == 39, "{sweep}");
    for bad in ["", "Edge", "a.b", "a_b", &"x".repeat(33)] {
        let e = Service::default().with_instance(bad).unwrap_err();
        assert_eq!(e.field(), "instance", "{bad:?}");
    }
    // A handle already shared cannot be renamed (its ids are out).
    let shared = Service::default();
    let _other = shared.clone();
    assert!(shared.with_instance("late").is_err());
}

#[test]
fn sweeps_use_every_core_until_a_session_steps_then_give_one_back() {
    let work = WorkLimits { sweep_threads: 3, sweep_threads_stepping: 1, ..WorkLimits::default() };
    let service = Service::new(Limits::default(), work);
    assert_eq!(service.jobs.threads_now(), 3, "no session: every sweep thread");
    let created = service.sessions.create(SessionConfig::default()).unwrap();
    assert_eq!(service.jobs.threads_now(), 3, "creating a session is not stepping");
    let input = StepInput { k: 0, outputs: vec![0.0; 8], state: None, reference: None, bounds: None };
    service.sessions.step(&created.id, &created.secret, &input).unwrap();
    assert_eq!(service.jobs.threads_now(), 1, "a session steps: the sweeps give cores back");
    // A sweep started now still runs (on the smaller pool) and finishes.
    let id = service.jobs.start(vec![short_spec(0.5), short_spec(0.5)], Keep::Summary).unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    while service.jobs.status(&id).unwrap().results.is_none() {
        assert!(Instant::now() < deadline, "the sweep did not finish");
        std::thread::sleep(Duration::from_millis(10));
    }
    // The window: stepping until STEPPING_WINDOW after the last step, not stepping before any.
    let a = Activity::default();
    assert!(!a.stepping_at(Instant::now()));
    let before = Instant::now();
    a.step();
    assert!(a.stepping_at(Instant::now()));
    assert!(!a.stepping_at(before + STEPPING_WINDOW + Duration::from_millis(50)));
}

#[test]
fn the_nonlinear_law_swings_less_and_settles_later_than_the_mpc_as_the_paper_reports() {
    // The paper's Figure 3 / Table 3 trade-off, on the paper scenario from outputs alone.
    let results = run_compare(&MissionSpec::paper()).unwrap();
    let kinds: Vec<_> = results.iter().map(|(k, _)| *k).collect();
    assert_eq!(kinds, COMPARED);
    let of = |kind| &results.iter().find(|(k, _)| *k == kind).unwrap().1;
    let (mpc, nl) = (of(ControllerKind::Mpc), of(ControllerKind::Nonlinear));
    assert!(nl.termination.is_completed(), "{:?}", nl.termination);
    // It ran at its own rate: ten samples per MPC sample.
    assert_eq!(nl.samples.len(), 10 * mpc.samples.len());
    let (a, b) = (nl.metrics.max_swing.alpha, nl.metrics.max_swing.beta);
    assert!(a < 0.6 * mpc.metrics.max_swing.alpha && b < 0.7 * mpc.metrics.max_swing.beta, "swing {a}, {b}");
    for (axis, n, m) in [
        ("x", nl.metrics.settling_time.x, mpc.metrics.settling_time.x),
        ("y", nl.metrics.settling_time.y, mpc.metrics.settling_time.y),
        ("z", nl.metrics.settling_time.z, mpc.metrics.settling_time.z),
    ] {
        let (n, m) = (n.unwrap(), m.unwrap());
        assert!(n > m + 1.0 && n < 6.0, "{axis}: settles in {n} s against the MPC's {m} s");
    }
    // Pinned (docs/model.md §7; README's comparison table).
    assert!((a - 0.0545).abs() < 0.002 && (b - 0.1086).abs() < 0.003, "swing {a}, {b}");
}

#[test]
fn the_nonlinear_law_is_offset_free_under_steady_forces_from_outputs() {
    // The Kalman filter's disturbance states, read as forces on the vehicle and the payload
    // (mpc::nonlinear::forces), are cancelled: no standing error where an uncompensated law
    // would stand off by F / ((M+m) ω²), 0.46 m for 0.2 N.
    for (vehicle, payload) in [([0.2, -0.1, 0.0], [0.0; 3]), ([0.0; 3], [0.01, 0.0, 0.0]), ([0.1, 0.0, 0.0], [0.0, -0.01, 0.0])] {
        let mut spec = MissionSpec::paper().with_kind(ControllerKind::Nonlinear);
        spec.mission.duration = 15.0;
        spec.mission.wind.mean = vehicle;
        spec.mission.wind.payload_mean = payload;
        let r = run_mission(&spec).unwrap();
        assert!(r.termination.is_completed(), "{:?}", r.termination);
        let x = r.final_state;
        let error = [x[0] - 1.0, x[2] - 2.0, x[4] - 3.0];
        assert!(error.iter().all(|e| e.abs() < 2e-3), "{vehicle:?} / {payload:?}: error {error:?}");
    }
}

#[test]
fn one_link_reproduces_the_rigid_cable_and_ten_links_keep_the_paper_promise() {
    let rigid = run_mission(&MissionSpec::paper()).unwrap();
    let mut one = MissionSpec::paper();
    one.mission.cable = crate::sim::Cable::Links { links: 1, mass: 0.0 };
    let one = run_mission(&one).unwrap();
    let gap = rigid
        .trajectory
        .states
        .iter()
        .zip(&one.trajectory.states)
        .map(|(a, b)| (a - b).amax())
        .fold(0.0, f64::max);
    assert!(gap < 1e-6, "one massless link flies {gap} from the rigid plant over the mission");
    // Ten links with 3 g of cable: the chord's swing and the settling (docs/robustness.md).
    keeps_the_paper_promise(crate::sim::Cable::Links { links: 10, mass: 0.003 });
}

/// Flies the paper scenario on `cable` and checks the suite's flexible-cable promise: it
/// completes, the swing stays within 1.1× the bounds, and x, y, z settle within 4 s.
fn keeps_the_paper_promise(cable: crate::sim::Cable) -> crate::sim::MissionResult {
    let mut spec = MissionSpec::paper();
    spec.mission.cable = cable;
    let r = run_mission(&spec).unwrap();
    assert!(r.termination.is_completed(), "{cable:?}: {:?}", r.termination);
    let m = &r.metrics;
    assert!(m.max_swing.alpha <= 1.1 * 0.1047 && m.max_swing.beta <= 1.1 * 0.1745, "{cable:?}: {:?}", m.max_swing);
    for t in [m.settling_time.x, m.settling_time.y, m.settling_time.z] {
        assert!(t.is_some_and(|t| t <= 4.0), "{cable:?}: {:?}", m.settling_time);
    }
    r
}

#[test]
fn a_chain_pushed_down_faster_than_it_falls_goes_slack_and_says_so() {
    // 10 N down on the vehicle: more than full thrust and its weight together, so the vehicle
    // falls faster than the payload and the cable cannot pull.
    let mut spec = MissionSpec::paper();
    spec.mission.duration = 0.5;
    spec.mission.cable = crate::sim::Cable::Links { links: 10, mass: 0.003 };
    spec.mission.wind.mean = [0.0, 0.0, -10.0];
    let r = run_mission(&spec).unwrap();
    assert!(r.cable.slack_time > 0.1 && r.cable.min_tension < 0.0, "{:?}", r.cable);
    assert!(!r.cable.slack_intervals.is_empty());
}

#[test]
fn elastic_links_keep_the_paper_promise_but_cannot_push() {
    // A rope of 300 N/m (1 mm of stretch under the payload) and a bungee of 20 N/m (1.5 cm),
    // 10 links of 3 g, damped at 5 % of critical: the swing and the settling of the paper
    // scenario hold (docs/robustness.md). The rigid model's tension falls to 0.045 N when the
    // controller stops the climb; elastic links ring about it and go slack for moments, and
    // never pull with a negative tension.
    for stiffness in [300.0, 20.0] {
        let damping = crate::sim::default_damping(stiffness, MissionSpec::paper().mission.plant.payload_mass);
        let r = keeps_the_paper_promise(crate::sim::Cable::Elastic { links: 10, mass: 0.003, stiffness, damping });
        assert_eq!(r.cable.min_tension, 0.0, "{stiffness} N/m: {:?}", r.cable);
        assert!(r.cable.slack_time > 0.0 && r.cable.slack_time < 0.5, "{stiffness} N/m: {:?}", r.cable);
    }
    // Pushed down faster than it falls, the elastic cable is slack most of the time, at zero
    // tension where the inextensible chain reports a push (a_chain_pushed_down_…).
    let mut spec = MissionSpec::paper();
    spec.mission.duration = 0.5;
    spec.mission.cable = crate::sim::Cable::Elastic { links: 10, mass: 0.003, stiffness: 300.0, damping: 0.5 };
    spec.mission.wind.mean = [0.0, 0.0, -10.0];
    let r = run_mission(&spec).unwrap();
    assert!(r.cable.slack_time > 0.3 && r.cable.min_tension == 0.0, "{:?}", r.cable);
}
