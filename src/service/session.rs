//! Controller sessions: create, step (exactly once per index), reset, delete, idle eviction, limits.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rand::RngCore;
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

use crate::model::{BoundValues, Channels, FieldPath, Input, Output, NU, NX, NY};
use crate::mpc::{Controller, DesignCache, Diagnostics, Measurement, ReferenceInput, Settings, Status};

use super::jobs::Activity;
use super::store::{ConfigRecord, Quarantined, StateRecord, Store, StoreError, StoreOptions};
use super::ServiceError;

/// How a session is configured at creation. Every field has a default: `Default` is the
/// paper's scenario with the project's tuned controller.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionConfig {
    /// Controller settings (validated when the session is created).
    pub settings: Settings,
    /// Setpoint tracked by steps that carry no reference. Default: the paper's (1, 2, 3).
    pub reference: Output,
    /// Time budget of one step's computation; over it the fallback input is applied with
    /// status `deadline`. Default: none.
    pub deadline: Option<Duration>,
}

impl Default for SessionConfig {
    fn default() -> Self {
        Self {
            settings: Settings::tuned(),
            reference: Output::from_column_slice(&[1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            deadline: None,
        }
    }
}

/// The reference a step may carry, as raw vectors (validated by the service).
#[derive(Debug, Clone, PartialEq)]
pub enum StepReference {
    /// One output vector (8 values) for the whole horizon.
    Setpoint(Vec<f64>),
    /// Output vectors (8 values each) for steps k+1, k+2, …
    Preview(Vec<Vec<f64>>),
}

/// One step request, as raw vectors: the service checks lengths and values.
#[derive(Debug, Clone, PartialEq)]
pub struct StepInput {
    /// Step index: 0 for the first step, then consecutive. Retrying any of the last
    /// [`REPLY_WINDOW`] indices returns that step's reply again.
    pub k: u64,
    /// Measured outputs `[x y z ψ θ φ α β]` (m, rad), 8 values.
    pub outputs: Vec<f64>,
    /// Measured full state (16 values, docs/model.md §1 order), optional.
    pub state: Option<Vec<f64>>,
    /// Reference for this step; the session's setpoint when absent.
    pub reference: Option<StepReference>,
    /// Bounds for this step's horizon, replacing the session's where given; absent: the
    /// session's bounds.
    pub bounds: Option<StepBounds>,
}

/// A step's bound override over its horizon ([`mpc::BoundsPreview`](crate::mpc::BoundsPreview)),
/// as raw lists that the service checks: each list by horizon step (outputs and states from
/// k+1, inputs from k), a shorter one holding its last entry, an empty one keeping the
/// session's bounds. Only bounds the session's controller has can be moved.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StepBounds {
    /// Output bounds from k+1.
    pub outputs: Vec<StepBoundValues>,
    /// State bounds from k+1.
    pub states: Vec<StepBoundValues>,
    /// Absolute input bounds from k.
    pub inputs: Vec<StepBoundValues>,
}

/// One horizon step's bounds: `lower` and `upper` hold one entry per channel (8 outputs, 16
/// states or 4 inputs), `None` keeping the session's bound; an empty list keeps every one.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StepBoundValues {
    /// Lower bounds.
    pub lower: Vec<Option<f64>>,
    /// Upper bounds.
    pub upper: Vec<Option<f64>>,
}

/// A step's bounds, checked for shape and range (the controller checks them against its own).
#[derive(Debug, Default)]
struct CheckedBounds {
    outputs: Vec<BoundValues<NY>>,
    states: Vec<BoundValues<NX>>,
    inputs: Vec<BoundValues<NU>>,
}

