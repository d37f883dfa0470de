//! Sweeps as documents: the request (missions, or a grid over a base, each flown `repeat` times), its missions by index and by shard, one record per mission, and their summary.
//!
//! A sweep is a numbered list of missions. Mission `i` is always the same document, whoever
//! flies it: with `repeat = R`, it is grid point (or listed mission) `i / R` flown with its
//! seed plus `i % R`. So a sweep split into shards (`i ≡ I mod N`) flies exactly the missions
//! of the whole sweep, and the shards' records, put back in index order ([`Merger`]), are the
//! whole sweep's records byte for byte.
//!
//! Records are JSON objects, one per line (NDJSON), after one header line ([`SweepHeader`]):
//! `{"index", "controller", "estimator", "termination", "end_time", "metrics"}` for a flown
//! mission (the shape of a `GET /v1/sweeps/{id}` summary item), `{"index", "error": {"field",
//! "message"}}` for one that could not fly. [`SweepSummary`] aggregates them.

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use sha2::{Digest, Sha256};

use super::mission::parse_mission_value;
use super::path::InputError;
use super::result::{MetricsOut, TerminationDoc};
use super::strict::Strict;
use crate::model::FieldPath;
use crate::mpc::{ControllerKind, EstimatorKind};
use crate::service::{MissionSpec, ServiceError};
use crate::sim::{Metrics, MissionResult};

/// The version of the record format; a header of another version is refused by [`Merger`].
pub const SWEEP_FORMAT: u32 = 1;

/// A sweep file: exactly one of `missions` and `base` (with `grid`); the fields of
/// `POST /v1/sweeps`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepDoc {
    missions: Option<Vec<Value>>,
    base: Option<Value>,
    grid: Option<Map<String, Value>>,
    repeat: Option<u64>,
    /// The server's choice of what to keep for polling; accepted (a sweep file is a request
    /// body) and unused here: records carry the metrics.
    #[serde(default, rename = "trajectories")]
    _trajectories: bool,
}

/// The missions of a sweep, by index: built one at a time, so a sweep of a million missions
/// is never held in memory.
#[derive(Debug, Clone)]
pub struct SweepPlan {
    source: Source,
    points: usize,
    repeat: usize,
    digest: String,
}

#[derive(Debug, Clone)]
enum Source {
    Missions(Vec<Value>),
    Grid { base: Value, axes: Vec<Axis> },
}

/// One grid axis: its path as written, as steps, and its values.
#[derive(Debug, Clone)]
struct Axis {
    key: String,
    steps: Vec<Step>,
    values: Vec<Value>,
}

/// One step of a dotted path: an object key or an array index.
#[derive(Debug, Clone, PartialEq)]
enum Step {
    Key(String),
    Index(usize),
}

impl SweepPlan {
    /// Reads a sweep file (the JSON of `POST /v1/sweeps`). `max` bounds the number of missions.
    pub fn parse(text: &str, max: usize) -> Result<Self, InputError> {
        let mut de = serde_json::Deserializer::from_str(text);
        let doc: Strict<SweepDoc> = serde_path_to_error::deserialize(&mut de).map_err(|e| {
            let e = InputError::from_json(e);
            if e.path == "mission" {
                InputError::new("sweep", e.message)
            } else {
                e
            }
        })?;
        de.end().map_err(|e| InputError::new("sweep", e.to_string()))?;
        let SweepDoc { missions, base, grid, repeat, .. } = doc.0;
        Self::new(missions, base, grid, repeat, max)
    }

