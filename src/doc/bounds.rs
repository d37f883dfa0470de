//! Bounds that change over a mission: its `bounds_schedule`, in and out of JSON.

use serde::{Deserialize, Serialize};

use crate::model::{BoundValues, FieldPath, NU, NX, NY};
use crate::sim::{BoundSchedule, Interpolation, Knot};

use super::path::InputError;
use super::strict::{named, objects};

/// A mission's bound schedule: from each knot's time `t` its bounds replace the controller's
/// (a `null` side keeps the controller's), held until the next knot or, with
/// `"interpolation": "linear"`, run linearly to it; after the last knot they hold. The
/// controller sees the schedule over its horizon, as it sees the reference, and the mission's
/// violation metrics judge the outputs against it. Only bounds the controller has can be
/// moved (set a generous one in `controller.constraints` to schedule a tighter one).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, expecting = "a bounds_schedule object {interpolation, outputs, states, inputs}")]
pub struct BoundScheduleDoc {
    /// `"hold"` (piecewise constant) or `"linear"`. Default `"hold"`.
    #[serde(default, with = "named")]
    pub interpolation: Option<Interpolation>,
    /// Output-bound knots (8 channels), times increasing. Default none.
    #[serde(default, deserialize_with = "objects")]
    pub outputs: Option<Vec<KnotDoc>>,
    /// State-bound knots (16 channels). Default none.
    #[serde(default, deserialize_with = "objects")]
    pub states: Option<Vec<KnotDoc>>,
    /// Absolute input-bound knots (4 channels). Default none.
    #[serde(default, deserialize_with = "objects")]
    pub inputs: Option<Vec<KnotDoc>>,
}

/// One knot of a schedule: from time `t` (s), these bounds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, expecting = "a knot object {t, lower, upper}")]
pub struct KnotDoc {
    /// Time from the mission's start (s), ≥ 0. Required.
    pub t: f64,
    /// Lower bounds, one per channel, a number or `null` (the controller's). Absent: all `null`.
    pub lower: Option<Vec<Option<f64>>>,
    /// Upper bounds, likewise.
    pub upper: Option<Vec<Option<f64>>>,
}

/// One side list of `N` channels, or all `None` when absent.
fn side<const N: usize>(field: FieldPath, v: Option<&Vec<Option<f64>>>) -> Result<[Option<f64>; N], InputError> {
    match v {
        None => Ok([None; N]),
        Some(v) if v.len() == N => Ok(std::array::from_fn(|i| v[i])),
        Some(v) => Err(InputError::expected(field, format!("{N} values (a number or null each)"), format!("{} values", v.len()))),
    }
}

fn knots<const N: usize>(kind: &'static str, list: Option<&Vec<KnotDoc>>) -> Result<Vec<Knot<N>>, InputError> {
    let field = |i: usize, side: &'static str| FieldPath::new("bounds_schedule").key(kind).index(i).key(side);
    list.map_or(Ok(Vec::new()), |l| {
        l.iter()
            .enumerate()
            .map(|(i, k)| {
                Ok(Knot {
                    t: k.t,
                    limits: BoundValues {
                        lower: side::<N>(field(i, "lower"), k.lower.as_ref())?,
                        upper: side::<N>(field(i, "upper"), k.upper.as_ref())?,
                    },
                })
            })
            .collect()
    })
}

fn knot_docs<const N: usize>(list: &[Knot<N>]) -> Vec<KnotDoc> {
    list.iter()
        .map(|k| KnotDoc { t: k.t, lower: Some(k.limits.lower.to_vec()), upper: Some(k.limits.upper.to_vec()) })
        .collect()
}

impl BoundScheduleDoc {
    /// The schedule; lengths are checked here, times and values by the mission, and what the
    /// controller can move by the mission spec.
    pub(super) fn to_schedule(&self) -> Result<BoundSchedule, InputError> {
        Ok(BoundSchedule {
            interpolation: self.interpolation.unwrap_or_default(),
            outputs: knots::<NY>("outputs", self.outputs.as_ref())?,
            states: knots::<NX>("states", self.states.as_ref())?,
            inputs: knots::<NU>("inputs", self.inputs.as_ref())?,
        })
    }

    /// Every field written out.
    pub(super) fn full(s: &BoundSchedule) -> Self {
        Self {
            interpolation: Some(s.interpolation),
            outputs: Some(knot_docs(&s.outputs)),
            states: Some(knot_docs(&s.states)),
            inputs: Some(knot_docs(&s.inputs)),
        }
    }
}