impl CheckedBounds {
    fn of(b: &StepBounds, max_rows: usize) -> Result<Self, ServiceError> {
        fn list<const N: usize>(
            rows: &[StepBoundValues],
            kind: &'static str,
            of: Channels,
            max_rows: usize,
        ) -> Result<Vec<BoundValues<N>>, ServiceError> {
            let field = FieldPath::new("bounds").key(kind);
            if rows.len() > max_rows {
                return Err(ServiceError::invalid(field, format!("at most {max_rows} horizon steps"), format!("{} steps", rows.len())));
            }
            let side = |v: &[Option<f64>], at: FieldPath| -> Result<[Option<f64>; N], ServiceError> {
                if v.is_empty() {
                    return Ok([None; N]);
                }
                if v.len() != N {
                    return Err(ServiceError::invalid(at, format!("{N} values (number or null), or none"), format!("{} values", v.len())));
                }
                if let Some(i) = v.iter().position(|x| x.is_some_and(|x| !in_range(x))) {
                    return Err(ServiceError::invalid(at.channel(of, i), IN_RANGE, v[i].unwrap_or(f64::NAN)));
                }
                Ok(std::array::from_fn(|i| v[i]))
            };
            rows.iter()
                .enumerate()
                .map(|(i, r)| {
                    let at = field.clone().index(i);
                    Ok(BoundValues { lower: side(&r.lower, at.clone().key("lower"))?, upper: side(&r.upper, at.key("upper"))? })
                })
                .collect()
        }
        Ok(Self {
            outputs: list(&b.outputs, "outputs", Channels::Outputs, max_rows)?,
            states: list(&b.states, "states", Channels::States, max_rows)?,
            inputs: list(&b.inputs, "inputs", Channels::Inputs, max_rows)?,
        })
    }

    fn preview(&self) -> crate::mpc::BoundsPreview<'_> {
        crate::mpc::BoundsPreview { outputs: &self.outputs, states: &self.states, inputs: &self.inputs }
    }
}

/// The answer to a step.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StepReply {
    /// The step index answered.
    pub k: u64,
    /// Absolute input `[u1 τψ τθ τφ]` (N, N·m).
    pub u: Input,
    /// Body-frame torques `[τp τq τr]` (N·m).
    pub body_torques: [f64; 3],
    /// Graded outcome.
    pub status: Status,
    /// Solver diagnostics (including d̂ and the solve time in µs).
    pub diagnostics: Diagnostics,
}

/// What a session looks like from outside.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionInfo {
    /// Session id (32 hex digits, 128 random bits; after `NAME.` with an instance name).
    pub id: String,
    /// The index the next step must carry.
    pub next_k: u64,
    /// Time since the last use.
    pub idle: Duration,
    /// Settings in force.
    pub settings: Settings,
    /// Default setpoint.
    pub reference: Output,
    /// Step time budget.
    pub deadline: Option<Duration>,
    /// Status of the last step, if any.
    pub last_status: Option<Status>,
}

/// Limits that protect the server from one client.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Most sessions alive at once. Default 10,000.
    pub max_sessions: usize,
    /// A session unused this long is evicted. Default 10 minutes.
    pub idle_ttl: Duration,
    /// Longest reference preview accepted in a step. Default 1,000.
    pub max_preview: usize,
    /// Largest controller design a session may ask for, in bytes
    /// ([`crate::mpc::Settings::design_bytes`]). Default 64 MiB: the default design is
    /// estimated at 0.2 MB, ny = 50 with nu = 3 at 0.6 MB; ny = nu = 200 at 140 MB (133 MB
    /// measured), and that takes over a second to build, for every distinct design and again
    /// at every restart.
    pub max_design_bytes: usize,
}

/// `bytes` in MiB, for messages.
pub(crate) fn mib(bytes: usize) -> f64 {
    bytes as f64 / f64::from(1 << 20)
}

/// Refuses `settings` whose design would take more than `limit` bytes, from the size estimate
/// ([`Settings::design_bytes`]), before anything is built. The error names the horizon that
/// makes it large (`controller.nu`, or `.ny`, under `at`) and the budget.
pub(crate) fn check_design(settings: &Settings, limit: usize, at: &FieldPath) -> Result<(), ServiceError> {
    let bytes = settings.design_bytes();
    if bytes <= limit {
        return Ok(());
    }
    let (field, value) = if settings.nu >= 10 { ("nu", settings.nu) } else { ("ny", settings.ny) };
    Err(ServiceError::invalid(
        FieldPath::new("controller").key(field).under(at),
        format!(
            "a design of at most {:.0} MiB (this server's limit); ny = {} with nu = {} needs about {:.0} MiB: lower ny \
             or nu",
            mib(limit),
            settings.ny,
            settings.nu,
            mib(bytes)
        ),
        value,
    ))
}