    /// The plan of a sweep request's fields: exactly one of `missions` and `base` (with
    /// `grid`), each flown `repeat` times (default 1). Checks the shape (paths, lists, counts
    /// up to `max`), not the missions: [`SweepPlan::spec`] builds and checks each.
    pub fn new(
        missions: Option<Vec<Value>>,
        base: Option<Value>,
        grid: Option<Map<String, Value>>,
        repeat: Option<u64>,
        max: usize,
    ) -> Result<Self, InputError> {
        let repeat = match repeat {
            None => 1,
            Some(r) if r >= 1 && r <= max as u64 => r as usize,
            Some(r) => return Err(InputError::expected("repeat", format!("1 ..= {max}"), r)),
        };
        // The digest names the sweep in every shard's header: the request as parsed, not as
        // spelled, so whitespace does not matter but every value does.
        let mut canonical = Map::new();
        let (source, points, field) = match (missions, base, grid) {
            (Some(missions), None, None) => {
                canonical.insert("missions".into(), Value::Array(missions.clone()));
                let n = missions.len();
                (Source::Missions(missions), n, "missions")
            }
            (None, base, Some(grid)) => {
                let base = base.unwrap_or_else(|| Value::Object(Map::new()));
                if !base.is_object() {
                    return Err(InputError::expected("base", "a mission object", kind_of(&base)));
                }
                if grid.is_empty() {
                    return Err(InputError::expected("grid", "at least one path with its values", "an empty object"));
                }
                canonical.insert("base".into(), base.clone());
                canonical.insert("grid".into(), Value::Object(grid.clone()));
                let mut axes = Vec::with_capacity(grid.len());
                let mut points: usize = 1;
                for (key, values) in grid {
                    let at = FieldPath::new("grid").key(key.clone());
                    let steps = parse_path(&key).ok_or_else(|| {
                        InputError::new(
                            at.clone(),
                            "expected a dotted path into the mission document, like plant.payload_mass or controller.q[6]",
                        )
                    })?;
                    let values = match values {
                        Value::Array(v) if !v.is_empty() => v,
                        other => return Err(InputError::expected(at, "a non-empty list of values", kind_of(&other))),
                    };
                    points = points.saturating_mul(values.len());
                    axes.push(Axis { key, steps, values });
                }
                (Source::Grid { base, axes }, points, "grid")
            }
            (Some(_), _, _) => {
                return Err(InputError::new("missions", "expected either `missions` or `base` with `grid`, got both"))
            }
            (None, Some(_), None) => {
                return Err(InputError::new("grid", "expected the grid to sweep over `base`, got none"))
            }
            (None, None, None) => {
                return Err(InputError::new("missions", "expected `missions`, or `base` with `grid`, got neither"))
            }
        };
        let total = points.saturating_mul(repeat);
        if points == 0 || total > max {
            let what = if field == "grid" { "combinations" } else { "missions" };
            let got = if repeat > 1 { format!("{points} × repeat {repeat} = {total}") } else { points.to_string() };
            return Err(InputError::expected(field, format!("1 ..= {max} {what}"), got));
        }
        canonical.insert("repeat".into(), Value::from(repeat as u64));
        let digest = Sha256::digest(Value::Object(canonical).to_string().as_bytes());
        let digest = digest[..16].iter().fold(String::new(), |mut s, b| {
            let _ = write!(s, "{b:02x}");
            s
        });
        Ok(Self { source, points, repeat, digest })
    }

    /// Missions in the sweep (points × repeat).
    pub fn len(&self) -> usize {
        self.points * self.repeat
    }

    /// Whether the sweep has no mission (never, once built).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// 32 hex digits naming this sweep (its parsed request): equal for every shard of it.
    pub fn digest(&self) -> &str {
        &self.digest
    }

    /// Mission `index` (below [`len`](Self::len)), built and checked. Errors name the field
    /// in the request: `missions[i].…`, `base.…` or `grid.<path>[j]` for the value at fault.
    pub fn spec(&self, index: usize) -> Result<MissionSpec, InputError> {
        let (point, run) = (index / self.repeat, index % self.repeat);
        let mut spec = self.point(point)?;
        spec.mission.seed = spec.mission.seed.wrapping_add(run as u64);
        Ok(spec)
    }

    /// Every mission, in index order, built and checked (each point once, its repeats copied
    /// with their seeds); the first error stops it.
    pub fn specs(&self) -> Result<Vec<MissionSpec>, InputError> {
        let mut out = Vec::with_capacity(self.len());
        for point in 0..self.points {
            let spec = self.point(point)?;
            for run in 0..self.repeat {
                let mut s = spec.clone();
                s.mission.seed = s.mission.seed.wrapping_add(run as u64);
                out.push(s);
            }
        }
        Ok(out)
    }

    fn point(&self, point: usize) -> Result<MissionSpec, InputError> {
        match &self.source {
            Source::Missions(missions) => parse_mission_value(missions[point].clone())
                .map_err(|e| e.under(&FieldPath::new("missions").index(point))),
            Source::Grid { base, axes } => {
                // Mixed-radix digits of the point, the last axis fastest.
                let mut picks = vec![0; axes.len()];
                let mut rest = point;
                for (a, axis) in axes.iter().enumerate().rev() {
                    picks[a] = rest % axis.values.len();
                    rest /= axis.values.len();
                }
                let mut doc = base.clone();
                for (axis, &j) in axes.iter().zip(&picks) {
                    set_path(&mut doc, &axis.steps, axis.values[j].clone())
                        .map_err(|m| InputError::new(FieldPath::new("grid").key(axis.key.clone()), m))?;
                }
                parse_mission_value(doc).map_err(|e| {
                    let at = e.path.indexed();
                    let hit = axes.iter().zip(&picks).find(|(axis, _)| {
                        at == axis.key || at.starts_with(&format!("{}[", axis.key)) || at.starts_with(&format!("{}.", axis.key))
                    });
                    match hit {
                        Some((axis, &j)) => {
                            InputError::new(FieldPath::new("grid").key(axis.key.clone()).index(j), e.message)
                        }
                        None => e.under(&FieldPath::new("base")),
                    }
                })
            }
        }
    }
}

/// `plant.payload_mass`, `controller.q[6]`, `reference.waypoints[1].t` as steps; `None`
/// when the path is not of that form.
fn parse_path(path: &str) -> Option<Vec<Step>> {
    let mut out = Vec::new();
    for segment in path.split('.') {
        let (name, mut rest) = segment.find('[').map_or((segment, ""), |i| segment.split_at(i));
        if name.is_empty() {
            return None;
        }
        out.push(Step::Key(name.to_string()));
        while !rest.is_empty() {
            let inner = rest.strip_prefix('[')?;
            let end = inner.find(']')?;
            out.push(Step::Index(inner[..end].parse().ok()?));
            rest = &inner[end + 1..];
        }
    }
    Some(out)
}

