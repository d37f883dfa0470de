//! Fuzzes the REST step body: arbitrary bytes decoded as `POST /v1/sessions/{id}/step`'s
//! `StepRequest` (serde, as the handler does), turned into a `StepInput` as the handler does,
//! and stepped on a session with the default controller and on one with the full-state
//! estimator.
//!
//! Invariants: no panic in decoding, conversion or the step; an accepted step has a finite
//! input, and only `k = 0` is accepted on a fresh session. The conversion mirrors
//! `StepRequest::into_input` (crate-private): exactly one of `setpoint` and `preview`.
#![no_main]

use libfuzzer_sys::fuzz_target;
use payload_mpc::api::rest::{StepReferenceDto, StepRequest};
use payload_mpc::mpc::{EstimatorKind, Settings};
use payload_mpc::service::{Limits, NewSession, SessionConfig, Sessions, StepInput, StepReference};
use serde::Deserialize;
use std::sync::OnceLock;

fn input_of(req: StepRequest) -> Option<StepInput> {
    let reference = match req.reference {
        None => None,
        Some(StepReferenceDto { setpoint: Some(s), preview: None }) => Some(StepReference::Setpoint(s)),
        Some(StepReferenceDto { setpoint: None, preview: Some(p) }) => Some(StepReference::Preview(p)),
        Some(_) => return None,
    };
    Some(StepInput { k: req.k, outputs: req.outputs, state: req.state, reference })
}

/// Sessions built once (a build is the slow part); each input resets them first.
fn sessions() -> &'static (Sessions, Vec<NewSession>) {
    static S: OnceLock<(Sessions, Vec<NewSession>)> = OnceLock::new();
    S.get_or_init(|| {
        let sessions = Sessions::new(Limits { max_preview: 6, ..Limits::default() });
        let mut full_state = Settings::tuned();
        full_state.estimator = EstimatorKind::FullState;
        let made = [SessionConfig::default(), SessionConfig { settings: full_state, ..SessionConfig::default() }]
            .into_iter()
            .map(|c| sessions.create(c).expect("menu controllers build"))
            .collect();
        (sessions, made)
    })
}

fuzz_target!(|data: &[u8]| {
    let mut de = serde_json::Deserializer::from_slice(data);
    let Ok(req) = StepRequest::deserialize(&mut de) else { return };
    if de.end().is_err() {
        return;
    }
    let Some(input) = input_of(req) else { return };
    let (sessions, made) = sessions();
    for s in made {
        sessions.reset(&s.id, &s.secret).unwrap();
        if let Ok(reply) = sessions.step(&s.id, &s.secret, &input) {
            assert_eq!(input.k, 0, "a fresh session accepted k = {}", input.k);
            assert!(reply.u.iter().all(|x| x.is_finite()), "non-finite u {reply:?} for {input:?}");
            assert_eq!(sessions.get(&s.id, &s.secret).unwrap().next_k, 1);
        }
    }
});
