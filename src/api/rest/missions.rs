//! Mission routes: fly one mission, start/poll/cancel a sweep (explicit list or parameter grid), and the paper scenario's document.

use axum::extract::{Path, State};
use axum::http::{header, StatusCode, Uri};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde_json::{Map, Value};

use crate::doc::{
    compare_csv, compare_svg, mission_svg, parse_mission, parse_mission_value, render_mission, trajectory_csv, CompareDoc,
    InputError, ResultDoc,
};
use crate::model::FieldPath;
use crate::service::{Keep, MissionSpec};

use super::dto::{sweep_item, SweepRequest, SweepStarted, SweepStatusDto};
use super::problem::{query_bool, query_pairs, ApiError, JsonBody, Problem, QueryBool};
use super::sessions::guarded;
use super::AppState;

/// CPU-bound work on the blocking pool ([`crate::api::call::blocking`]).
pub(crate) async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    crate::api::call::blocking(f).await.map_err(ApiError::from)?
}

/// What `POST /v1/missions` answers with (the `format` query parameter).
#[derive(Debug, Clone, Copy, PartialEq, Eq, utoipa::ToSchema)]
#[schema(rename_all = "lowercase")]
enum MissionFormat {
    Json,
    Csv,
    Svg,
}

/// Flies one mission on the nonlinear plant.
///
/// The body is the CLI's mission JSON (every field optional; `{}` is the paper scenario with
/// the tuned constrained MPC; `GET /v1/scenarios/paper` shows every field with its default).
/// With `compare=true` the mission is flown once per control law (constrained MPC,
/// unconstrained MPC, LQR), as the CLI's `--compare` does.
#[utoipa::path(
    post,
    path = "/v1/missions",
    tag = "missions",
    params(
        ("format" = inline(Option<MissionFormat>), Query, description = "`json` (default): the result document; `csv`: the trajectory (t, outputs, inputs, references); `svg`: a figure of the paper's Figure 2 panels (positions with references and bounds, attitude, swing angles with bounds, thrust, torques)"),
        ("compare" = inline(Option<QueryBool>), Query, description = "Fly the mission with each control law (mpc, mpc-unconstrained, lqr): `json` answers `{\"results\": [...]}`, `csv` gains a `controller` column, `svg` overlays them (the paper's Figure 3). Default false."),
    ),
    request_body(content = Object, description = "A mission document (an empty body is `{}`): the mission JSON of the CLI (see `GET /v1/scenarios/paper` for every field and its default; unknown fields are errors).",
        example = json!({"duration": 2, "plant": {"payload_mass": 0.05}, "controller": {"estimator": "full-state"}})),
    responses(
        (status = 200, description = "The result document (`format=json`), the trajectory CSV (`format=csv`) or the figure (`format=svg`)",
            content(
                (Object = "application/json"),
                (String = "text/csv"),
                (String = "image/svg+xml"),
            )),
        (status = 400, description = "Malformed JSON", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid mission field or query parameter", body = Problem, content_type = "application/problem+json"),
    )
)]
pub(crate) async fn run_mission(
    State(state): State<AppState>,
    uri: Uri,
    JsonBody(doc): JsonBody<Value>,
) -> Result<Response, ApiError> {
    let mut format = MissionFormat::Json;
    let mut compare = false;
    for (name, value) in query_pairs(uri.query(), &["format", "compare"])? {
        match name {
            "compare" => compare = query_bool(name, value)?,
            _ => {
                format = match value {
                    "json" => MissionFormat::Json,
                    "csv" => MissionFormat::Csv,
                    "svg" => MissionFormat::Svg,
                    other => return Err(ApiError::invalid("format", format!("expected json, csv or svg, got `{other}`"))),
                }
            }
        }
    }
    let jobs = state.service.jobs.clone();
    let (spec, results) = blocking(move || {
        let spec = parse_mission_value(doc).map_err(ApiError::from_input)?;
        let results = if compare {
            guarded(|| jobs.run_compare(&spec))?
        } else {
            vec![(spec.controller.kind, guarded(|| jobs.run_one(&spec))?)]
        };
        Ok((spec, results))
    })
    .await?;
    let estimator = spec.controller.estimator;
    let docs = || results.iter().map(|(k, r)| ResultDoc::new(*k, estimator, r)).collect::<Vec<_>>();
    Ok(match (format, results.as_slice()) {
        (MissionFormat::Csv, [(_, one)]) if !compare => csv_response(trajectory_csv(one, None)),
        (MissionFormat::Csv, _) => csv_response(compare_csv(&results)),
        (MissionFormat::Json, [_]) if !compare => Json(docs().remove(0)).into_response(),
        (MissionFormat::Json, _) => Json(CompareDoc { results: docs() }).into_response(),
        (MissionFormat::Svg, _) => {
            let docs = docs();
            let svg = if compare { compare_svg(&docs, None) } else { mission_svg(&docs[0]) };
            let svg = svg.map_err(|e| ApiError::internal(&e.to_string()))?;
            ([(header::CONTENT_TYPE, "image/svg+xml")], svg).into_response()
        }
    })
}