/// Sets `value` at `path` in `target`, creating objects for missing (or `null`) keys; an index
/// must exist already (a sweep varies a value, it does not invent array entries).
fn set_path(target: &mut Value, path: &[Step], value: Value) -> Result<(), String> {
    let Some((first, rest)) = path.split_first() else {
        *target = value;
        return Ok(());
    };
    match first {
        Step::Key(k) => {
            if target.is_null() {
                *target = Value::Object(Map::new());
            }
            let Value::Object(map) = target else {
                return Err(format!("expected an object to hold `{k}`, got {}", kind_of(target)));
            };
            set_path(map.entry(k.clone()).or_insert(Value::Null), rest, value)
        }
        Step::Index(i) => {
            let Value::Array(items) = target else {
                return Err(format!("expected an array to index with [{i}], got {}", kind_of(target)));
            };
            let len = items.len();
            let slot = items.get_mut(*i).ok_or_else(|| format!("expected an index below {len}, got [{i}]"))?;
            set_path(slot, rest, value)
        }
    }
}

fn kind_of(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

/// Shard `index` of `count`: the missions `i` with `i % count == index`. Round robin rather
/// than blocks, so that a grid whose slow axis changes the cost spreads it over the shards.
/// Written `I/N`, in JSON too.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// This shard, `0 ..= count - 1`.
    pub index: usize,
    /// Shards in all, ≥ 1.
    pub count: usize,
}

impl Shard {
    /// The whole sweep as one shard.
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// The mission indices of this shard in a sweep of `total`, in order.
    pub fn indices(self, total: usize) -> impl Iterator<Item = usize> {
        (self.index..total).step_by(self.count)
    }
}

impl std::str::FromStr for Shard {
    type Err = String;

    /// `I/N`, with `0 <= I < N`.
    fn from_str(s: &str) -> Result<Self, String> {
        let (i, n) = s.split_once('/').ok_or_else(|| format!("expected I/N (like 0/8), got `{s}`"))?;
        let parse = |v: &str, what: &str| {
            v.trim().parse::<usize>().map_err(|_| format!("expected I/N with whole numbers, got {what} `{v}`"))
        };
        let (index, count) = (parse(i, "I")?, parse(n, "N")?);
        if count == 0 || index >= count {
            return Err(format!("expected 0 <= I < N, got {index}/{count}"));
        }
        Ok(Self { index, count })
    }
}

impl Serialize for Shard {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for Shard {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        String::deserialize(d)?.parse().map_err(serde::de::Error::custom)
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// The first line of a sweep's NDJSON records: which sweep, which shard of it, and what wrote it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepHeader {
    /// The record format, [`SWEEP_FORMAT`].
    pub payload_mpc_sweep: u32,
    /// The version of payload-mpc that flew it (records are only comparable within one).
    pub version: String,
    /// [`SweepPlan::digest`].
    pub digest: String,
    /// Missions in the whole sweep.
    pub missions: usize,
    /// Which shard these records are.
    pub shard: Shard,
    /// Whether the records carry the solve times (wall clock, so not reproducible).
    pub timings: bool,
}

impl SweepHeader {
    /// The header of `shard` of `plan`, written by this build.
    pub fn new(plan: &SweepPlan, shard: Shard, timings: bool) -> Self {
        Self {
            timings,
            payload_mpc_sweep: SWEEP_FORMAT,
            version: env!("CARGO_PKG_VERSION").to_string(),
            digest: plan.digest.clone(),
            missions: plan.len(),
            shard,
        }
    }
}

/// A flown mission's record.
#[derive(Debug, Clone, Serialize)]
struct FlownRecord<'a> {
    index: usize,
    controller: &'a str,
    estimator: &'a str,
    termination: TerminationDoc,
    end_time: f64,
    metrics: MetricsOut,
}

/// The record of a mission that could not fly.
#[derive(Debug, Clone, Serialize)]
struct FailedRecord {
    index: usize,
    error: FieldError,
}

/// Where and why a mission could not fly.
#[derive(Debug, Clone, Serialize)]
struct FieldError {
    field: String,
    message: String,
}

/// Mission `index`'s record, as a JSON object: what it flew (`flown`) and how it went.
/// Without `timings` it leaves out the solve times (wall clock), so that the record is a
/// function of the sweep and the version alone.
pub fn sweep_record(
    index: usize,
    flown: (ControllerKind, EstimatorKind),
    result: &Result<MissionResult, ServiceError>,
    timings: bool,
) -> Value {
    let value = match result {
        Ok(r) => serde_json::to_value(FlownRecord {
            index,
            controller: flown.0.name(),
            estimator: flown.1.name(),
            termination: (&r.termination).into(),
            end_time: r.end_time,
            metrics: (&r.metrics).into(),
        }),
        Err(e) => {
            let e = InputError::from(e.clone());
            serde_json::to_value(FailedRecord { index, error: FieldError { field: e.path.indexed(), message: e.message } })
        }
    };
    // Plain structs of strings and numbers always serialize.
    let mut value = value.unwrap_or(Value::Null);
    if !timings {
        if let Some(m) = value.get_mut("metrics") {
            drop_timings(m);
        }
    }
    value
}

