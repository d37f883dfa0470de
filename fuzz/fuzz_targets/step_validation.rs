//! Fuzzes the step validation path: sessions from a small menu of controllers, then a
//! sequence of arbitrary steps (any `k`, vectors of any length holding any `f64`, optional
//! state, optional setpoint or preview of any rows) and resets through `service::Sessions`.
//!
//! Invariants: no panic; a refused step leaves `next_k` (and the last status) as it was, and
//! the session answers its next accepted step exactly (bit for bit) as a twin store that was
//! fed only the accepted steps; a step whose vectors break the service's contract (lengths,
//! |value| <= 1e6, preview rows) or whose `k` is neither next nor in the retry window is
//! refused; an accepted retry of step k is step k's reply again; every accepted reply has a
//! finite input.
#![no_main]

use arbitrary::Arbitrary;
use libfuzzer_sys::fuzz_target;
use payload_mpc::model::Output;
use payload_mpc::mpc::{Constraints, ControllerKind, EstimatorKind, Settings, SolverKind};
use payload_mpc::service::{
    Limits, NewSession, ServiceError, SessionConfig, Sessions, StepInput, StepReference, StepReply, MAX_ABS_VALUE,
    REPLY_WINDOW,
};

/// Preview limit of the fuzzed store: small, so the fuzzer crosses it cheaply.
const MAX_PREVIEW: usize = 6;
/// Most operations per input: enough for estimator state to build up, few enough for speed.
const MAX_OPS: usize = 48;

/// A number: mostly flight-sized, sometimes at or past the service's limit, sometimes any bits.
#[derive(Arbitrary, Debug, Clone, Copy)]
enum Num {
    /// In ±32.767, millimetre steps.
    Small(i16),
    /// One of the values at the edges (see `special`).
    Special(u8),
    /// Any bit pattern.
    Raw(f64),
}

impl Num {
    fn value(self) -> f64 {
        match self {
            Num::Small(i) => f64::from(i) / 1000.0,
            Num::Special(i) => {
                const S: [f64; 14] = [
                    f64::NAN,
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                    MAX_ABS_VALUE,
                    -MAX_ABS_VALUE,
                    1_000_000.000_000_1,
                    -0.0,
                    f64::MAX,
                    f64::MIN,
                    f64::MIN_POSITIVE,
                    5e-324,
                    1e300,
                    1e-300,
                    0.1047,
                ];
                S[usize::from(i) % S.len()]
            }
            Num::Raw(x) => x,
        }
    }
}

/// A vector: mostly of the right length, sometimes of any length.
#[derive(Arbitrary, Debug, Clone)]
enum Vector<const N: usize> {
    Exact([Num; N]),
    Any(Vec<Num>),
}

impl<const N: usize> Vector<N> {
    fn values(&self) -> Vec<f64> {
        match self {
            Vector::Exact(v) => v.iter().map(|n| n.value()).collect(),
            Vector::Any(v) => v.iter().map(|n| n.value()).collect(),
        }
    }
}

#[derive(Arbitrary, Debug, Clone)]
enum Reference {
    Setpoint(Vector<8>),
    Preview(Vec<Vector<8>>),
}

#[derive(Arbitrary, Debug, Clone, Copy)]
enum K {
    Next,
    Retry,
    Offset(i8),
    Raw(u64),
}

#[derive(Arbitrary, Debug, Clone)]
struct Step {
    second: bool,
    k: K,
    outputs: Vector<8>,
    state: Option<Vector<16>>,
    reference: Option<Reference>,
}

#[derive(Arbitrary, Debug, Clone)]
enum Op {
    Step(Step),
    /// `1 + steps % 16` well-formed steps in a row (outputs drifting by `drift` mm a step, a
    /// state given): coverage alone does not reward depth, and the fuzzed steps should also
    /// meet sessions whose estimator and previous input have moved.
    Fly {
        second: bool,
        steps: u8,
        drift: i8,
    },
    Reset {
        second: bool,
    },
}

