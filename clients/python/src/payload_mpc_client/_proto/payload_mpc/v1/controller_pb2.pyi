from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Bounds(_message.Message):
    __slots__ = ("lower", "upper", "soft")
    LOWER_FIELD_NUMBER: _ClassVar[int]
    UPPER_FIELD_NUMBER: _ClassVar[int]
    SOFT_FIELD_NUMBER: _ClassVar[int]
    lower: _containers.RepeatedScalarFieldContainer[float]
    upper: _containers.RepeatedScalarFieldContainer[float]
    soft: bool
    def __init__(self, lower: _Optional[_Iterable[float]] = ..., upper: _Optional[_Iterable[float]] = ..., soft: _Optional[bool] = ...) -> None: ...

class Constraints(_message.Message):
    __slots__ = ("outputs", "states", "inputs", "rates")
    OUTPUTS_FIELD_NUMBER: _ClassVar[int]
    STATES_FIELD_NUMBER: _ClassVar[int]
    INPUTS_FIELD_NUMBER: _ClassVar[int]
    RATES_FIELD_NUMBER: _ClassVar[int]
    outputs: Bounds
    states: Bounds
    inputs: Bounds
    rates: Bounds
    def __init__(self, outputs: _Optional[_Union[Bounds, _Mapping]] = ..., states: _Optional[_Union[Bounds, _Mapping]] = ..., inputs: _Optional[_Union[Bounds, _Mapping]] = ..., rates: _Optional[_Union[Bounds, _Mapping]] = ...) -> None: ...

class PhysicalParams(_message.Message):
    __slots__ = ("quad_mass", "payload_mass", "arm_length", "cable_length", "gravity", "ix", "iy", "iz", "ip")
    QUAD_MASS_FIELD_NUMBER: _ClassVar[int]
    PAYLOAD_MASS_FIELD_NUMBER: _ClassVar[int]
    ARM_LENGTH_FIELD_NUMBER: _ClassVar[int]
    CABLE_LENGTH_FIELD_NUMBER: _ClassVar[int]
    GRAVITY_FIELD_NUMBER: _ClassVar[int]
    IX_FIELD_NUMBER: _ClassVar[int]
    IY_FIELD_NUMBER: _ClassVar[int]
    IZ_FIELD_NUMBER: _ClassVar[int]
    IP_FIELD_NUMBER: _ClassVar[int]
    quad_mass: float
    payload_mass: float
    arm_length: float
    cable_length: float
    gravity: float
    ix: float
    iy: float
    iz: float
    ip: float
    def __init__(self, quad_mass: _Optional[float] = ..., payload_mass: _Optional[float] = ..., arm_length: _Optional[float] = ..., cable_length: _Optional[float] = ..., gravity: _Optional[float] = ..., ix: _Optional[float] = ..., iy: _Optional[float] = ..., iz: _Optional[float] = ..., ip: _Optional[float] = ...) -> None: ...

class KalmanSettings(_message.Message):
    __slots__ = ("process", "identity", "measurement", "disturbance_states", "disturbance", "noise_std", "prediction", "disturbance_scale", "cable_bank", "noise_reference", "estimate_noise", "initial_disturbance")
    PROCESS_FIELD_NUMBER: _ClassVar[int]
    IDENTITY_FIELD_NUMBER: _ClassVar[int]
    MEASUREMENT_FIELD_NUMBER: _ClassVar[int]
    DISTURBANCE_STATES_FIELD_NUMBER: _ClassVar[int]
    DISTURBANCE_FIELD_NUMBER: _ClassVar[int]
    NOISE_STD_FIELD_NUMBER: _ClassVar[int]
    PREDICTION_FIELD_NUMBER: _ClassVar[int]
    DISTURBANCE_SCALE_FIELD_NUMBER: _ClassVar[int]
    CABLE_BANK_FIELD_NUMBER: _ClassVar[int]
    NOISE_REFERENCE_FIELD_NUMBER: _ClassVar[int]
    ESTIMATE_NOISE_FIELD_NUMBER: _ClassVar[int]
    INITIAL_DISTURBANCE_FIELD_NUMBER: _ClassVar[int]
    process: float
    identity: float
    measurement: float
    disturbance_states: bool
    disturbance: float
    noise_std: _containers.RepeatedScalarFieldContainer[float]
    prediction: str
    disturbance_scale: _containers.RepeatedScalarFieldContainer[float]
    cable_bank: _containers.RepeatedScalarFieldContainer[float]
    noise_reference: _containers.RepeatedScalarFieldContainer[float]
    estimate_noise: bool
    initial_disturbance: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, process: _Optional[float] = ..., identity: _Optional[float] = ..., measurement: _Optional[float] = ..., disturbance_states: _Optional[bool] = ..., disturbance: _Optional[float] = ..., noise_std: _Optional[_Iterable[float]] = ..., prediction: _Optional[str] = ..., disturbance_scale: _Optional[_Iterable[float]] = ..., cable_bank: _Optional[_Iterable[float]] = ..., noise_reference: _Optional[_Iterable[float]] = ..., estimate_noise: _Optional[bool] = ..., initial_disturbance: _Optional[_Iterable[float]] = ...) -> None: ...