/// Default [`Limits::max_design_bytes`].
pub const DEFAULT_MAX_DESIGN_BYTES: usize = 64 << 20;

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_sessions: 10_000,
            idle_ttl: Duration::from_secs(600),
            max_preview: 1_000,
            max_design_bytes: DEFAULT_MAX_DESIGN_BYTES,
        }
    }
}

/// A source of monotonic time, so that eviction can be tested with a paused clock.
pub trait Clock: Send + Sync + 'static {
    /// Now.
    fn now(&self) -> Instant;
}

/// The wall clock.
#[derive(Debug, Clone, Copy, Default)]
pub struct SystemClock;

impl Clock for SystemClock {
    fn now(&self) -> Instant {
        Instant::now()
    }
}

/// How many of a session's last replies are kept for retries: a step whose index is one of the
/// last `REPLY_WINDOW` answered gets that step's reply again (exactly, also after a restart
/// of a durable server), so a client that pipelines up to this many steps ahead of their
/// replies can always resume after losing its connection or the server.
pub const REPLY_WINDOW: usize = 64;

impl Session {
    /// The state record of this session as it is now.
    fn record(&self) -> StateRecord {
        StateRecord { next_k: self.next_k, controller: self.controller.state() }
    }

    /// The kept reply of step `k`, if `k` is in the retry window.
    fn kept_reply(&self, k: u64) -> Option<&StepReply> {
        let back = self.next_k.checked_sub(k).filter(|&b| b >= 1)?;
        let back = usize::try_from(back).ok()?;
        self.replies.len().checked_sub(back).and_then(|i| self.replies.get(i))
    }
}

struct Session {
    /// SHA-256 of the session's secret: the secret itself is never kept.
    secret_digest: [u8; 32],
    config: SessionConfig,
    controller: Controller,
    next_k: u64,
    /// The replies of the last steps, oldest first: at most [`REPLY_WINDOW`], the newest is
    /// step `next_k - 1`.
    replies: VecDeque<StepReply>,
    last_used: Instant,
}

/// All sessions, behind a cheap-clone handle.
#[derive(Clone)]
pub struct Sessions {
    inner: Arc<Inner>,
}

struct Inner {
    // One map lock held only to find, insert or remove a session; each session has its own
    // lock so steps on different sessions run in parallel and never wait on each other.
    map: Mutex<HashMap<String, Arc<Mutex<Session>>>>,
    /// Sessions whose controller is being built: they count against the limit, so the limit
    /// is checked before the (slow) build, not after it. Raised only under the map lock.
    building: AtomicUsize,
    limits: Limits,
    clock: Box<dyn Clock>,
    /// Where sessions are kept across restarts; `None` keeps them in memory only.
    store: Option<Store>,
    /// The controller designs the sessions share: many sessions with one settings hold one
    /// copy of its matrices, and a new session on a live design is built in microseconds.
    designs: DesignCache,
    /// Put before every new session id (`name.`), empty without an instance name.
    id_prefix: String,
    /// When a step last ran (the sweeps give a core back while sessions step).
    activity: Arc<Activity>,
}

impl std::fmt::Debug for Sessions {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Sessions").field("limits", &self.inner.limits).field("count", &self.len()).finish()
    }
}

/// A place under the session limit, held while a session's controller is built.
struct Reserved<'a>(&'a AtomicUsize);

impl Drop for Reserved<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

/// A fresh unguessable id: 128 random bits from the thread-local CSPRNG, as 32 hex digits.
pub(crate) fn new_id() -> String {
    random_hex::<16>()
}