/// The metric columns of a record, in the result document's order: dotted keys, `[i]` for
/// array entries (`max_swing.alpha`, `peaks.torque_max[2]`). `timings`: with the solve times.
/// The per-status counts vary from record to record and are not columns.
pub fn metric_names(timings: bool) -> Vec<String> {
    let mut names = Vec::new();
    let mut v = serde_json::to_value(MetricsOut::from(&Metrics::default())).unwrap_or(Value::Null);
    if !timings {
        drop_timings(&mut v);
    }
    flatten("", &v, &mut |name, _| names.push(name));
    names
}

/// Removes the wall-clock solve times from a metrics object: the one part of a record that
/// differs from run to run.
fn drop_timings(metrics: &mut Value) {
    if let Some(solver) = metrics.get_mut("solver").and_then(Value::as_object_mut) {
        solver.remove("solve_time_us");
    }
}

/// Calls `f` with every leaf of `v` under its name: dotted keys, `[i]` for array entries.
fn flatten<'v>(prefix: &str, v: &'v Value, f: &mut dyn FnMut(String, &'v Value)) {
    match v {
        Value::Object(map) => {
            for (k, v) in map {
                let name = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                flatten(&name, v, f);
            }
        }
        Value::Array(items) => {
            for (i, v) in items.iter().enumerate() {
                flatten(&format!("{prefix}[{i}]"), v, f);
            }
        }
        leaf => f(prefix.to_string(), leaf),
    }
}

/// The metric leaves of a record, by name.
fn metric_leaves(record: &Value) -> std::collections::HashMap<String, &Value> {
    let mut out = std::collections::HashMap::new();
    if let Some(m) = record.get("metrics") {
        flatten("", m, &mut |name, v| {
            out.insert(name, v);
        });
    }
    out
}

/// The CSV header of [`csv_row`]: index, controller, estimator, termination and its message,
/// end time, every metric ([`metric_names`]), and the field and message of a failure.
pub fn csv_columns(timings: bool) -> Vec<String> {
    let mut cols: Vec<String> =
        ["index", "controller", "estimator", "termination", "termination_message", "end_time"].map(String::from).into();
    cols.extend(metric_names(timings));
    cols.extend(["error_field", "error_message"].map(String::from));
    cols
}

/// A record as one CSV row under [`csv_columns`] (a missing or `null` value is empty; numbers
/// as JSON writes them, so they read back exactly).
pub fn csv_row(record: &Value, columns: &[String]) -> String {
    let metrics = metric_leaves(record);
    let mut cells: Vec<String> = Vec::with_capacity(columns.len());
    for col in columns {
        let v = match col.as_str() {
            "termination" => record.pointer("/termination/kind"),
            "termination_message" => record.pointer("/termination/message"),
            "error_field" => record.pointer("/error/field"),
            "error_message" => record.pointer("/error/message"),
            "index" | "controller" | "estimator" | "end_time" => record.get(col),
            metric => metrics.get(metric).copied(),
        };
        cells.push(match v {
            None | Some(Value::Null) => String::new(),
            Some(Value::String(s)) => csv_quote(s),
            Some(other) => other.to_string(),
        });
    }
    cells.join(",")
}