class SoftPenalty(_message.Message):
    __slots__ = ("linear", "quadratic", "scale")
    LINEAR_FIELD_NUMBER: _ClassVar[int]
    QUADRATIC_FIELD_NUMBER: _ClassVar[int]
    SCALE_FIELD_NUMBER: _ClassVar[int]
    linear: float
    quadratic: float
    scale: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, linear: _Optional[float] = ..., quadratic: _Optional[float] = ..., scale: _Optional[_Iterable[float]] = ...) -> None: ...

class Scenario(_message.Message):
    __slots__ = ("cable_length", "payload_mass")
    CABLE_LENGTH_FIELD_NUMBER: _ClassVar[int]
    PAYLOAD_MASS_FIELD_NUMBER: _ClassVar[int]
    cable_length: float
    payload_mass: float
    def __init__(self, cable_length: _Optional[float] = ..., payload_mass: _Optional[float] = ...) -> None: ...

class ControllerConfig(_message.Message):
    __slots__ = ("preset", "kind", "estimator", "solver", "ts", "ny", "nu", "q", "r", "params", "coefficients", "constraints", "tightening", "penalty", "kalman", "max_iter", "saturate_baselines", "actuator_lag", "scenario", "torque_adaptation")
    PRESET_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    ESTIMATOR_FIELD_NUMBER: _ClassVar[int]
    SOLVER_FIELD_NUMBER: _ClassVar[int]
    TS_FIELD_NUMBER: _ClassVar[int]
    NY_FIELD_NUMBER: _ClassVar[int]
    NU_FIELD_NUMBER: _ClassVar[int]
    Q_FIELD_NUMBER: _ClassVar[int]
    R_FIELD_NUMBER: _ClassVar[int]
    PARAMS_FIELD_NUMBER: _ClassVar[int]
    COEFFICIENTS_FIELD_NUMBER: _ClassVar[int]
    CONSTRAINTS_FIELD_NUMBER: _ClassVar[int]
    TIGHTENING_FIELD_NUMBER: _ClassVar[int]
    PENALTY_FIELD_NUMBER: _ClassVar[int]
    KALMAN_FIELD_NUMBER: _ClassVar[int]
    MAX_ITER_FIELD_NUMBER: _ClassVar[int]
    SATURATE_BASELINES_FIELD_NUMBER: _ClassVar[int]
    ACTUATOR_LAG_FIELD_NUMBER: _ClassVar[int]
    SCENARIO_FIELD_NUMBER: _ClassVar[int]
    TORQUE_ADAPTATION_FIELD_NUMBER: _ClassVar[int]
    preset: str
    kind: str
    estimator: str
    solver: str
    ts: float
    ny: int
    nu: int
    q: _containers.RepeatedScalarFieldContainer[float]
    r: _containers.RepeatedScalarFieldContainer[float]
    params: PhysicalParams
    coefficients: str
    constraints: Constraints
    tightening: _containers.RepeatedScalarFieldContainer[float]
    penalty: SoftPenalty
    kalman: KalmanSettings
    max_iter: int
    saturate_baselines: bool
    actuator_lag: _containers.RepeatedScalarFieldContainer[float]
    scenario: Scenario
    torque_adaptation: TorqueAdaptation
    def __init__(self, preset: _Optional[str] = ..., kind: _Optional[str] = ..., estimator: _Optional[str] = ..., solver: _Optional[str] = ..., ts: _Optional[float] = ..., ny: _Optional[int] = ..., nu: _Optional[int] = ..., q: _Optional[_Iterable[float]] = ..., r: _Optional[_Iterable[float]] = ..., params: _Optional[_Union[PhysicalParams, _Mapping]] = ..., coefficients: _Optional[str] = ..., constraints: _Optional[_Union[Constraints, _Mapping]] = ..., tightening: _Optional[_Iterable[float]] = ..., penalty: _Optional[_Union[SoftPenalty, _Mapping]] = ..., kalman: _Optional[_Union[KalmanSettings, _Mapping]] = ..., max_iter: _Optional[int] = ..., saturate_baselines: _Optional[bool] = ..., actuator_lag: _Optional[_Iterable[float]] = ..., scenario: _Optional[_Union[Scenario, _Mapping]] = ..., torque_adaptation: _Optional[_Union[TorqueAdaptation, _Mapping]] = ...) -> None: ...

