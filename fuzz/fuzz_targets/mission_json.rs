//! Fuzzes the mission JSON decoder: arbitrary text through `parse_mission`.
//!
//! Invariants: no panic, whatever the text; a document that parses re-renders and re-parses to
//! an equal spec; the same text parsed as a `serde_json::Value` first (what the REST handler
//! does) gives the same spec when both succeed; the server's work limit can judge it; and a
//! controller can be built from it or refuses with an error (never a panic).
#![no_main]

use libfuzzer_sys::fuzz_target;
use payload_mpc::doc::{parse_mission, parse_mission_value, render_mission};
use payload_mpc::mpc::Controller;
use payload_mpc::service::WorkLimits;

/// Largest horizon product built in the target: a design at ny = nu = 200 takes about 90 ms,
/// which would starve the fuzzer; the cost grows with ny·nu, the risk lives at any size.
const MAX_BUILT_NY_NU: usize = 40 * 40;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let parsed = parse_mission(text);
    if let Ok(value) = serde_json::from_str::<serde_json::Value>(text) {
        // Duplicate keys: the value keeps the last, the streaming decoder refuses; so compare
        // only when both succeed.
        if let (Ok(a), Ok(b)) = (&parsed, parse_mission_value(value)) {
            assert_eq!(a, &b, "parse_mission and parse_mission_value disagree on {text:?}");
        }
    }
    let Ok(spec) = parsed else { return };
    let rendered = render_mission(&spec);
    let again =
        parse_mission(&rendered).unwrap_or_else(|e| panic!("the rendered spec does not parse: {e}\n{rendered}"));
    assert_eq!(spec, again, "render + parse changed the spec\n{rendered}");
    assert_eq!(rendered, render_mission(&again), "rendering is not stable");
    let _ = WorkLimits::default().check_mission(&spec, "mission_json.");
    if spec.controller.ny * spec.controller.nu <= MAX_BUILT_NY_NU {
        let _ = Controller::new(spec.controller.clone());
    }
});