fn csv_quote(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// Puts shards' records back in index order, checking that they are the shards of one sweep,
/// all of them, each whole. Feed it each shard's header ([`Merger::new`]), then take records
/// with [`Merger::next_source`] / [`Merger::accept`]: mission `i` comes from shard `i % N`.
#[derive(Debug)]
pub struct Merger {
    header: SweepHeader,
    shards: usize,
    next: usize,
}

/// Why shards cannot be merged.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct MergeError(pub String);

impl Merger {
    /// Checks the shards' headers (`headers[k]` from source `names[k]`): one sweep, one
    /// version, each shard `0 .. N` exactly once. The sources are then read in shard order.
    /// Returns the merger and the order of the sources (`order[I]` is shard `I`'s source).
    pub fn new(headers: &[SweepHeader], names: &[String]) -> Result<(Self, Vec<usize>), MergeError> {
        let Some(first) = headers.first() else { return Err(MergeError("expected at least one shard".into())) };
        let n = first.shard.count;
        let mut order: Vec<Option<usize>> = vec![None; n];
        for (k, h) in headers.iter().enumerate() {
            let name = &names[k];
            if h.payload_mpc_sweep != SWEEP_FORMAT {
                return Err(MergeError(format!(
                    "{name}: expected records of format {SWEEP_FORMAT}, got format {}",
                    h.payload_mpc_sweep
                )));
            }
            for (what, a, b) in [
                ("sweep", &h.digest, &first.digest),
                ("payload-mpc version", &h.version, &first.version),
            ] {
                if a != b {
                    return Err(MergeError(format!(
                        "{name}: expected the {what} of {} ({b}), got {a}: these are not shards of one sweep",
                        names[0]
                    )));
                }
            }
            if h.timings != first.timings {
                return Err(MergeError(format!(
                    "{name}: expected records {} the solve times, as {}",
                    if first.timings { "with" } else { "without" },
                    names[0]
                )));
            }
            if h.shard.count == 0 || h.shard.index >= h.shard.count {
                return Err(MergeError(format!("{name}: expected a shard I/N with I < N, got {}", h.shard)));
            }
            if h.missions != first.missions || h.shard.count != n {
                return Err(MergeError(format!(
                    "{name}: expected shard I/{n} of {} missions (as {}), got shard {} of {}",
                    first.missions, names[0], h.shard, h.missions
                )));
            }
            let slot = &mut order[h.shard.index];
            if let Some(other) = slot {
                return Err(MergeError(format!("{name}: shard {} is also {}", h.shard, names[*other])));
            }
            *slot = Some(k);
        }
        let missing: Vec<String> =
            order.iter().enumerate().filter(|(_, o)| o.is_none()).map(|(i, _)| format!("{i}/{n}")).collect();
        if !missing.is_empty() {
            return Err(MergeError(format!("expected all {n} shards, missing {}", missing.join(", "))));
        }
        let header = SweepHeader { shard: Shard::WHOLE, ..first.clone() };
        Ok((Self { header, shards: n, next: 0 }, order.into_iter().flatten().collect()))
    }

    /// The header of the merged records: the whole sweep as one shard, as one process would
    /// have written it.
    pub fn header(&self) -> &SweepHeader {
        &self.header
    }

    /// The index of the mission whose record comes next.
    pub fn next_index(&self) -> usize {
        self.next
    }

    /// The shard the next record comes from, or `None` when every mission is in.
    pub fn next_source(&self) -> Option<usize> {
        (self.next < self.header.missions).then(|| self.next % self.shards)
    }

    /// Takes the next record (`line`, from the shard [`next_source`](Self::next_source)
    /// named): it must be the record of the next mission.
    pub fn accept(&mut self, line: &str, name: &str) -> Result<Value, MergeError> {
        let record: Value = serde_json::from_str(line)
            .map_err(|e| MergeError(format!("{name}: expected the record of mission {}: {e}", self.next)))?;
        match record.get("index").and_then(Value::as_u64) {
            Some(i) if i == self.next as u64 => {}
            got => {
                return Err(MergeError(format!(
                    "{name}: expected the record of mission {}, got {}",
                    self.next,
                    got.map_or("a line without an index".to_string(), |i| format!("mission {i}"))
                )))
            }
        }
        self.next += 1;
        Ok(record)
    }
}

/// Statistics of one metric over a sweep's flown missions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MetricSummary {
    /// Missions with a number for it.
    pub count: usize,
    /// Flown missions without one (`null`: never settled, or not finite).
    pub missing: usize,
    /// Mean over `count` (in index order, so the same records give the same bits).
    pub mean: Option<f64>,
    /// Smallest.
    pub min: Option<f64>,
    /// 5th percentile (nearest rank).
    pub p05: Option<f64>,
    /// Median (nearest rank).
    pub p50: Option<f64>,
    /// 95th percentile (nearest rank).
    pub p95: Option<f64>,
    /// Largest.
    pub max: Option<f64>,
}

/// What a sweep came to: how many missions flew and how they ended, and every metric's
/// statistics. The same records in the same order give the same summary, bit for bit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepSummary {
    /// The sweep ([`SweepPlan::digest`]).
    pub digest: String,
    /// Missions in the sweep.
    pub missions: usize,
    /// Missions flown (whatever their termination).
    pub flown: usize,
    /// Missions that could not fly (an invalid controller, a panic).
    pub failed: usize,
    /// Flown missions by termination kind (`completed`, `diverged`, …).
    pub terminations: Map<String, Value>,
    /// Each metric of [`metric_names`], over the flown missions.
    pub metrics: Map<String, Value>,
}

/// Accumulates [`SweepSummary`] one record at a time, in index order.
#[derive(Debug)]
pub struct Summarizer {
    header: SweepHeader,
    flown: usize,
    failed: usize,
    terminations: Map<String, Value>,
    names: Vec<String>,
    values: Vec<Vec<f64>>,
    missing: Vec<usize>,
}

impl Summarizer {
    /// An empty summary of the sweep `header` names.
    pub fn new(header: &SweepHeader) -> Self {
        let names = metric_names(header.timings);
        Self {
            header: header.clone(),
            flown: 0,
            failed: 0,
            terminations: Map::new(),
            values: vec![Vec::new(); names.len()],
            missing: vec![0; names.len()],
            names,
        }
    }

