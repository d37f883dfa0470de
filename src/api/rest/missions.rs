//! Mission routes: fly one mission, start/poll/cancel a sweep (explicit list or parameter grid), and the paper scenario's document.

use axum::extract::{Path, State};
use axum::http::{header, StatusCode, Uri};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde_json::Value;

use crate::doc::{
    compare_csv, compare_svg, mission_svg, parse_mission, parse_mission_value, render_mission, trajectory_csv, CompareDoc,
    ResultDoc, SweepPlan,
};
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
/// unconstrained MPC, LQR, the nonlinear law), as the CLI's `--compare` does.
#[utoipa::path(
    post,
    path = "/v1/missions",
    tag = "missions",
    params(
        ("format" = inline(Option<MissionFormat>), Query, description = "`json` (default): the result document; `csv`: the trajectory (t, outputs, inputs, references); `svg`: a figure of the paper's Figure 2 panels (positions with references and bounds, attitude, swing angles with bounds, thrust, torques)"),
        ("compare" = inline(Option<QueryBool>), Query, description = "Fly the mission with each control law (mpc, mpc-unconstrained, lqr, nonlinear; the nonlinear law at ts = 0.01 s when the mission's is longer): `json` answers `{\"results\": [...]}`, `csv` gains a `controller` column, `svg` overlays them (the paper's Figure 3). Default false."),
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

/// The missions a sweep request asks for, every one built and checked before any flies.
fn sweep_specs(body: SweepRequest, max: usize) -> Result<Vec<MissionSpec>, ApiError> {
    SweepPlan::new(body.missions, body.base, body.grid, body.repeat, max)
        .and_then(|plan| plan.specs())
        .map_err(ApiError::from_input)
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