fn csv_response(body: String) -> Response {
    ([(header::CONTENT_TYPE, "text/csv; charset=utf-8")], body).into_response()
}

/// One step of a dotted path: an object key or an array index.
#[derive(Debug, Clone, PartialEq)]
enum Step {
    Key(String),
    Index(usize),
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

/// The cartesian product of `grid` over `base`: one mission spec per combination, the first
/// path varying slowest. Errors name `grid.<path>` (a bad path or value) or `base.<path>`.
fn expand_grid(base: Value, grid: Map<String, Value>, max: usize) -> Result<Vec<MissionSpec>, ApiError> {
    if !base.is_object() {
        return Err(ApiError::invalid("base", format!("expected a mission object, got {}", kind_of(&base))));
    }
    if grid.is_empty() {
        return Err(ApiError::invalid("grid", "expected at least one path with its values, got an empty object"));
    }
    let mut axes: Vec<(String, Vec<Step>, Vec<Value>)> = Vec::with_capacity(grid.len());
    let mut total: usize = 1;
    for (key, values) in grid {
        let field = format!("grid.{key}");
        let steps = parse_path(&key).ok_or_else(|| {
            ApiError::invalid(
                &field,
                "expected a dotted path into the mission document, like plant.payload_mass or controller.q[6]",
            )
        })?;
        let values = match values {
            Value::Array(v) if !v.is_empty() => v,
            other => {
                return Err(ApiError::invalid(
                    field,
                    format!("expected a non-empty list of values, got {}", kind_of(&other)),
                ))
            }
        };
        total = total.saturating_mul(values.len());
        axes.push((key, steps, values));
    }
    if total > max {
        return Err(ApiError::invalid("grid", format!("expected at most {max} combinations, got {total}")));
    }
    let mut specs = Vec::with_capacity(total);
    for n in 0..total {
        // Mixed-radix digits of n, the last axis fastest.
        let mut picks = vec![0; axes.len()];
        let mut rest = n;
        for (a, (_, _, values)) in axes.iter().enumerate().rev() {
            picks[a] = rest % values.len();
            rest /= values.len();
        }
        let mut doc = base.clone();
        for ((key, steps, values), &j) in axes.iter().zip(&picks) {
            set_path(&mut doc, steps, values[j].clone()).map_err(|m| ApiError::invalid(format!("grid.{key}"), m))?;
        }
        let spec = parse_mission_value(doc).map_err(|e: InputError| {
            let at = e.path.indexed();
            match axes.iter().zip(&picks).find(|((key, _, _), _)| at == *key || at.starts_with(&format!("{key}["))) {
                Some(((key, _, _), j)) => ApiError::invalid(format!("grid.{key}[{j}]"), e.message),
                None => ApiError::from_input_at(&FieldPath::new("base"), e),
            }
        })?;
        specs.push(spec);
    }
    Ok(specs)
}

/// The missions a sweep request asks for.
fn sweep_specs(body: SweepRequest, max: usize) -> Result<Vec<MissionSpec>, ApiError> {
    match (body.missions, body.base, body.grid) {
        (Some(missions), None, None) => {
            if missions.is_empty() || missions.len() > max {
                return Err(ApiError::invalid(
                    "missions",
                    format!("expected 1 ..= {max} missions, got {}", missions.len()),
                ));
            }
            missions
                .into_iter()
                .enumerate()
                .map(|(i, doc)| {
                    parse_mission_value(doc).map_err(|e| ApiError::from_input_at(&FieldPath::new("missions").index(i), e))
                })
                .collect()
        }
        (None, base, Some(grid)) => expand_grid(base.unwrap_or_else(|| Value::Object(Map::new())), grid, max),
        (Some(_), _, _) => {
            Err(ApiError::invalid("missions", "expected either `missions` or `base` with `grid`, got both"))
        }
        (None, Some(_), None) => Err(ApiError::invalid("grid", "expected the grid to sweep over `base`, got none")),
        (None, None, None) => {
            Err(ApiError::invalid("missions", "expected `missions`, or `base` with `grid`, got neither"))
        }
    }
}

/// Starts a sweep: many missions flown in the background on a bounded pool.
#[utoipa::path(
    post,
    path = "/v1/sweeps",
    tag = "missions",
    request_body(content = SweepRequest, example = json!({"base": {"duration": 1}, "grid": {"plant.payload_mass": [0.02, 0.04]}})),
    responses(
        (status = 202, description = "Started; poll `status_url`", body = SweepStarted,
            headers(("Location" = String, description = "`/v1/sweeps/{id}`"))),
        (status = 400, description = "Malformed JSON", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid field (in `missions[i].…`, `base.…` or `grid.…`)", body = Problem, content_type = "application/problem+json"),
        (status = 429, description = "Too many sweeps running", body = Problem, content_type = "application/problem+json"),
    )
)]
pub(crate) async fn start_sweep(
    State(state): State<AppState>,
    JsonBody(body): JsonBody<SweepRequest>,
) -> Result<Response, ApiError> {
    let max = state.service.jobs.limits().max_sweep_missions;
    let keep = if body.trajectories { Keep::Trajectories } else { Keep::Summary };
    let specs = blocking(move || sweep_specs(body, max)).await?;
    let total = specs.len();
    let id = guarded(|| state.service.jobs.start(specs, keep))?;
    let status_url = format!("/v1/sweeps/{id}");
    let body = SweepStarted { id, total, status_url: status_url.clone() };
    Ok((StatusCode::ACCEPTED, [(header::LOCATION, status_url)], Json(body)).into_response())
}