/// A controller from a small menu: bounded so that a design takes a millisecond, not seconds.
#[derive(Arbitrary, Debug, Clone)]
struct Choice {
    paper: bool,
    kind: u8,
    estimator: u8,
    solver: u8,
    ny: u8,
    nu: u8,
    hard_outputs: bool,
    rates: bool,
    disturbance_states: bool,
    reference: Option<[Num; 8]>,
}

impl Choice {
    fn config(&self) -> SessionConfig {
        let mut s = if self.paper { Settings::paper() } else { Settings::tuned() };
        s.kind =
            [ControllerKind::Mpc, ControllerKind::MpcUnconstrained, ControllerKind::Lqr][usize::from(self.kind) % 3];
        s.estimator = [EstimatorKind::Kalman, EstimatorKind::IndependentModel, EstimatorKind::FullState]
            [usize::from(self.estimator) % 3];
        s.solver = [SolverKind::Auto, SolverKind::Clarabel, SolverKind::ActiveSet][usize::from(self.solver) % 3];
        s.ny = 1 + usize::from(self.ny) % 16;
        s.nu = 1 + usize::from(self.nu) % s.ny.min(4);
        s.constraints.outputs.soft = !self.hard_outputs;
        if self.rates {
            let p = s.params;
            let c = Constraints::paper(&p);
            s.constraints.rates.lower = c.inputs.lower.map(|v| v / 10.0);
            s.constraints.rates.upper = c.inputs.upper.map(|v| v / 10.0 + 0.01);
        }
        s.kalman.disturbance_states = self.disturbance_states;
        let mut config = SessionConfig { settings: s, ..SessionConfig::default() };
        if let Some(r) = self.reference {
            config.reference = Output::from_iterator(r.iter().map(|n| n.value()));
        }
        config
    }
}

#[derive(Arbitrary, Debug, Clone)]
struct Input {
    first: Choice,
    second: Option<Choice>,
    ops: Vec<Op>,
}

fn in_range(v: &[f64], n: usize) -> bool {
    v.len() == n && v.iter().all(|x| x.is_finite() && x.abs() <= MAX_ABS_VALUE)
}