class TorqueAdaptation(_message.Message):
    __slots__ = ("enabled", "prior", "forgetting")
    ENABLED_FIELD_NUMBER: _ClassVar[int]
    PRIOR_FIELD_NUMBER: _ClassVar[int]
    FORGETTING_FIELD_NUMBER: _ClassVar[int]
    enabled: bool
    prior: float
    forgetting: float
    def __init__(self, enabled: _Optional[bool] = ..., prior: _Optional[float] = ..., forgetting: _Optional[float] = ...) -> None: ...

class CreateSessionRequest(_message.Message):
    __slots__ = ("controller", "reference", "deadline_us")
    CONTROLLER_FIELD_NUMBER: _ClassVar[int]
    REFERENCE_FIELD_NUMBER: _ClassVar[int]
    DEADLINE_US_FIELD_NUMBER: _ClassVar[int]
    controller: ControllerConfig
    reference: _containers.RepeatedScalarFieldContainer[float]
    deadline_us: float
    def __init__(self, controller: _Optional[_Union[ControllerConfig, _Mapping]] = ..., reference: _Optional[_Iterable[float]] = ..., deadline_us: _Optional[float] = ...) -> None: ...

class SessionRef(_message.Message):
    __slots__ = ("session_id",)
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    def __init__(self, session_id: _Optional[str] = ...) -> None: ...

class SessionInfo(_message.Message):
    __slots__ = ("id", "next_k", "idle_s", "kind", "estimator", "ts", "ny", "nu", "reference", "deadline_us", "last_status", "controller_json", "secret")
    ID_FIELD_NUMBER: _ClassVar[int]
    NEXT_K_FIELD_NUMBER: _ClassVar[int]
    IDLE_S_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    ESTIMATOR_FIELD_NUMBER: _ClassVar[int]
    TS_FIELD_NUMBER: _ClassVar[int]
    NY_FIELD_NUMBER: _ClassVar[int]
    NU_FIELD_NUMBER: _ClassVar[int]
    REFERENCE_FIELD_NUMBER: _ClassVar[int]
    DEADLINE_US_FIELD_NUMBER: _ClassVar[int]
    LAST_STATUS_FIELD_NUMBER: _ClassVar[int]
    CONTROLLER_JSON_FIELD_NUMBER: _ClassVar[int]
    SECRET_FIELD_NUMBER: _ClassVar[int]
    id: str
    next_k: int
    idle_s: float
    kind: str
    estimator: str
    ts: float
    ny: int
    nu: int
    reference: _containers.RepeatedScalarFieldContainer[float]
    deadline_us: float
    last_status: str
    controller_json: str
    secret: str
    def __init__(self, id: _Optional[str] = ..., next_k: _Optional[int] = ..., idle_s: _Optional[float] = ..., kind: _Optional[str] = ..., estimator: _Optional[str] = ..., ts: _Optional[float] = ..., ny: _Optional[int] = ..., nu: _Optional[int] = ..., reference: _Optional[_Iterable[float]] = ..., deadline_us: _Optional[float] = ..., last_status: _Optional[str] = ..., controller_json: _Optional[str] = ..., secret: _Optional[str] = ...) -> None: ...

class ListSessionsRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ListSessionsReply(_message.Message):
    __slots__ = ("sessions",)
    SESSIONS_FIELD_NUMBER: _ClassVar[int]
    sessions: _containers.RepeatedCompositeFieldContainer[SessionInfo]
    def __init__(self, sessions: _Optional[_Iterable[_Union[SessionInfo, _Mapping]]] = ...) -> None: ...

class DeleteSessionReply(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class Preview(_message.Message):
    __slots__ = ("values",)
    VALUES_FIELD_NUMBER: _ClassVar[int]
    values: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, values: _Optional[_Iterable[float]] = ...) -> None: ...