/// Where a sweep stands; with its results once every mission has finished.
#[utoipa::path(
    get,
    path = "/v1/sweeps/{id}",
    tag = "missions",
    params(
        ("id" = String, Path, description = "Sweep id: 32 hex digits, after `NAME.` when the server has an instance name"),
        ("trajectories" = inline(Option<QueryBool>), Query, description = "Full result documents instead of metrics only (default false); only for a sweep started with `\"trajectories\": true`"),
    ),
    responses(
        (status = 200, description = "Progress, and the results when finished", body = SweepStatusDto),
        (status = 404, description = "No such sweep", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid query parameter", body = Problem, content_type = "application/problem+json"),
    )
)]
pub(crate) async fn get_sweep(
    State(state): State<AppState>,
    Path(id): Path<String>,
    uri: Uri,
) -> Result<Json<SweepStatusDto>, ApiError> {
    let mut full = false;
    for (name, value) in query_pairs(uri.query(), &["trajectories"])? {
        full = query_bool(name, value)?;
    }
    let status = guarded(|| state.service.jobs.status(&id))?;
    if full && status.keep != Keep::Trajectories {
        return Err(ApiError::invalid(
            "trajectories",
            "expected false: this sweep kept the metrics only (start it with `\"trajectories\": true` to keep them)",
        ));
    }
    let results = status.results.as_ref().map(|results| {
        results.iter().zip(status.flown.iter()).enumerate().map(|(i, (r, &flown))| sweep_item(i, flown, r, full)).collect()
    });
    Ok(Json(SweepStatusDto {
        id: status.id,
        state: status.state.to_string(),
        done: status.done,
        total: status.total,
        elapsed_s: status.elapsed_s,
        results,
    }))
}

/// Cancels a sweep (missions not yet started are skipped) and drops its record.
#[utoipa::path(
    delete,
    path = "/v1/sweeps/{id}",
    tag = "missions",
    params(("id" = String, Path, description = "Sweep id: 32 hex digits, after `NAME.` when the server has an instance name")),
    responses(
        (status = 204, description = "Cancelled and dropped"),
        (status = 404, description = "No such sweep", body = Problem, content_type = "application/problem+json"),
    )
)]
pub(crate) async fn delete_sweep(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    guarded(|| state.service.jobs.remove(&id))?;
    Ok(StatusCode::NO_CONTENT)
}

/// The paper scenario as a complete mission document: every field with its default value,
/// a starting point to edit (posting it back flies the same mission as `{}`).
#[utoipa::path(
    get,
    path = "/v1/scenarios/paper",
    tag = "missions",
    responses((status = 200, description = "The effective mission document of `{}`", content_type = "application/json", body = Object))
)]
pub(crate) async fn paper_scenario() -> Result<Response, ApiError> {
    let spec =
        parse_mission("{}").map_err(|e| ApiError::internal(&format!("the empty mission does not parse: {e}")))?;
    Ok(([(header::CONTENT_TYPE, "application/json")], render_mission(&spec)).into_response())
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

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
        let Value::Object(grid) = grid else { unreachable!() };
        let specs = expand_grid(json!({}), grid, 100).unwrap();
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
        let Value::Object(grid) = json!({"plant.payload_mass": [0.02, -1.0]}) else { unreachable!() };
        let e = expand_grid(json!({}), grid, 100).unwrap_err();
        assert_eq!(e.problem().errors[0].field, "grid.plant.payload_mass[1]");
        let Value::Object(grid) = json!({"plant.payload_mass": [0.02, 0.03], "x": [1, 2]}) else { unreachable!() };
        assert_eq!(expand_grid(json!({}), grid.clone(), 3).unwrap_err().problem().errors[0].field, "grid");
        let e = expand_grid(json!({"duration": -1}), grid, 100).unwrap_err();
        assert_eq!(e.problem().errors[0].field, "grid.x[0]");
    }
}
