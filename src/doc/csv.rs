//! Trajectories as CSV: one row per recorded point, the outputs, inputs and references by name.

use std::fmt::Write as _;

use crate::model::{INPUT_NAMES, OUTPUT_NAMES};
use crate::mpc::ControllerKind;
use crate::sim::MissionResult;

/// The CSV header of [`trajectory_csv`]: `t`, the 8 outputs, the 4 inputs, the 8 references
/// (`ref_x` … `ref_beta`).
pub fn csv_header() -> String {
    let mut cols = vec!["t".to_string()];
    cols.extend(OUTPUT_NAMES.iter().map(|n| n.to_string()));
    cols.extend(INPUT_NAMES.iter().map(|n| n.to_string()));
    cols.extend(OUTPUT_NAMES.iter().map(|n| format!("ref_{n}")));
    cols.join(",")
}

/// The trajectory as CSV: a header line ([`csv_header`]), then one row per recorded point.
/// With `controller` given, every line starts with a `controller` column (for several runs in
/// one file).
pub fn trajectory_csv(result: &MissionResult, controller: Option<&str>) -> String {
    let mut out = String::new();
    if controller.is_some() {
        out.push_str("controller,");
    }
    out.push_str(&csv_header());
    out.push('\n');
    push_csv_rows(&mut out, result, controller);
    out
}

/// Several results in one CSV, each row labelled with its controller's name.
pub fn compare_csv(results: &[(ControllerKind, MissionResult)]) -> String {
    let mut out = format!("controller,{}\n", csv_header());
    for (kind, r) in results {
        push_csv_rows(&mut out, r, Some(kind.name()));
    }
    out
}

fn push_csv_rows(out: &mut String, result: &MissionResult, controller: Option<&str>) {
    let tr = &result.trajectory;
    for i in 0..tr.len() {
        if let Some(c) = controller {
            out.push_str(c);
            out.push(',');
        }
        push_number(out, tr.t[i]);
        for &v in tr.outputs[i].iter().chain(tr.inputs[i].iter()).chain(tr.references[i].iter()) {
            out.push(',');
            push_number(out, v);
        }
        out.push('\n');
    }
}

/// Shortest round-trip form; exponent notation for very small or large magnitudes (plain
/// `{}` would write 1e-300 with 300 zeros).
fn push_number(out: &mut String, v: f64) {
    // Writing to a String cannot fail.
    let _ = if v != 0.0 && v.is_finite() && !(1e-4..1e15).contains(&v.abs()) {
        write!(out, "{v:e}")
    } else {
        write!(out, "{v}")
    };
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::doc::result::tests::fixture;

    #[test]
    fn csv_has_a_header_and_one_row_per_point() {
        let csv = trajectory_csv(&fixture(), None);
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines[0], "t,x,y,z,psi,theta,phi,alpha,beta,u1,tau_psi,tau_theta,tau_phi,ref_x,ref_y,ref_z,ref_psi,ref_theta,ref_phi,ref_alpha,ref_beta");
        assert_eq!(lines.len(), 3);
        assert_eq!(lines[2].split(',').count(), 21);
        assert!(lines[2].starts_with("0.01,0.5,"));
        let both = compare_csv(&[(ControllerKind::Mpc, fixture()), (ControllerKind::Lqr, fixture())]);
        let lines: Vec<&str> = both.lines().collect();
        assert_eq!(lines.len(), 5);
        assert!(lines[0].starts_with("controller,t,x"));
        assert!(lines[4].starts_with("lqr,0.01,"));
    }
}