class Reference(_message.Message):
    __slots__ = ("setpoint", "preview")
    SETPOINT_FIELD_NUMBER: _ClassVar[int]
    PREVIEW_FIELD_NUMBER: _ClassVar[int]
    setpoint: Setpoint
    preview: Preview
    def __init__(self, setpoint: _Optional[_Union[Setpoint, _Mapping]] = ..., preview: _Optional[_Union[Preview, _Mapping]] = ...) -> None: ...

class Setpoint(_message.Message):
    __slots__ = ("values",)
    VALUES_FIELD_NUMBER: _ClassVar[int]
    values: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, values: _Optional[_Iterable[float]] = ...) -> None: ...

class StepRequest(_message.Message):
    __slots__ = ("session_id", "k", "outputs", "state", "reference", "bounds")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    K_FIELD_NUMBER: _ClassVar[int]
    OUTPUTS_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    REFERENCE_FIELD_NUMBER: _ClassVar[int]
    BOUNDS_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    k: int
    outputs: _containers.RepeatedScalarFieldContainer[float]
    state: _containers.RepeatedScalarFieldContainer[float]
    reference: Reference
    bounds: StepBounds
    def __init__(self, session_id: _Optional[str] = ..., k: _Optional[int] = ..., outputs: _Optional[_Iterable[float]] = ..., state: _Optional[_Iterable[float]] = ..., reference: _Optional[_Union[Reference, _Mapping]] = ..., bounds: _Optional[_Union[StepBounds, _Mapping]] = ...) -> None: ...

class StepBounds(_message.Message):
    __slots__ = ("outputs", "states", "inputs")
    OUTPUTS_FIELD_NUMBER: _ClassVar[int]
    STATES_FIELD_NUMBER: _ClassVar[int]
    INPUTS_FIELD_NUMBER: _ClassVar[int]
    outputs: _containers.RepeatedCompositeFieldContainer[BoundValues]
    states: _containers.RepeatedCompositeFieldContainer[BoundValues]
    inputs: _containers.RepeatedCompositeFieldContainer[BoundValues]
    def __init__(self, outputs: _Optional[_Iterable[_Union[BoundValues, _Mapping]]] = ..., states: _Optional[_Iterable[_Union[BoundValues, _Mapping]]] = ..., inputs: _Optional[_Iterable[_Union[BoundValues, _Mapping]]] = ...) -> None: ...

class BoundValues(_message.Message):
    __slots__ = ("lower", "upper")
    LOWER_FIELD_NUMBER: _ClassVar[int]
    UPPER_FIELD_NUMBER: _ClassVar[int]
    lower: _containers.RepeatedScalarFieldContainer[float]
    upper: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, lower: _Optional[_Iterable[float]] = ..., upper: _Optional[_Iterable[float]] = ...) -> None: ...

class FieldError(_message.Message):
    __slots__ = ("field", "description")
    FIELD_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTION_FIELD_NUMBER: _ClassVar[int]
    field: str
    description: str
    def __init__(self, field: _Optional[str] = ..., description: _Optional[str] = ...) -> None: ...