/// Whether the vectors of `input` keep the service's contract (the `k` aside).
fn well_formed(input: &StepInput) -> bool {
    in_range(&input.outputs, 8)
        && input.state.as_ref().is_none_or(|s| in_range(s, 16))
        && match &input.reference {
            None => true,
            Some(StepReference::Setpoint(v)) => in_range(v, 8),
            Some(StepReference::Preview(rows)) => {
                (1..=MAX_PREVIEW).contains(&rows.len()) && rows.iter().all(|r| in_range(r, 8))
            }
        }
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn assert_same(a: &StepReply, b: &StepReply, input: &StepInput) {
    assert_eq!(a.k, b.k);
    assert_eq!(bits(a.u.as_slice()), bits(b.u.as_slice()), "u differs from the twin's for {input:?}: {a:?} vs {b:?}");
    assert_eq!(bits(&a.body_torques), bits(&b.body_torques));
    assert_eq!(a.status, b.status, "status differs from the twin's for {input:?}");
    assert_eq!(bits(a.diagnostics.d_hat.as_slice()), bits(b.diagnostics.d_hat.as_slice()));
    assert_eq!(bits(a.diagnostics.du.as_slice()), bits(b.diagnostics.du.as_slice()));
    assert_eq!(a.diagnostics.path, b.diagnostics.path);
    assert_eq!(a.diagnostics.iterations, b.diagnostics.iterations);
}

fn limits() -> Limits {
    Limits { max_sessions: 4, max_preview: MAX_PREVIEW, ..Limits::default() }
}

/// One session in both stores (id and secret of each), and the replies of its steps since its
/// creation or last reset (index = k).
struct Pair {
    main: NewSession,
    twin: NewSession,
    answered: Vec<StepReply>,
}

/// Steps `pair` in `main` and, when accepted, in `twin`, checking every invariant.
fn apply(main: &Sessions, twin: &Sessions, pair: &mut Pair, input: &StepInput) {
    let before = main.get(&pair.main.id, &pair.main.secret).unwrap();
    let (next, k) = (before.next_k, input.k);
    let window = pair.answered.len().min(REPLY_WINDOW) as u64;
    let is_retry = k < next && next - k <= window;
    match main.step(&pair.main.id, &pair.main.secret, input) {
        Ok(reply) => {
            assert!(well_formed(input), "accepted a malformed step {input:?}");
            assert!(k == next || is_retry, "accepted k = {k} with next_k = {next}");
            assert!(reply.u.iter().all(|x| x.is_finite()), "non-finite u {reply:?} for {input:?}");
            assert_eq!(main.get(&pair.main.id, &pair.main.secret).unwrap().next_k, if k == next { next + 1 } else { next });
            if k != next {
                assert_same(&reply, &pair.answered[k as usize], input);
            }
            let twin_reply = twin
                .step(&pair.twin.id, &pair.twin.secret, input)
                .unwrap_or_else(|e| panic!("the twin refused {input:?}, which was accepted: {e}"));
            assert_same(&reply, &twin_reply, input);
            if k == next {
                pair.answered.push(reply);
            }
        }
        Err(e) => {
            assert!(
                matches!(
                    e,
                    ServiceError::InvalidArgument { .. }
                        | ServiceError::FailedPrecondition { .. }
                        | ServiceError::Controller(_)
                ),
                "unexpected error kind {e:?}"
            );
            let after = main.get(&pair.main.id, &pair.main.secret).unwrap();
            assert_eq!(after.next_k, next, "a refused step moved next_k: {e}");
            assert_eq!(after.last_status, before.last_status, "a refused step changed the last status");
        }
    }
}

fuzz_target!(|input: Input| {
    let (main, twin) = (Sessions::new(limits()), Sessions::new(limits()));
    let mut pairs: Vec<Pair> = Vec::new();
    for choice in std::iter::once(&input.first).chain(input.second.as_ref()) {
        let config = choice.config();
        match (main.create(config.clone()), twin.create(config)) {
            (Ok(a), Ok(b)) => pairs.push(Pair { main: a, twin: b, answered: Vec::new() }),
            (Err(a), Err(b)) => assert_eq!(a.to_string(), b.to_string()),
            (a, b) => panic!("the same config gave {a:?} and {b:?}"),
        }
    }
    if pairs.is_empty() {
        return;
    }
    let n = pairs.len();
    for op in input.ops.iter().take(MAX_OPS) {
        match op {
            Op::Reset { second } => {
                let pair = &mut pairs[usize::from(*second) % n];
                assert_eq!(main.reset(&pair.main.id, &pair.main.secret).unwrap().next_k, 0);
                assert_eq!(twin.reset(&pair.twin.id, &pair.twin.secret).unwrap().next_k, 0);
                pair.answered.clear();
            }
            Op::Fly { second, steps, drift } => {
                let pair = &mut pairs[usize::from(*second) % n];
                for i in 0..=(steps % 16) {
                    let next = main.get(&pair.main.id, &pair.main.secret).unwrap().next_k;
                    let x = f64::from(*drift) / 1000.0 * f64::from(i + 1);
                    let step = StepInput {
                        k: next,
                        outputs: (0..8).map(|j| x * f64::from(j + 1) / 8.0).collect(),
                        state: Some((0..16).map(|j| x / f64::from(j + 1)).collect()),
                        reference: None,
                    };
                    apply(&main, &twin, pair, &step);
                }
            }
            Op::Step(step) => {
                let pair = &mut pairs[usize::from(step.second) % n];
                let next = main.get(&pair.main.id, &pair.main.secret).unwrap().next_k;
                let k = match step.k {
                    K::Next => next,
                    K::Retry => next.wrapping_sub(1),
                    K::Offset(d) => next.wrapping_add_signed(i64::from(d)),
                    K::Raw(k) => k,
                };
                let step_input = StepInput {
                    k,
                    outputs: step.outputs.values(),
                    state: step.state.as_ref().map(|s| s.values()),
                    reference: step.reference.as_ref().map(|r| match r {
                        Reference::Setpoint(v) => StepReference::Setpoint(v.values()),
                        Reference::Preview(rows) => StepReference::Preview(rows.iter().map(|r| r.values()).collect()),
                    }),
                };
                apply(&main, &twin, pair, &step_input);
            }
        }
    }
});