    /// Counts one record.
    pub fn add(&mut self, record: &Value) {
        if record.get("error").is_some() {
            self.failed += 1;
            return;
        }
        self.flown += 1;
        let kind = record.pointer("/termination/kind").and_then(Value::as_str).unwrap_or("unknown");
        let count = self.terminations.entry(kind.to_string()).or_insert(Value::from(0u64));
        *count = Value::from(count.as_u64().unwrap_or(0) + 1);
        let metrics = metric_leaves(record);
        for (k, name) in self.names.iter().enumerate() {
            match metrics.get(name).and_then(|v| v.as_f64()) {
                Some(v) if v.is_finite() => self.values[k].push(v),
                _ => self.missing[k] += 1,
            }
        }
    }

    /// The summary of the records added.
    pub fn finish(self) -> SweepSummary {
        let mut metrics = Map::new();
        for ((name, mut values), missing) in self.names.into_iter().zip(self.values).zip(self.missing) {
            let count = values.len();
            let mean = (count > 0).then(|| values.iter().sum::<f64>() / count as f64);
            values.sort_by(f64::total_cmp);
            let rank = |p: f64| {
                // Nearest rank: the smallest value with at least p of the values at or below it.
                (count > 0).then(|| values[((p * count as f64).ceil() as usize).clamp(1, count) - 1])
            };
            let s = MetricSummary {
                count,
                missing,
                mean,
                min: values.first().copied(),
                p05: rank(0.05),
                p50: rank(0.5),
                p95: rank(0.95),
                max: values.last().copied(),
            };
            metrics.insert(name, serde_json::to_value(s).unwrap_or(Value::Null));
        }
        SweepSummary {
            digest: self.header.digest,
            missions: self.header.missions,
            flown: self.flown,
            failed: self.failed,
            terminations: self.terminations,
            metrics,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn plan(v: Value, max: usize) -> Result<SweepPlan, InputError> {
        SweepPlan::parse(&v.to_string(), max)
    }

    #[test]
    fn paths_parse_and_set() {
        assert_eq!(parse_path("plant.payload_mass").unwrap().len(), 2);
        assert_eq!(
            parse_path("controller.q[6]").unwrap(),
            vec![Step::Key("controller".into()), Step::Key("q".into()), Step::Index(6)]
        );
        assert!(parse_path("a..b").is_none());
        assert!(parse_path("a[x]").is_none());
        assert!(parse_path("[1]").is_none());
        let mut doc = json!({"plant": null, "controller": {"q": [1, 1]}});
        set_path(&mut doc, &parse_path("plant.payload_mass").unwrap(), json!(0.05)).unwrap();
        set_path(&mut doc, &parse_path("controller.q[1]").unwrap(), json!(3)).unwrap();
        assert_eq!(doc, json!({"plant": {"payload_mass": 0.05}, "controller": {"q": [1, 3]}}));
        assert!(set_path(&mut doc, &parse_path("controller.q[5]").unwrap(), json!(3)).is_err());
        assert!(set_path(&mut doc, &parse_path("plant.payload_mass.x").unwrap(), json!(3)).is_err());
    }

    #[test]
    fn grid_is_a_cartesian_product_first_axis_slowest() {
        let grid = json!({"plant.payload_mass": [0.02, 0.03], "plant.cable_length": [0.3, 0.4, 0.5], "duration": [1]});
        let specs = plan(json!({"grid": grid}), 100).unwrap().specs().unwrap();
        assert_eq!(specs.len(), 6);
        let pairs: Vec<(f64, f64)> =
            specs.iter().map(|s| (s.mission.plant.payload_mass, s.mission.plant.cable_length)).collect();
        assert_eq!(pairs[0], (0.02, 0.3));
        assert_eq!(pairs[1], (0.02, 0.4));
        assert_eq!(pairs[3], (0.03, 0.3));
        assert!(specs.iter().all(|s| s.mission.duration == 1.0));
    }

    #[test]
    fn grid_errors_name_the_value() {
        let e = plan(json!({"grid": {"plant.payload_mass": [0.02, -1.0]}}), 100).unwrap().specs().unwrap_err();
        assert_eq!(e.path.indexed(), "grid.plant.payload_mass[1]");
        let grid = json!({"plant.payload_mass": [0.02, 0.03], "x": [1, 2]});
        let e = plan(json!({"grid": grid}), 3).unwrap_err();
        assert_eq!((e.path.indexed().as_str(), e.message.as_str()), ("grid", "expected 1 ..= 3 combinations, got 4"));
        let e = plan(json!({"base": {"duration": -1}, "grid": grid}), 100).unwrap().specs().unwrap_err();
        assert_eq!(e.path.indexed(), "grid.x[0]");
        let e = plan(json!({"base": {"duration": -1}, "grid": {"seed": [1]}}), 100).unwrap().specs().unwrap_err();
        assert_eq!(e.path.indexed(), "base.duration");
        let e = plan(json!({"missions": [{}, {"plant": {"payload_mass": 0}}]}), 100).unwrap().spec(1).unwrap_err();
        assert_eq!(e.path.indexed(), "missions[1].plant.payload_mass");
        for (doc, field) in [
            (json!({}), "missions"),
            (json!({"missions": [{}], "grid": {"seed": [1]}}), "missions"),
            (json!({"base": {}}), "grid"),
            (json!({"grid": {}}), "grid"),
            (json!({"grid": {"seed": []}}), "grid.seed"),
            (json!({"grid": {"a..b": [1]}}), "grid.a..b"),
            (json!({"base": [1], "grid": {"seed": [1]}}), "base"),
            (json!({"missions": []}), "missions"),
            (json!({"missions": [{}], "repeat": 0}), "repeat"),
            (json!({"missions": [{}], "repeats": 2}), "repeats"),
        ] {
            assert_eq!(plan(doc.clone(), 100).unwrap_err().path.indexed(), field, "{doc}");
        }
        let e = SweepPlan::parse("[]", 100).unwrap_err();
        assert_eq!(e.path.indexed(), "sweep");
        // A server request body is a sweep file: its `trajectories` is accepted.
        assert_eq!(plan(json!({"missions": [{}], "trajectories": true}), 100).unwrap().len(), 1);
    }

    #[test]
    fn repeats_are_numbered_point_by_point_with_consecutive_seeds() {
        let p = plan(json!({"base": {"seed": 40}, "grid": {"plant.payload_mass": [0.02, 0.03]}, "repeat": 3}), 100)
            .unwrap();
        assert_eq!(p.len(), 6);
        let specs = p.specs().unwrap();
        let got: Vec<(f64, u64)> = specs.iter().map(|s| (s.mission.plant.payload_mass, s.mission.seed)).collect();
        assert_eq!(got, [(0.02, 40), (0.02, 41), (0.02, 42), (0.03, 40), (0.03, 41), (0.03, 42)]);
        for (i, s) in specs.iter().enumerate() {
            assert_eq!(p.spec(i).unwrap().mission.seed, s.mission.seed);
            assert_eq!(p.spec(i).unwrap().mission.plant.payload_mass, s.mission.plant.payload_mass);
        }
        let e = plan(json!({"missions": [{}, {}], "repeat": 60}), 100).unwrap_err();
        assert_eq!(e.message, "expected 1 ..= 100 missions, got 2 × repeat 60 = 120");
    }

    #[test]
    fn the_digest_names_the_sweep_not_its_spelling() {
        let a = SweepPlan::parse(r#"{"grid": {"seed": [1, 2]}}"#, 10).unwrap();
        let b = SweepPlan::parse("{ \"grid\" :\n {\"seed\":[1,2]} }", 10).unwrap();
        let c = SweepPlan::parse(r#"{"grid": {"seed": [1, 3]}}"#, 10).unwrap();
        let d = SweepPlan::parse(r#"{"grid": {"seed": [1, 2]}, "repeat": 2}"#, 10).unwrap();
        assert_eq!(a.digest(), b.digest());
        assert_eq!(a.digest().len(), 32);
        assert_ne!(a.digest(), c.digest());
        assert_ne!(a.digest(), d.digest());
    }

    #[test]
    fn shards_partition_the_sweep_round_robin() {
        let total = 23;
        let mut seen = vec![0; total];
        for index in 0..5 {
            let shard = Shard { index, count: 5 };
            for i in shard.indices(total) {
                assert_eq!(i % 5, index);
                seen[i] += 1;
            }
        }
        assert!(seen.iter().all(|&n| n == 1));
        assert_eq!("3/8".parse::<Shard>().unwrap(), Shard { index: 3, count: 8 });
        assert_eq!(Shard { index: 3, count: 8 }.to_string(), "3/8");
        for bad in ["8/8", "0/0", "1", "a/2", "-1/2", "1/2/3"] {
            assert!(bad.parse::<Shard>().is_err(), "{bad}");
        }
        assert_eq!("8/8".parse::<Shard>().unwrap_err(), "expected 0 <= I < N, got 8/8");
    }

    fn header(p: &SweepPlan, index: usize, count: usize) -> SweepHeader {
        SweepHeader::new(p, Shard { index, count }, false)
    }

    #[test]
    fn a_merger_takes_only_every_shard_of_one_sweep() {
        let p = plan(json!({"grid": {"seed": [1, 2, 3, 4, 5]}}), 10).unwrap();
        let q = plan(json!({"grid": {"seed": [1, 2, 3, 4, 6]}}), 10).unwrap();
        let names: Vec<String> = ["a", "b", "c"].map(String::from).into();
        let (m, order) = Merger::new(&[header(&p, 2, 3), header(&p, 0, 3), header(&p, 1, 3)], &names).unwrap();
        assert_eq!(order, [1, 2, 0]);
        assert_eq!(m.header(), &SweepHeader::new(&p, Shard::WHOLE, false));
        let refuse = |hs: &[SweepHeader]| Merger::new(hs, &names[..hs.len()]).unwrap_err().0;
        assert!(refuse(&[header(&p, 0, 2), header(&q, 1, 2)]).contains("not shards of one sweep"));
        assert_eq!(refuse(&[header(&p, 0, 3), header(&p, 2, 3)]), "expected all 3 shards, missing 1/3");
        assert_eq!(refuse(&[header(&p, 0, 2), header(&p, 0, 2)]), "b: shard 0/2 is also a");
        assert!(refuse(&[header(&p, 0, 2), header(&p, 1, 3)]).starts_with("b: expected shard I/2"));
        let timed = SweepHeader::new(&p, Shard { index: 1, count: 2 }, true);
        assert!(refuse(&[header(&p, 0, 2), timed]).contains("without the solve times"));
        let older = SweepHeader { version: "0.0.1".into(), ..header(&p, 1, 2) };
        assert!(refuse(&[header(&p, 0, 2), older]).contains("payload-mpc version"));
        assert!(refuse(&[]).contains("at least one shard"));
    }

    #[test]
    fn a_merger_wants_each_mission_next_in_turn() {
        let p = plan(json!({"grid": {"seed": [1, 2, 3]}}), 10).unwrap();
        let names: Vec<String> = ["a", "b"].map(String::from).into();
        let (mut m, _) = Merger::new(&[header(&p, 0, 2), header(&p, 1, 2)], &names).unwrap();
        assert_eq!(m.next_source(), Some(0));
        m.accept(r#"{"index": 0}"#, "a").unwrap();
        assert_eq!(m.next_source(), Some(1));
        assert_eq!(m.accept(r#"{"index": 2}"#, "b").unwrap_err().0, "b: expected the record of mission 1, got mission 2");
        assert!(m.accept(r#"{"index": 1"#, "b").unwrap_err().0.starts_with("b: expected the record of mission 1: "));
        assert!(m.accept(r#"{"x": 1}"#, "b").unwrap_err().0.ends_with("got a line without an index"));
        m.accept(r#"{"index": 1}"#, "b").unwrap();
        m.accept(r#"{"index": 2}"#, "a").unwrap();
        assert_eq!(m.next_source(), None);
    }

    fn flown(index: usize, cost: Option<f64>, kind: &str) -> Value {
        json!({"index": index, "termination": {"kind": kind}, "metrics": {"cost": cost, "max_swing": {"alpha": 0.1}}})
    }

    #[test]
    fn a_summary_counts_terminations_and_ranks_each_metric() {
        let p = plan(json!({"grid": {"seed": (0..22).collect::<Vec<u64>>()}}), 100).unwrap();
        let mut s = Summarizer::new(&SweepHeader::new(&p, Shard::WHOLE, false));
        for i in 0..20 {
            s.add(&flown(i, Some(20.0 - i as f64), "completed"));
        }
        s.add(&flown(20, None, "diverged"));
        s.add(&json!({"index": 21, "error": {"field": "controller.n", "message": "too large"}}));
        let s = s.finish();
        assert_eq!((s.missions, s.flown, s.failed), (22, 21, 1));
        assert_eq!(Value::Object(s.terminations.clone()), json!({"completed": 20, "diverged": 1}));
        let cost: MetricSummary = serde_json::from_value(s.metrics["cost"].clone()).unwrap();
        // Costs 1 ..= 20: nearest rank p05 = 1st, p50 = 10th, p95 = 19th value.
        assert_eq!(
            cost,
            MetricSummary {
                count: 20,
                missing: 1,
                mean: Some(10.5),
                min: Some(1.0),
                p05: Some(1.0),
                p50: Some(10.0),
                p95: Some(19.0),
                max: Some(20.0)
            }
        );
        let settling: MetricSummary = serde_json::from_value(s.metrics["settling_time.x"].clone()).unwrap();
        assert_eq!((settling.count, settling.missing, settling.mean), (0, 21, None));
        assert!(s.metrics.contains_key("peaks.torque_max[2]"));
        assert!(!s.metrics.keys().any(|k| k.contains("solve_time")), "timings are left out by default");
    }

    #[test]
    fn a_csv_row_has_one_cell_per_column_and_quotes_text() {
        let cols = csv_columns(false);
        assert_eq!(&cols[..6], ["index", "controller", "estimator", "termination", "termination_message", "end_time"]);
        assert!(cols.contains(&"peaks.torque_max[0]".to_string()));
        let row = csv_row(
            &json!({"index": 3, "controller": "mpc", "termination": {"kind": "diverged", "message": "lost, at 2 s"},
                    "end_time": 2.5, "metrics": {"cost": 1.25, "peaks": {"torque_max": [0.5, 0.25, 0.125]}}}),
            &cols,
        );
        let cells: Vec<&str> = row.split(',').collect();
        assert_eq!(cells.len(), cols.len() + 1, "the quoted message holds one comma: {row}");
        assert!(row.starts_with("3,mpc,,diverged,\"lost, at 2 s\",2.5,1.25,"), "{row}");
        let at = cols.iter().position(|c| c == "peaks.torque_max[2]").unwrap() + 1;
        assert_eq!(cells[at], "0.125");
        assert_eq!(csv_quote("say \"hi\""), "\"say \"\"hi\"\"\"");
    }
}