class StepReply(_message.Message):
    __slots__ = ("k", "u", "body_torques", "status", "d_hat", "path", "iterations", "solve_time_us", "active_constraints", "slacks", "du", "error_code", "error", "model_in_use", "model_weights", "torque_gain", "learnt_noise")
    class SlacksEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    K_FIELD_NUMBER: _ClassVar[int]
    U_FIELD_NUMBER: _ClassVar[int]
    BODY_TORQUES_FIELD_NUMBER: _ClassVar[int]
    STATUS_FIELD_NUMBER: _ClassVar[int]
    D_HAT_FIELD_NUMBER: _ClassVar[int]
    PATH_FIELD_NUMBER: _ClassVar[int]
    ITERATIONS_FIELD_NUMBER: _ClassVar[int]
    SOLVE_TIME_US_FIELD_NUMBER: _ClassVar[int]
    ACTIVE_CONSTRAINTS_FIELD_NUMBER: _ClassVar[int]
    SLACKS_FIELD_NUMBER: _ClassVar[int]
    DU_FIELD_NUMBER: _ClassVar[int]
    ERROR_CODE_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    MODEL_IN_USE_FIELD_NUMBER: _ClassVar[int]
    MODEL_WEIGHTS_FIELD_NUMBER: _ClassVar[int]
    TORQUE_GAIN_FIELD_NUMBER: _ClassVar[int]
    LEARNT_NOISE_FIELD_NUMBER: _ClassVar[int]
    k: int
    u: _containers.RepeatedScalarFieldContainer[float]
    body_torques: _containers.RepeatedScalarFieldContainer[float]
    status: str
    d_hat: _containers.RepeatedScalarFieldContainer[float]
    path: str
    iterations: int
    solve_time_us: float
    active_constraints: _containers.RepeatedScalarFieldContainer[str]
    slacks: _containers.ScalarMap[str, float]
    du: _containers.RepeatedScalarFieldContainer[float]
    error_code: str
    error: _containers.RepeatedCompositeFieldContainer[FieldError]
    model_in_use: int
    model_weights: _containers.RepeatedScalarFieldContainer[float]
    torque_gain: _containers.RepeatedScalarFieldContainer[float]
    learnt_noise: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, k: _Optional[int] = ..., u: _Optional[_Iterable[float]] = ..., body_torques: _Optional[_Iterable[float]] = ..., status: _Optional[str] = ..., d_hat: _Optional[_Iterable[float]] = ..., path: _Optional[str] = ..., iterations: _Optional[int] = ..., solve_time_us: _Optional[float] = ..., active_constraints: _Optional[_Iterable[str]] = ..., slacks: _Optional[_Mapping[str, float]] = ..., du: _Optional[_Iterable[float]] = ..., error_code: _Optional[str] = ..., error: _Optional[_Iterable[_Union[FieldError, _Mapping]]] = ..., model_in_use: _Optional[int] = ..., model_weights: _Optional[_Iterable[float]] = ..., torque_gain: _Optional[_Iterable[float]] = ..., learnt_noise: _Optional[_Iterable[float]] = ...) -> None: ...

class RunMissionRequest(_message.Message):
    __slots__ = ("mission_json", "include_trajectory")
    MISSION_JSON_FIELD_NUMBER: _ClassVar[int]
    INCLUDE_TRAJECTORY_FIELD_NUMBER: _ClassVar[int]
    mission_json: str
    include_trajectory: bool
    def __init__(self, mission_json: _Optional[str] = ..., include_trajectory: _Optional[bool] = ...) -> None: ...

class Metrics(_message.Message):
    __slots__ = ("cost", "max_alpha", "max_beta", "settling_x", "settling_y", "settling_z", "settling_alpha", "settling_beta", "overshoot_x", "overshoot_y", "overshoot_z", "violation_max", "violation_integral", "status_counts", "solve_time_p50_us", "solve_time_p99_us", "solve_time_max_us")
    class StatusCountsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: int
        def __init__(self, key: _Optional[str] = ..., value: _Optional[int] = ...) -> None: ...
    COST_FIELD_NUMBER: _ClassVar[int]
    MAX_ALPHA_FIELD_NUMBER: _ClassVar[int]
    MAX_BETA_FIELD_NUMBER: _ClassVar[int]
    SETTLING_X_FIELD_NUMBER: _ClassVar[int]
    SETTLING_Y_FIELD_NUMBER: _ClassVar[int]
    SETTLING_Z_FIELD_NUMBER: _ClassVar[int]
    SETTLING_ALPHA_FIELD_NUMBER: _ClassVar[int]
    SETTLING_BETA_FIELD_NUMBER: _ClassVar[int]
    OVERSHOOT_X_FIELD_NUMBER: _ClassVar[int]
    OVERSHOOT_Y_FIELD_NUMBER: _ClassVar[int]
    OVERSHOOT_Z_FIELD_NUMBER: _ClassVar[int]
    VIOLATION_MAX_FIELD_NUMBER: _ClassVar[int]
    VIOLATION_INTEGRAL_FIELD_NUMBER: _ClassVar[int]
    STATUS_COUNTS_FIELD_NUMBER: _ClassVar[int]
    SOLVE_TIME_P50_US_FIELD_NUMBER: _ClassVar[int]
    SOLVE_TIME_P99_US_FIELD_NUMBER: _ClassVar[int]
    SOLVE_TIME_MAX_US_FIELD_NUMBER: _ClassVar[int]
    cost: float
    max_alpha: float
    max_beta: float
    settling_x: float
    settling_y: float
    settling_z: float
    settling_alpha: float
    settling_beta: float
    overshoot_x: float
    overshoot_y: float
    overshoot_z: float
    violation_max: float
    violation_integral: float
    status_counts: _containers.ScalarMap[str, int]
    solve_time_p50_us: float
    solve_time_p99_us: float
    solve_time_max_us: float
    def __init__(self, cost: _Optional[float] = ..., max_alpha: _Optional[float] = ..., max_beta: _Optional[float] = ..., settling_x: _Optional[float] = ..., settling_y: _Optional[float] = ..., settling_z: _Optional[float] = ..., settling_alpha: _Optional[float] = ..., settling_beta: _Optional[float] = ..., overshoot_x: _Optional[float] = ..., overshoot_y: _Optional[float] = ..., overshoot_z: _Optional[float] = ..., violation_max: _Optional[float] = ..., violation_integral: _Optional[float] = ..., status_counts: _Optional[_Mapping[str, int]] = ..., solve_time_p50_us: _Optional[float] = ..., solve_time_p99_us: _Optional[float] = ..., solve_time_max_us: _Optional[float] = ...) -> None: ...