/// `N` random bytes from the thread-local CSPRNG, as 2N hex digits.
fn random_hex<const N: usize>() -> String {
    let mut bytes = [0u8; N];
    rand::rng().fill_bytes(&mut bytes);
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// SHA-256 of a session secret.
fn digest(secret: &str) -> [u8; 32] {
    Sha256::digest(secret.as_bytes()).into()
}

/// A session just created: its id, its secret (returned once, required by every later call on
/// the session) and its description.
#[derive(Debug, Clone, PartialEq)]
pub struct NewSession {
    /// Session id (32 hex digits; after `NAME.` with an instance name).
    pub id: String,
    /// Session secret: 256 random bits as 64 hex digits. The server keeps only its SHA-256,
    /// so it cannot be read back: a client that loses it loses the session.
    pub secret: String,
    /// The session as created.
    pub info: SessionInfo,
}

/// Largest magnitude accepted in a measured or reference vector (SI units: m, rad, m/s,
/// rad/s). Far beyond any flight (1000 km, 10⁶ rad), and far below where the controller's
/// quadratic forms overflow: the OpenAPI property test found a session with a reference near
/// 1e275 and outputs near 1e308 answering NaN inputs, labelled `optimal`.
pub const MAX_ABS_VALUE: f64 = 1e6;

/// Whether `x` is a number a measurement or reference may carry.
fn in_range(x: f64) -> bool {
    x.is_finite() && x.abs() <= MAX_ABS_VALUE
}

const IN_RANGE: &str = "a finite number with |value| <= 1e6";

/// `v` as a vector of `N`, each value in range. The field's path is built only for an error
/// (a step checks one vector per preview row; building each path was an allocation per row).
fn vector<const N: usize>(
    field: impl FnOnce() -> FieldPath,
    of: Channels,
    v: &[f64],
) -> Result<nalgebra::SVector<f64, N>, ServiceError> {
    if v.len() != N {
        return Err(ServiceError::invalid(field(), format!("{N} values"), format!("{} values", v.len())));
    }
    if let Some(i) = v.iter().position(|&x| !in_range(x)) {
        return Err(ServiceError::invalid(field().channel(of, i), IN_RANGE, v[i]));
    }
    Ok(nalgebra::SVector::<f64, N>::from_column_slice(v))
}

/// A step's reference, checked, before the session's setpoint is known.
enum CheckedReference {
    /// The session's own setpoint.
    Session,
    Setpoint(Output),
    Preview(Vec<Output>),
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // A panic while holding a session lock cannot leave it half-updated (a step mutates only
    // after validation), so a poisoned lock is still safe to use.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Sessions {
    /// When a step last ran on any of these sessions (what [`super::SweepJobs::yielding_to`]
    /// takes).
    pub fn activity(&self) -> Arc<Activity> {
        self.inner.activity.clone()
    }

    /// An empty store with these limits and the wall clock.
    pub fn new(limits: Limits) -> Self {
        Self::with_clock(limits, SystemClock)
    }

    /// An empty store with these limits and a clock of the caller's.
    pub fn with_clock(limits: Limits, clock: impl Clock) -> Self {
        Self::from_parts(limits, Box::new(clock), HashMap::new(), None, DesignCache::new())
    }

    fn from_parts(
        limits: Limits,
        clock: Box<dyn Clock>,
        sessions: HashMap<String, Arc<Mutex<Session>>>,
        store: Option<Store>,
        designs: DesignCache,
    ) -> Self {
        let inner = Inner {
            map: Mutex::new(sessions),
            building: AtomicUsize::new(0),
            limits,
            clock,
            store,
            designs,
            id_prefix: String::new(),
            activity: Arc::new(Activity::default()),
        };
        Self { inner: Arc::new(inner) }
    }

    /// Sessions kept durably in the redb file at `path` (created when missing), with the
    /// default [`StoreOptions`]: every session in it is restored, exactly as it was after its
    /// last acknowledged change, with its idle time starting now. From then on each create,
    /// step, reset and delete returns only once its change is recorded as the store's
    /// [`Durability`](super::Durability) promises; a store that cannot record a change refuses it with
    /// [`ServiceError::Unavailable`] and the session stays as it was.
    pub fn durable(limits: Limits, clock: impl Clock, path: &std::path::Path) -> Result<Self, StoreError> {
        Self::durable_with(limits, clock, path, StoreOptions::default()).map(|(sessions, _)| sessions)
    }

    /// [`durable`](Self::durable) with these options. With `options.recover`, a session that
    /// cannot be restored (its records fail their integrity check or cannot be decoded, or its
    /// controller cannot be rebuilt from them) does not stop the start: its records are moved,
    /// as they were, to the file's `quarantine` table, and it is returned with the reason. The
    /// others are restored.
    pub fn durable_with(
        limits: Limits,
        clock: impl Clock,
        path: &std::path::Path,
        options: StoreOptions,
    ) -> Result<(Self, Vec<Quarantined>), StoreError> {
        let (store, stored, mut set_aside) = Store::open_with(path, options)?;
        let now = clock.now();
        let mut map = HashMap::with_capacity(stored.len());
        let designs = DesignCache::new();
        for s in stored {
            let session = (|| -> Result<Session, String> {
                let mut controller = designs.controller(s.config.settings.clone()).map_err(|e| e.to_string())?;
                controller.set_state(&s.state.controller).map_err(|e| e.to_string())?;
                // The kept replies are the last steps', consecutive, ending just before next_k.
                let next_k = s.state.next_k;
                let n = s.replies.len() as u64;
                let consecutive =
                    s.replies.iter().enumerate().all(|(i, r)| Some(r.k) == (next_k + i as u64).checked_sub(n));
                if s.replies.len() > REPLY_WINDOW || !consecutive {
                    let ks: Vec<u64> = s.replies.iter().map(|r| r.k).collect();
                    return Err(format!(
                        "its kept replies are of steps {ks:?}, expected at most {REPLY_WINDOW} consecutive ones \
                         ending at step {}",
                        next_k as i128 - 1
                    ));
                }
                Ok(Session {
                    secret_digest: s.config.secret_digest,
                    config: s.config.config(),
                    controller,
                    next_k,
                    replies: s.replies.into(),
                    last_used: now,
                })
            })();
            match session {
                Ok(session) => {
                    map.insert(s.id, Arc::new(Mutex::new(session)));
                }
                Err(reason) if options.recover => set_aside.push(Quarantined { id: s.id, reason }),
                Err(reason) => {
                    return Err(StoreError {
                        path: path.display().to_string(),
                        reason: format!("session {}: {reason}; {}", s.id, super::store::RECOVERY_HINT),
                    });
                }
            }
        }
        for q in &set_aside {
            store.quarantine(&q.id, &q.reason).map_err(|e| StoreError {
                path: path.display().to_string(),
                reason: format!("setting session {} aside: {e}", q.id),
            })?;
        }
        Ok((Self::from_parts(limits, Box::new(clock), map, Some(store), designs), set_aside))
    }

    /// Whether changes wait for an fsync (hundreds of µs; a [`Durability::Power`](super::Durability)
    /// store): callers on an async runtime then run create, step, reset and delete on a
    /// blocking thread. In memory, and with the default `Durability::Process` store (a change
    /// costs one `write` to the page cache, microseconds), they run where they are called.
    pub fn changes_wait_for_fsync(&self) -> bool {
        self.inner.store.as_ref().is_some_and(|s| s.waits_for_fsync())
    }

    /// Whether changes can be recorded now: always in memory; with a store, whether its last
    /// commit (or its last probe after a failed one) succeeded ([`Store::is_writable`]).
    /// Readiness probes report this.
    pub fn can_record(&self) -> bool {
        self.inner.store.as_ref().is_none_or(Store::is_writable)
    }

    /// Makes the store's next `n` commits fail (tests of readiness without a full disk).
    #[cfg(test)]
    pub(crate) fn fail_next_commits(&self, n: usize) {
        if let Some(store) = &self.inner.store {
            store.fail_next_commits(n);
        }
    }

    /// The file sessions are kept in, when they are durable.
    pub fn store_path(&self) -> Option<&std::path::Path> {
        self.inner.store.as_ref().map(Store::path)
    }

    /// Commits what is queued to the store and closes it (a no-op in memory). Later changes
    /// are refused with [`ServiceError::Unavailable`]; for the end of a graceful shutdown.
    pub fn close_store(&self) {
        if let Some(s) = &self.inner.store {
            s.close();
        }
    }

    /// Starts every later session id with `prefix`; only before the handle is shared (see
    /// [`super::Service::with_instance`]).
    pub(crate) fn set_id_prefix(&mut self, prefix: &str) -> Result<(), ServiceError> {
        let inner = Arc::get_mut(&mut self.inner)
            .ok_or_else(|| ServiceError::Internal("the instance name is set before the sessions are shared".into()))?;
        inner.id_prefix = prefix.to_string();
        Ok(())
    }

    /// The limits in force.
    pub fn limits(&self) -> Limits {
        self.inner.limits
    }

    /// Number of live sessions.
    pub fn len(&self) -> usize {
        lock(&self.inner.map).len()
    }

    /// Whether there are no sessions.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Creates a session: validates the settings, reserves a place under the session limit,
    /// builds its controller, returns its id and secret. A full store refuses before anything
    /// is built.
    pub fn create(&self, config: SessionConfig) -> Result<NewSession, ServiceError> {
        if let Some(i) = config.reference.iter().position(|&x| !in_range(x)) {
            return Err(ServiceError::invalid(FieldPath::new("reference").channel(Channels::Outputs, i), IN_RANGE, config.reference[i]));
        }
        // Cheap (microseconds), so a bad request hears what is wrong even when the store is full.
        config.settings.validate().map_err(ServiceError::Controller)?;
        check_design(&config.settings, self.inner.limits.max_design_bytes, &FieldPath::root())?;
        let slot = self.reserve()?;
        // Build outside the map lock: a controller takes about a millisecond (a design at the
        // largest horizon, far longer).
        let controller = self.inner.designs.controller(config.settings.clone()).map_err(ServiceError::Controller)?;
        let now = self.inner.clock.now();
        let secret = random_hex::<32>();
        let session =
            Session { secret_digest: digest(&secret), config, controller, next_k: 0, replies: VecDeque::new(), last_used: now };
        let id = format!("{}{}", self.inner.id_prefix, new_id());
        if let Some(store) = &self.inner.store {
            let config = ConfigRecord::new(session.secret_digest, &session.config);
            store.create(&id, &config, &session.record()).map_err(ServiceError::Unavailable)?;
        }
        let mut map = lock(&self.inner.map);
        let info = self.info(&id, &session);
        map.insert(id.clone(), Arc::new(Mutex::new(session)));
        // Hand the reserved place over to the session while the map is still locked, so the
        // count never sees both.
        drop(slot);
        Ok(NewSession { id, secret, info })
    }

    /// Takes one of the places left under the session limit, counting the sessions being built;
    /// the place is given back when the returned guard drops.
    fn reserve(&self) -> Result<Reserved<'_>, ServiceError> {
        let map = lock(&self.inner.map);
        let building = self.inner.building.load(Ordering::SeqCst);
        if map.len() + building >= self.inner.limits.max_sessions {
            return Err(ServiceError::ResourceExhausted {
                what: "sessions".into(),
                limit: self.inner.limits.max_sessions as u64,
            });
        }
        // Taken under the map lock, so two creates cannot both take the last place.
        self.inner.building.fetch_add(1, Ordering::SeqCst);
        Ok(Reserved(&self.inner.building))
    }

    /// The session `id`, once `secret` is shown to be its secret (compared in constant time).
    fn get_session(&self, id: &str, secret: &str) -> Result<Arc<Mutex<Session>>, ServiceError> {
        let s = lock(&self.inner.map)
            .get(id)
            .cloned()
            .ok_or_else(|| ServiceError::NotFound { what: "session", id: id.to_string() })?;
        // The digest never changes after creation, so this short lock never waits on a step
        // for long; it is taken again by the caller.
        let matches: bool = lock(&s).secret_digest.ct_eq(&digest(secret)).into();
        if !matches {
            return Err(ServiceError::PermissionDenied { id: id.to_string() });
        }
        Ok(s)
    }

    fn info(&self, id: &str, s: &Session) -> SessionInfo {
        SessionInfo {
            id: id.to_string(),
            next_k: s.next_k,
            idle: self.inner.clock.now().saturating_duration_since(s.last_used),
            settings: s.config.settings.clone(),
            reference: s.config.reference,
            deadline: s.config.deadline,
            last_status: s.replies.back().map(|r| r.status),
        }
    }

    /// Describes one session.
    pub fn get(&self, id: &str, secret: &str) -> Result<SessionInfo, ServiceError> {
        let s = self.get_session(id, secret)?;
        let guard = lock(&s);
        Ok(self.info(id, &guard))
    }

    /// Describes every session, ordered by id. An operator's call: it shows ids (never
    /// secrets), so the transports offer it only to a caller holding the server's token.
    pub fn list(&self) -> Vec<SessionInfo> {
        let all: Vec<(String, Arc<Mutex<Session>>)> =
            lock(&self.inner.map).iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        let mut out: Vec<SessionInfo> = all.iter().map(|(id, s)| self.info(id, &lock(s))).collect();
        out.sort_by(|a, b| a.id.cmp(&b.id));
        out
    }

    /// Deletes a session.
    pub fn delete(&self, id: &str, secret: &str) -> Result<(), ServiceError> {
        let s = self.get_session(id, secret)?;
        // Held while the removal is committed, so no step lands on a session being deleted.
        let _guard = lock(&s);
        if let Some(store) = &self.inner.store {
            store.remove(id, true).map_err(ServiceError::Unavailable)?;
        }
        lock(&self.inner.map).remove(id).map(|_| ()).ok_or_else(|| ServiceError::NotFound { what: "session", id: id.to_string() })
    }

    /// Back to step 0 with a fresh estimator and hover as the previous input.
    pub fn reset(&self, id: &str, secret: &str) -> Result<SessionInfo, ServiceError> {
        let s = self.get_session(id, secret)?;
        let mut guard = lock(&s);
        let before = guard.controller.state();
        guard.controller.reset();
        if let Some(store) = &self.inner.store {
            let record = StateRecord { next_k: 0, controller: guard.controller.state() };
            if let Err(e) = store.put_state(id, &record) {
                guard.controller.set_state(&before).map_err(|e| ServiceError::Internal(e.to_string()))?;
                return Err(ServiceError::Unavailable(e));
            }
        }
        guard.next_k = 0;
        guard.replies.clear();
        guard.last_used = self.inner.clock.now();
        Ok(self.info(id, &guard))
    }

    /// One controller step. Index `k` must be the session's next index; retrying one of the
    /// last [`REPLY_WINDOW`] indices returns that step's reply again without advancing;
    /// anything else is refused with [`ServiceError::FailedPrecondition`]. The vectors are
    /// checked first, so a malformed request is refused even as a retry. A refused step
    /// changes nothing.
    pub fn step(&self, id: &str, secret: &str, input: &StepInput) -> Result<StepReply, ServiceError> {
        self.inner.activity.step();
        let s = self.get_session(id, secret)?;
        let outputs = vector::<NY>(|| "outputs".into(), Channels::Outputs, &input.outputs)?;
        let state = input.state.as_deref().map(|v| vector::<NX>(|| "state".into(), Channels::States, v)).transpose()?;
        let reference = match &input.reference {
            None => CheckedReference::Session,
            Some(StepReference::Setpoint(v)) => {
                CheckedReference::Setpoint(vector::<NY>(|| "reference.setpoint".into(), Channels::Outputs, v)?)
            }
            Some(StepReference::Preview(rows)) => {
                let max = self.inner.limits.max_preview;
                if rows.is_empty() || rows.len() > max {
                    return Err(ServiceError::invalid(
                        "reference.preview",
                        format!("1 ..= {max} output vectors"),
                        format!("{} vectors", rows.len()),
                    ));
                }
                let rows = rows
                    .iter()
                    .enumerate()
                    .map(|(i, r)| vector::<NY>(|| FieldPath::new("reference.preview").index(i), Channels::Outputs, r))
                    .collect::<Result<_, _>>()?;
                CheckedReference::Preview(rows)
            }
        };
        let bounds = input.bounds.as_ref().map(|b| CheckedBounds::of(b, self.inner.limits.max_preview)).transpose()?;
        let mut guard = lock(&s);
        let session = &mut *guard;
        if let Some(reply) = session.kept_reply(input.k) {
            let reply = reply.clone();
            session.last_used = self.inner.clock.now();
            return Ok(reply);
        }
        if input.k != session.next_k {
            let expected = match session.replies.front() {
                Some(oldest) => format!(
                    "the next step index {}, or {}..={} to retry an answered step",
                    session.next_k,
                    oldest.k,
                    session.next_k - 1
                ),
                None => format!("the next step index {}", session.next_k),
            };
            return Err(ServiceError::FailedPrecondition { field: "k".into(), expected, got: input.k.to_string() });
        }
        let reference = match &reference {
            CheckedReference::Session => ReferenceInput::Setpoint(session.config.reference),
            CheckedReference::Setpoint(r) => ReferenceInput::Setpoint(*r),
            CheckedReference::Preview(rows) => ReferenceInput::Preview(rows),
        };
        let m = Measurement { outputs, state, reference, bounds: bounds.as_ref().map(CheckedBounds::preview) };
        let before = self.inner.store.as_ref().map(|_| session.controller.state());
        let out = session.controller.step_with_deadline(&m, session.config.deadline).map_err(ServiceError::from_step)?;
        let reply = StepReply { k: input.k, u: out.u, body_torques: out.body_torques, status: out.status, diagnostics: out.diagnostics };
        // The reply that leaves the window as this one enters it.
        let forget = session.replies.front().filter(|_| session.replies.len() == REPLY_WINDOW).map(|r| r.k);
        if let (Some(store), Some(before)) = (&self.inner.store, before) {
            let record = StateRecord { next_k: input.k + 1, controller: session.controller.state() };
            if let Err(e) = store.put_step(id, &record, &reply, forget) {
                // Not recorded, so not applied: the session goes back to where it was.
                session.controller.set_state(&before).map_err(|e| ServiceError::Internal(e.to_string()))?;
                return Err(ServiceError::Unavailable(e));
            }
        }
        session.next_k += 1;
        if forget.is_some() {
            session.replies.pop_front();
        }
        session.replies.push_back(reply.clone());
        session.last_used = self.inner.clock.now();
        Ok(reply)
    }

    /// Removes every session idle for longer than the TTL; returns how many went.
    pub fn evict_idle(&self) -> usize {
        let now = self.inner.clock.now();
        let ttl = self.inner.limits.idle_ttl;
        let mut map = lock(&self.inner.map);
        let before = map.len();
        // A session being stepped right now holds its own lock; try_lock skips it, since a
        // session in use is not idle.
        let mut evicted = Vec::new();
        map.retain(|id, s| {
            let keep = match s.try_lock() {
                Ok(g) => now.saturating_duration_since(g.last_used) <= ttl,
                Err(_) => true,
            };
            if !keep {
                evicted.push(id.clone());
            }
            keep
        });
        let gone = before - map.len();
        drop(map);
        if let Some(store) = &self.inner.store {
            // Not waited for: an evicted session is gone from memory either way, and one whose
            // removal did not reach the file comes back at a restart with a fresh idle time.
            for id in &evicted {
                let _ = store.remove(id, false);
            }
        }
        gone
    }
}