class MissionResult(_message.Message):
    __slots__ = ("termination", "termination_message", "end_time", "metrics", "t", "outputs", "inputs", "result_json")
    TERMINATION_FIELD_NUMBER: _ClassVar[int]
    TERMINATION_MESSAGE_FIELD_NUMBER: _ClassVar[int]
    END_TIME_FIELD_NUMBER: _ClassVar[int]
    METRICS_FIELD_NUMBER: _ClassVar[int]
    T_FIELD_NUMBER: _ClassVar[int]
    OUTPUTS_FIELD_NUMBER: _ClassVar[int]
    INPUTS_FIELD_NUMBER: _ClassVar[int]
    RESULT_JSON_FIELD_NUMBER: _ClassVar[int]
    termination: str
    termination_message: str
    end_time: float
    metrics: Metrics
    t: _containers.RepeatedScalarFieldContainer[float]
    outputs: _containers.RepeatedScalarFieldContainer[float]
    inputs: _containers.RepeatedScalarFieldContainer[float]
    result_json: str
    def __init__(self, termination: _Optional[str] = ..., termination_message: _Optional[str] = ..., end_time: _Optional[float] = ..., metrics: _Optional[_Union[Metrics, _Mapping]] = ..., t: _Optional[_Iterable[float]] = ..., outputs: _Optional[_Iterable[float]] = ..., inputs: _Optional[_Iterable[float]] = ..., result_json: _Optional[str] = ...) -> None: ...

class RunSweepRequest(_message.Message):
    __slots__ = ("missions_json", "include_trajectories", "sweep_json")
    MISSIONS_JSON_FIELD_NUMBER: _ClassVar[int]
    INCLUDE_TRAJECTORIES_FIELD_NUMBER: _ClassVar[int]
    SWEEP_JSON_FIELD_NUMBER: _ClassVar[int]
    missions_json: _containers.RepeatedScalarFieldContainer[str]
    include_trajectories: bool
    sweep_json: str
    def __init__(self, missions_json: _Optional[_Iterable[str]] = ..., include_trajectories: _Optional[bool] = ..., sweep_json: _Optional[str] = ...) -> None: ...

class SweepProgress(_message.Message):
    __slots__ = ("done", "total")
    DONE_FIELD_NUMBER: _ClassVar[int]
    TOTAL_FIELD_NUMBER: _ClassVar[int]
    done: int
    total: int
    def __init__(self, done: _Optional[int] = ..., total: _Optional[int] = ...) -> None: ...

class SweepItem(_message.Message):
    __slots__ = ("index", "result", "error")
    INDEX_FIELD_NUMBER: _ClassVar[int]
    RESULT_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    index: int
    result: MissionResult
    error: _containers.RepeatedCompositeFieldContainer[FieldError]
    def __init__(self, index: _Optional[int] = ..., result: _Optional[_Union[MissionResult, _Mapping]] = ..., error: _Optional[_Iterable[_Union[FieldError, _Mapping]]] = ...) -> None: ...

class SweepEvent(_message.Message):
    __slots__ = ("progress", "item")
    PROGRESS_FIELD_NUMBER: _ClassVar[int]
    ITEM_FIELD_NUMBER: _ClassVar[int]
    progress: SweepProgress
    item: SweepItem
    def __init__(self, progress: _Optional[_Union[SweepProgress, _Mapping]] = ..., item: _Optional[_Union[SweepItem, _Mapping]] = ...) -> None: ...
