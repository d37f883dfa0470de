//! Durable sessions: every session's record in an embedded redb file, recorded before a change is acknowledged.
//!
//! One writer thread owns the file. What "recorded" means is the store's [`Durability`]:
//!
//! - [`Durability::Process`] (the default): the thread making a change appends it to a journal
//!   beside the file (`<file>.log`) in one `write`, under one lock, and then acknowledges it.
//!   Once written, the change is the kernel's: it survives the server's own death (`kill -9`, a
//!   panic, the OOM killer) without an fsync. Every [`CHECKPOINT_INTERVAL`] (and at a clean
//!   stop) the writer thread sets the journal aside (`<file>.log.old`; new changes go to a fresh
//!   journal meanwhile), commits its changes to redb in one fsync'd transaction, and removes
//!   it; a start replays whatever the journals still hold first. A power cut or a kernel crash
//!   can lose the changes of the last interval.
//! - [`Durability::Power`]: the writer commits whatever has queued up in one fsync'd redb
//!   transaction (group commit) before acknowledging it, so a reply the client sees is on the
//!   disk, and many sessions stepping at once share one fsync instead of paying one each.
//!
//! Three tables: `config` and `state`, keyed by session id, and `replies`, keyed by (session id,
//! step index). `config` is written once, at creation: the secret's digest and the session's
//! configuration. `state` is rewritten by every step and reset: the step index and the
//! controller's memory. `replies` holds the replies of the session's last steps (the retry
//! window, [`super::REPLY_WINDOW`]): a step adds its reply and drops the one that left the
//! window, in the same transaction as its state, so each step writes one small reply instead of
//! the whole window. Records are postcard, which keeps every `f64` as its exact bytes, so a
//! restored session steps bit-identically, followed by an 8-byte tag (the first bytes of
//! SHA-256 over the table, the key and the record): a byte changed on disk, or a record moved
//! to another key, is refused at start, never restored as a wrong controller state or reply.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use redb::{Database, ReadableDatabase, ReadableTable, TableDefinition};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::model::Output;
use crate::mpc::{ControllerState, Settings};

use super::journal::{self, Journal};
use super::session::{SessionConfig, StepReply};

const CONFIG: TableDefinition<&str, &[u8]> = TableDefinition::new("config");
const STATE: TableDefinition<&str, &[u8]> = TableDefinition::new("state");
const META: TableDefinition<&str, u32> = TableDefinition::new("meta");
const REPLIES: TableDefinition<(&str, u64), &[u8]> = TableDefinition::new("replies");
/// Records set aside by a recovering start (`serve --store-recover`), as they were, keyed
/// `<id>/config`, `<id>/state`, `<id>/reply/<k>`, with `<id>/reason` saying why.
const QUARANTINE: TableDefinition<&str, &[u8]> = TableDefinition::new("quarantine");

/// Version of the record layout; a store written by another layout is refused at start.
/// 4: the last replies in their own table (a retry window), no longer one in the state record.
/// 5: the controller state keeps the active set its next QP solve starts from.
/// 6: the Kalman settings carry a bank of cable lengths (the state's estimator memory then
/// holds one prior per model and their scores).
/// 7: a step's diagnostics say which model's MPC design computed it and the bank's weights.
/// 8: the torque adaptation: its settings, its memory in the controller state, and the ratio
/// in a step's diagnostics.
/// 9: the Kalman settings carry the position noise at which each position force is learnt
/// more slowly (`noise_reference`).
/// 10: the Kalman settings say whether the position noise is learnt (`estimate_noise`); the
/// estimator memory then ends with the estimate's 9 values.
/// 11: a step reply's diagnostics carry the position noise learnt (`learnt_noise`).
/// 12: the Kalman settings carry how unsure the filter starts of each position force
/// (`initial_disturbance`); with start-up gains the estimator memory then ends with the count
/// of measurements taken.
const FORMAT: u32 = 12;

/// Most queued changes committed in one transaction.
const MAX_BATCH: usize = 4096;

/// Longest time a change of a [`Durability::Process`] store stays in the log only, before it is
/// committed to redb with an fsync: the most a power cut can lose.
pub const CHECKPOINT_INTERVAL: Duration = Duration::from_secs(1);

/// Most logged changes kept for the next checkpoint; more start one at once (this bounds the
/// memory the pending changes take, a few MB).
const MAX_PENDING: usize = 16_384;

/// What an acknowledged change survives: the promise a store keeps, chosen with
/// `serve --durability`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[non_exhaustive]
pub enum Durability {
    /// Every acknowledged change survives the server process's death (`kill -9`, a panic, the
    /// OOM killer): it is written to the store's log before the reply, and fsync'd within
    /// [`CHECKPOINT_INTERVAL`]. A power cut or a kernel crash can lose that last interval.
    #[default]
    Process,
    /// Every acknowledged change survives a power cut too: it is fsync'd before the reply
    /// (changes queued together share one fsync).
    Power,
}

crate::model::names!(Durability { Process => "process", Power => "power" });

/// How a store is opened.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StoreOptions {
    /// Set aside the sessions whose records cannot be restored instead of refusing the file
    /// (`serve --store-recover`).
    pub recover: bool,
    /// What an acknowledged change survives.
    pub durability: Durability,
}

/// What a session was created with: written once.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct ConfigRecord {
    pub secret_digest: [u8; 32],
    pub settings: Settings,
    pub reference: Output,
    pub deadline_ns: Option<u64>,
}

impl ConfigRecord {
    pub fn new(secret_digest: [u8; 32], config: &SessionConfig) -> Self {
        Self {
            secret_digest,
            settings: config.settings.clone(),
            reference: config.reference,
            deadline_ns: config.deadline.map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)),
        }
    }

    pub fn config(&self) -> SessionConfig {
        SessionConfig {
            settings: self.settings.clone(),
            reference: self.reference,
            deadline: self.deadline_ns.map(Duration::from_nanos),
        }
    }
}

/// Where a session is between two steps: rewritten by every step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct StateRecord {
    pub next_k: u64,
    pub controller: ControllerState,
}

/// A session read back from the store.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct StoredSession {
    pub id: String,
    pub config: ConfigRecord,
    pub state: StateRecord,
    /// Its kept replies, by ascending step index.
    pub replies: Vec<StepReply>,
}

/// What a change does to a session's kept replies.
#[derive(Serialize, Deserialize)]
enum Replies {
    /// Add the reply of step `k`, and drop the one of step `forget` (the one leaving the window).
    Add { k: u64, reply: Vec<u8>, forget: Option<u64> },
    /// Drop them all (a reset).
    Clear,
}

/// One change to the store (also the unit of the log, in postcard).
#[derive(Serialize, Deserialize)]
enum Change {
    /// Write the state record, the config record when given (a new session), and the replies.
    Put { id: String, config: Option<Vec<u8>>, state: Vec<u8>, replies: Replies },
    /// Forget a session.
    Remove { id: String },
    /// Move a session's records to the quarantine table, with why, and forget it.
    Quarantine { id: String, reason: String },
}

/// The key a reply record's tag is computed over: the session id and the step index.
fn reply_key(id: &str, k: u64) -> String {
    format!("{id}@{k}")
}

struct Job {
    change: Change,
    /// Told the outcome once the commit that holds the change returns.
    done: Option<mpsc::SyncSender<Result<(), String>>>,
}

/// The session store: a redb file, its journal (for [`Durability::Process`]) and its writer
/// thread. Dropping it commits what is queued and closes the file.
pub struct Store {
    path: PathBuf,
    /// The changes for the writer to commit ([`Durability::Power`]).
    jobs: Mutex<Option<mpsc::Sender<Job>>>,
    /// The journal changes are appended to ([`Durability::Process`]).
    log: Option<SharedLog>,
    writer: Mutex<Option<JoinHandle<()>>>,
    /// Whether the last commit (or, after a failure, the last probe) succeeded.
    health: Arc<Health>,
}

/// How the writer stands, shared with the store's handle.
#[derive(Debug)]
struct Health {
    writable: AtomicBool,
    /// Commits still to fail, for the tests of recovery (no filesystem to fill up there).
    #[cfg(test)]
    fail_next: std::sync::atomic::AtomicUsize,
    /// Stop the writer as `kill -9` would: no last checkpoint (tests only).
    #[cfg(test)]
    crash: AtomicBool,
}

impl Health {
    /// An injected failure, if one is due (tests only).
    fn injected(&self) -> Result<(), redb::Error> {
        #[cfg(test)]
        if self.fail_next.fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| n.checked_sub(1)).is_ok() {
            return Err(redb::Error::Io(std::io::Error::other("injected write failure")));
        }
        Ok(())
    }
}

/// How often a writer whose last commit failed tries the file again, with no change waiting.
const PROBE_INTERVAL: Duration = Duration::from_millis(500);

impl std::fmt::Debug for Store {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Store").field("path", &self.path).finish_non_exhaustive()
    }
}

/// Why the store could not be opened or read, with the path, for the operator.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("session store {path}: {reason}")]
pub struct StoreError {
    /// The file.
    pub path: String,
    /// What went wrong, and what to do about it where that is known.
    pub reason: String,
}

fn encode<T: Serialize>(v: &T) -> Result<Vec<u8>, String> {
    postcard::to_stdvec(v).map_err(|e| format!("cannot encode a record: {e}"))
}

/// Creates `path` (empty) with mode 0600 if it does not exist, or sets an existing file's mode
/// to 0600 (Unix; elsewhere the platform's defaults stand).
fn restrict_to_owner(path: &Path) -> std::io::Result<()> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
        match std::fs::OpenOptions::new().write(true).create_new(true).mode(0o600).open(path) {
            Ok(_) => Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                if std::fs::metadata(path)?.is_file() {
                    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600))?;
                }
                Ok(())
            }
            Err(e) => Err(e),
        }
    }
    #[cfg(not(unix))]
    {
        let _ = path;
        Ok(())
    }
}

/// Length of a record's integrity tag.
const TAG: usize = 8;

/// The tag of record `body` stored under `id` in `table`.
fn tag(table: &str, id: &str, body: &[u8]) -> [u8; TAG] {
    let mut h = Sha256::new();
    for part in [table.as_bytes(), &[0], id.as_bytes(), &[0], body] {
        h.update(part);
    }
    let full = h.finalize();
    let mut out = [0; TAG];
    out.copy_from_slice(&full[..TAG]);
    out
}

/// `body` followed by its tag.
fn sealed(table: &str, id: &str, mut body: Vec<u8>) -> Vec<u8> {
    let t = tag(table, id, &body);
    body.extend_from_slice(&t);
    body
}

/// The body of a sealed record, if its tag matches.
fn unsealed<'a>(table: &str, id: &str, record: &'a [u8]) -> Result<&'a [u8], String> {
    let split = record.len().checked_sub(TAG).ok_or("shorter than its integrity tag")?;
    let (body, t) = record.split_at(split);
    if bool::from(subtle::ConstantTimeEq::ct_eq(t, &tag(table, id, body)[..])) {
        Ok(body)
    } else {
        Err("fails its integrity check: the file was changed outside payload-mpc or the disk damaged it".into())
    }
}

/// What to do about a session whose records cannot be restored, said after the reason.
pub(crate) const RECOVERY_HINT: &str = "restore the file from a backup, start with --store-recover to set the \
     sessions that cannot be restored aside (in the file's `quarantine` table) and serve the rest, or start with \
     another --store path";

/// A session a recovering start set aside instead of restoring.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Quarantined {
    /// The session's id.
    pub id: String,
    /// Why it could not be restored.
    pub reason: String,
}

impl Store {
    /// Opens (or creates) the store at `path` and reads every session in it. A file another
    /// process holds open, a file that is not a store, or a record this build cannot read is
    /// an error naming the file: nothing is silently dropped.
    #[cfg(test)]
    pub(crate) fn open(path: &Path) -> Result<(Self, Vec<StoredSession>), StoreError> {
        Self::open_with(path, StoreOptions::default()).map(|(store, found, _)| (store, found))
    }

    /// [`open`](Self::open) with these options. First, whatever the journal still holds (a
    /// server that stopped without its last checkpoint) is committed to the file, so the
    /// sessions read are those of every acknowledged change. With `recover`, a session whose
    /// records fail their integrity check or cannot be decoded is not an error but is returned
    /// as [`Quarantined`], still in the file: [`quarantine`](Self::quarantine) sets it aside.
    pub(crate) fn open_with(
        path: &Path,
        options: StoreOptions,
    ) -> Result<(Self, Vec<StoredSession>, Vec<Quarantined>), StoreError> {
        let recover = options.recover;
        let err = |reason: String| StoreError { path: path.display().to_string(), reason };
        // redb would take an empty file for a new store, so every session would be gone with
        // no word said: a store that was written has a header, and an empty file is damage
        // (or someone else's file).
        if std::fs::metadata(path).is_ok_and(|m| m.is_file() && m.len() == 0) {
            return Err(err(
                "is an empty file, not a session store: if it is a store, it was truncated (restore it from a \
                 backup); otherwise remove it, or give another --store path"
                    .into(),
            ));
        }
        // The file holds controller state and the digests of session secrets: readable by its
        // owner only. A new file is created so (no moment with wider permissions), and an
        // older one is tightened.
        restrict_to_owner(path).map_err(|e| err(format!("cannot create it or restrict it to its owner (mode 0600): {e}")))?;
        // A truncated file trips assertions inside redb: catch that as a damaged store. (The
        // panic's own line still reaches stderr; swapping the process-wide panic hook here
        // would race with other threads.)
        let opened = std::panic::catch_unwind(|| Database::create(path));
        let opened = opened.map_err(|panic| {
            let what = panic
                .downcast_ref::<String>()
                .map(String::as_str)
                .or_else(|| panic.downcast_ref::<&str>().copied())
                .unwrap_or("an internal check failed");
            err(format!(
                "is damaged (truncated or overwritten?): the store library failed reading it ({what}); restore it \
                 from a backup, or start with another --store path"
            ))
        })?;
        let db = opened.map_err(|e| match e {
            redb::DatabaseError::DatabaseAlreadyOpen => err(
                "already open in another process (one server per store: give each its own --store path, \
                 or run with --ephemeral)"
                    .into(),
            ),
            other => err(other.to_string()),
        })?;
        let init = (|| -> Result<(), redb::Error> {
            let txn = db.begin_write()?;
            {
                let mut meta = txn.open_table(META)?;
                if meta.get("format")?.is_none() {
                    meta.insert("format", FORMAT)?;
                }
                txn.open_table(CONFIG)?;
                txn.open_table(STATE)?;
                txn.open_table(REPLIES)?;
            }
            txn.commit()?;
            Ok(())
        })();
        init.map_err(|e| err(e.to_string()))?;
        let log = journal::path_for(path);
        let replayed = Self::replay(&db, path).map_err(|e| err(format!("journal {}: {e}", log.display())))?;
        if replayed > 0 {
            tracing::info!(path = %log.display(), changes = replayed, "session store journal replayed");
        }
        let (sessions, bad) = Self::read_all(&db, recover).map_err(err)?;
        let shared = match options.durability {
            Durability::Process => {
                let journal = restrict_to_owner(&log)
                    .and_then(|()| Journal::open(&log))
                    .map_err(|e| err(format!("cannot open its journal {}: {e}", log.display())))?;
                let log = Log { journal, pending: Vec::new(), since: Instant::now(), closed: false, backlog: false };
                Some(Arc::new((Mutex::new(log), Condvar::new())))
            }
            Durability::Power => None,
        };
        let (tx, rx) = mpsc::channel::<Job>();
        let health = Arc::new(Health {
            writable: AtomicBool::new(true),
            #[cfg(test)]
            fail_next: std::sync::atomic::AtomicUsize::new(0),
            #[cfg(test)]
            crash: AtomicBool::new(false),
        });
        let writer = std::thread::Builder::new()
            .name("session-store".into())
            .spawn({
                let writer = Writer { db: Some(db), path: path.to_path_buf(), health: health.clone(), taken: Vec::new() };
                let shared = shared.clone();
                move || match shared {
                    Some(log) => checkpoint_loop(writer, log),
                    None => write_loop(writer, rx),
                }
            })
            .map_err(|e| err(format!("cannot start the writer thread: {e}")))?;
        let jobs = if shared.is_some() { None } else { Some(tx) };
        let store =
            Self { path: path.to_path_buf(), jobs: Mutex::new(jobs), log: shared, writer: Mutex::new(Some(writer)), health };
        Ok((store, sessions, bad))
    }

    /// Commits the changes of the store's journals (`<file>.log.old`, which a checkpoint was
    /// committing, then `<file>.log`) to the file, then removes the old one and empties the
    /// other; returns how many changes there were. A torn last batch (the server died while
    /// writing it) was never acknowledged and is left out, with a warning.
    fn replay(db: &Database, store: &Path) -> Result<usize, String> {
        let (old, log) = (journal::old_path_for(store), journal::path_for(store));
        let mut batches = Vec::new();
        for path in [&old, &log] {
            let contents = journal::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
            if contents.dropped > 0 {
                tracing::warn!(
                    path = %path.display(),
                    bytes = contents.dropped,
                    "session store journal ends in a torn or damaged batch; it was never acknowledged and is left out"
                );
            }
            batches.extend(contents.batches);
        }
        let mut changes = Vec::new();
        for body in &batches {
            let batch: Vec<Change> = postcard::take_from_bytes(body)
                .and_then(|(batch, rest)| if rest.is_empty() { Ok(batch) } else { Err(postcard::Error::DeserializeBadEncoding) })
                .map_err(|e| {
                    format!(
                        "a batch passes its integrity check but cannot be decoded ({e}): was it written by another \
                         version of payload-mpc? Start that version on the store once (it commits the journal), or \
                         remove the journal, losing its changes"
                    )
                })?;
            changes.extend(batch);
        }
        if !changes.is_empty() {
            commit(db, &changes).map_err(|e| format!("cannot commit its changes: {e}"))?;
        }
        if log.exists() {
            std::fs::OpenOptions::new().write(true).open(&log).and_then(|f| f.set_len(0)).map_err(|e| e.to_string())?;
        }
        journal::remove(&old).map_err(|e| format!("{}: {e}", old.display()))?;
        Ok(changes.len())
    }

    /// Every session in the file; with `recover`, the ones whose records cannot be restored
    /// apart (without, the first of them is the error).
    fn read_all(db: &Database, recover: bool) -> Result<(Vec<StoredSession>, Vec<Quarantined>), String> {
        let read = || -> Result<(Vec<StoredSession>, Vec<Quarantined>), redb::Error> {
            let txn = db.begin_read()?;
            let format = txn.open_table(META)?.get("format")?.map(|v| v.value());
            if format != Some(FORMAT) {
                return Err(redb::Error::Corrupted(format!(
                    "record format {format:?}, this build reads format {FORMAT}: start with another --store path \
                     or --ephemeral"
                )));
            }
            let configs = txn.open_table(CONFIG)?;
            let states = txn.open_table(STATE)?;
            let kept = txn.open_table(REPLIES)?;
            let (mut out, mut set_aside) = (Vec::new(), Vec::new());
            for row in configs.iter()? {
                let (id, config) = row?;
                let id = id.value().to_string();
                // The outer error is the file's (it stops the start); the inner one this
                // session's records'.
                let session = (|| -> Result<Result<StoredSession, String>, redb::Error> {
                    let bad = |what: &str, e: String| format!("{what} record: {e}");
                    let config = match unsealed("config", &id, config.value()) {
                        Ok(c) => c,
                        Err(e) => return Ok(Err(bad("config", e))),
                    };
                    let config: ConfigRecord = match postcard::from_bytes(config) {
                        Ok(c) => c,
                        Err(e) => return Ok(Err(bad("config", e.to_string()))),
                    };
                    let Some(state) = states.get(id.as_str())? else { return Ok(Err(bad("state", "missing".into()))) };
                    let state = match unsealed("state", &id, state.value()) {
                        Ok(s) => postcard::from_bytes::<StateRecord>(s).map_err(|e| bad("state", e.to_string())),
                        Err(e) => Err(bad("state", e)),
                    };
                    let state = match state {
                        Ok(s) => s,
                        Err(e) => return Ok(Err(e)),
                    };
                    let mut replies = Vec::new();
                    for row in kept.range((id.as_str(), 0)..=(id.as_str(), u64::MAX))? {
                        let (key, reply) = row?;
                        let k = key.value().1;
                        let what = format!("reply {k}");
                        let reply = unsealed("replies", &reply_key(&id, k), reply.value())
                            .and_then(|r| postcard::from_bytes::<StepReply>(r).map_err(|e| e.to_string()))
                            .and_then(|r| if r.k == k { Ok(r) } else { Err(format!("holds the reply of step {}", r.k)) });
                        match reply {
                            Ok(r) => replies.push(r),
                            Err(e) => return Ok(Err(bad(&what, e))),
                        }
                    }
                    Ok(Ok(StoredSession { id: id.clone(), config, state, replies }))
                })()?;
                match session {
                    Ok(s) => out.push(s),
                    Err(reason) if recover => set_aside.push(Quarantined { id, reason }),
                    Err(reason) => {
                        return Err(redb::Error::Corrupted(format!("session {id}: {reason}; {RECOVERY_HINT}")));
                    }
                }
            }
            Ok((out, set_aside))
        };
        read().map_err(|e| e.to_string())
    }

    /// Moves a session's records, as they are, to the file's quarantine table with `reason`,
    /// and forgets the session; returns once that is committed.
    pub(crate) fn quarantine(&self, id: &str, reason: &str) -> Result<(), String> {
        self.submit(Change::Quarantine { id: id.to_string(), reason: reason.to_string() }, true)
    }

    /// Whether a change waits for an fsync before it is acknowledged ([`Durability::Power`]).
    pub fn waits_for_fsync(&self) -> bool {
        self.log.is_none()
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether the store can record changes: its last commit succeeded, or, after a failed one,
    /// the writer has since reopened the file and committed a probe (it tries every
    /// [`PROBE_INTERVAL`] while no change is waiting). Readiness probes report this, so a
    /// balancer stops sending changes that would be refused, and sends them again once the
    /// disk has room.
    pub fn is_writable(&self) -> bool {
        self.health.writable.load(Ordering::SeqCst)
    }

    /// Makes the next `n` commits (probes included) fail as a full disk would.
    #[cfg(test)]
    pub(crate) fn fail_next_commits(&self, n: usize) {
        self.health.fail_next.store(n, Ordering::SeqCst);
    }

    fn submit(&self, change: Change, wait: bool) -> Result<(), String> {
        if let Some(log) = &self.log {
            return append(log, &self.health, change);
        }
        let (done, outcome) = if wait {
            let (tx, rx) = mpsc::sync_channel(1);
            (Some(tx), Some(rx))
        } else {
            (None, None)
        };
        {
            let jobs = self.jobs.lock().unwrap_or_else(|p| p.into_inner());
            let Some(jobs) = jobs.as_ref() else { return Err("the store is closed".into()) };
            jobs.send(Job { change, done }).map_err(|_| "the store's writer has stopped".to_string())?;
        }
        match outcome {
            Some(rx) => rx.recv().unwrap_or_else(|_| Err("the store's writer has stopped".into())),
            None => Ok(()),
        }
    }

    /// Records a new session; returns once it is committed.
    pub(crate) fn create(&self, id: &str, config: &ConfigRecord, state: &StateRecord) -> Result<(), String> {
        let change = Change::Put {
            id: id.to_string(),
            config: Some(sealed("config", id, encode(config)?)),
            state: sealed("state", id, encode(state)?),
            replies: Replies::Clear,
        };
        self.submit(change, true)
    }

    /// Records a step: the session's new state, its reply, and that the reply of step
    /// `forget` left the retry window. Returns once it is committed.
    pub(crate) fn put_step(&self, id: &str, state: &StateRecord, reply: &StepReply, forget: Option<u64>) -> Result<(), String> {
        let replies = Replies::Add { k: reply.k, reply: sealed("replies", &reply_key(id, reply.k), encode(reply)?), forget };
        let change = Change::Put { id: id.to_string(), config: None, state: sealed("state", id, encode(state)?), replies };
        self.submit(change, true)
    }

    /// Records a session's new state with no replies kept (a reset); returns once it is committed.
    pub(crate) fn put_state(&self, id: &str, state: &StateRecord) -> Result<(), String> {
        let change =
            Change::Put { id: id.to_string(), config: None, state: sealed("state", id, encode(state)?), replies: Replies::Clear };
        self.submit(change, true)
    }

    /// Forgets a session; with `wait`, returns once that is committed.
    pub(crate) fn remove(&self, id: &str, wait: bool) -> Result<(), String> {
        self.submit(Change::Remove { id: id.to_string() }, wait)
    }

    /// Stops the writer as `kill -9` would stop the server: what is queued is recorded, but
    /// nothing is checkpointed and the journal stays as it is.
    #[cfg(test)]
    pub(crate) fn crash(&self) {
        self.health.crash.store(true, Ordering::SeqCst);
        self.close();
    }

    /// Commits what is queued and stops the writer; later changes fail. Also done on drop.
    pub fn close(&self) {
        if let Some(log) = &self.log {
            log.0.lock().unwrap_or_else(|p| p.into_inner()).closed = true;
            log.1.notify_one();
        }
        drop(self.jobs.lock().unwrap_or_else(|p| p.into_inner()).take());
        if let Some(h) = self.writer.lock().unwrap_or_else(|p| p.into_inner()).take() {
            let _ = h.join();
        }
    }
}

impl Drop for Store {
    fn drop(&mut self) {
        self.close();
    }
}

/// The journal of a [`Durability::Process`] store and the changes in it that are not yet in
/// redb, shared by the threads that append to it and the writer's checkpoints (one lock, so a
/// checkpoint never empties the journal of a change it did not commit).
struct Log {
    journal: Journal,
    /// Changes in the journal and not yet in redb, in the order appended.
    pending: Vec<Change>,
    /// When the oldest pending change was appended.
    since: Instant,
    /// The store is closed: appends are refused, and the writer checkpoints and stops.
    closed: bool,
    /// Changes taken out for a checkpoint are not committed yet (their commit failed).
    backlog: bool,
}

/// A [`Log`] and the condition its writer waits on (a close, a full log, a failed append).
type SharedLog = Arc<(Mutex<Log>, Condvar)>;

/// The writer thread's side of the store: the file.
///
/// After a failed commit redb refuses every later transaction until the database is reopened
/// ("Previous I/O error occurred"), so one full disk would disable the store for the life of
/// the process: the writer drops the handle and reopens the file before its next commit, which
/// then succeeds once the cause is gone.
struct Writer {
    db: Option<Database>,
    path: PathBuf,
    health: Arc<Health>,
    /// Changes a checkpoint took out of the journal (now `<file>.log.old`), in order, until
    /// they are committed ([`Durability::Process`]).
    taken: Vec<Change>,
}

impl Writer {
    /// Commits `changes` to redb in one fsync'd transaction, reopening the file first if a
    /// failed commit closed it; a failure closes it again. `health` says how it went.
    fn commit(&mut self, changes: &[Change]) -> Result<(), String> {
        if self.db.is_none() {
            match Database::create(&self.path) {
                Ok(reopened) => {
                    tracing::info!(path = %self.path.display(), "session store reopened after a failed commit");
                    self.db = Some(reopened);
                }
                Err(e) => {
                    tracing::debug!(error = %e, "session store still cannot be reopened");
                    self.health.writable.store(false, Ordering::SeqCst);
                    return Err("the session store cannot be reopened after a failed write".into());
                }
            }
        }
        let open = self.db.as_ref().expect("opened above");
        let outcome = self.health.injected().and_then(|()| commit(open, changes)).map_err(|e| {
            tracing::error!(error = %e, changes = changes.len(), "session store commit failed; reopening it");
            e.to_string()
        });
        if outcome.is_err() {
            // Close it (drop) now; the next commit reopens it.
            self.db = None;
        }
        let was = self.health.writable.swap(outcome.is_ok(), Ordering::SeqCst);
        if outcome.is_ok() && !was {
            tracing::info!(path = %self.path.display(), "session store writable again");
        }
        outcome
    }

    /// Takes the pending changes out of `log` for a checkpoint: their journal becomes
    /// `<file>.log.old`, and the changes after them go to a fresh journal, so appends need not
    /// wait for the commit. Called with the log's lock held.
    fn take(&mut self, log: &mut Log) -> Result<(), String> {
        let (current, old) = (journal::path_for(&self.path), journal::old_path_for(&self.path));
        std::fs::rename(&current, &old).map_err(|e| format!("cannot set the journal aside for a checkpoint: {e}"))?;
        let fresh = restrict_to_owner(&current).and_then(|()| Journal::open(&current));
        match fresh {
            Ok(j) => log.journal = j,
            Err(e) => {
                let _ = std::fs::rename(&old, &current);
                return Err(format!("cannot start a new journal: {e}"));
            }
        }
        self.taken.append(&mut log.pending);
        log.backlog = true;
        Ok(())
    }

    /// Commits the changes taken out by [`take`](Self::take) and removes their journal; with
    /// none taken, a probe (an empty commit). Called without the log's lock.
    fn commit_taken(&mut self) -> Result<(), String> {
        let taken = std::mem::take(&mut self.taken);
        if let Err(e) = self.commit(&taken) {
            self.taken = taken;
            return Err(e);
        }
        // Were this to fail, the old journal would replay changes already committed at the next
        // start, which is harmless: every change sets or removes whole records.
        if let Err(e) = journal::remove(&journal::old_path_for(&self.path)) {
            tracing::warn!(error = %e, "session store's old journal cannot be removed; it is replayed at the next start");
        }
        Ok(())
    }
}

/// The writer thread of a [`Durability::Power`] store: takes the first queued change and
/// everything queued behind it (up to [`MAX_BATCH`]), commits them in one fsync'd transaction,
/// and tells each waiter. While its last commit has failed it does not wait for a change to find
/// out whether the disk is healthy again: every [`PROBE_INTERVAL`] without one it commits an
/// empty transaction, and `health` says writable once that succeeds.
fn write_loop(mut w: Writer, jobs: mpsc::Receiver<Job>) {
    loop {
        let first = if w.health.writable.load(Ordering::SeqCst) {
            match jobs.recv() {
                Ok(j) => j,
                Err(_) => break,
            }
        } else {
            match jobs.recv_timeout(PROBE_INTERVAL) {
                Ok(j) => j,
                Err(mpsc::RecvTimeoutError::Timeout) => {
                    let _ = w.commit(&[]);
                    continue;
                }
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            }
        };
        let mut batch = vec![first];
        while batch.len() < MAX_BATCH {
            match jobs.try_recv() {
                Ok(j) => batch.push(j),
                Err(_) => break,
            }
        }
        let (changes, waiters): (Vec<Change>, Vec<_>) = batch.into_iter().map(|j| (j.change, j.done)).unzip();
        let outcome = w.commit(&changes);
        for done in waiters.into_iter().flatten() {
            let _ = done.send(outcome.clone());
        }
    }
}

/// The writer thread of a [`Durability::Process`] store: checkpoints the log
/// [`CHECKPOINT_INTERVAL`] after its oldest pending change, or at once when [`MAX_PENDING`]
/// have piled up. After a failed checkpoint (or append) it tries again every
/// [`PROBE_INTERVAL`], an empty commit if nothing is pending, and `health` says writable once
/// that succeeds. When the store closes it checkpoints once more and removes the journal.
fn checkpoint_loop(mut w: Writer, log: SharedLog) {
    let (lock, woken) = &*log;
    let mut log = lock.lock().unwrap_or_else(|p| p.into_inner());
    let mut probe_due = false;
    while !log.closed {
        let writable = w.health.writable.load(Ordering::SeqCst);
        let due = writable
            && !log.pending.is_empty()
            && (log.since.elapsed() >= CHECKPOINT_INTERVAL || log.pending.len() >= MAX_PENDING);
        if due || probe_due {
            probe_due = false;
            // Take the changes under the lock; commit them (an fsync) without it, so steps
            // keep appending meanwhile. Changes still taken from a failed try go first.
            if w.taken.is_empty() && !log.pending.is_empty() {
                if let Err(e) = w.take(&mut log) {
                    tracing::error!(error = %e, "session store checkpoint failed");
                    w.health.writable.store(false, Ordering::SeqCst);
                    continue;
                }
            }
            drop(log);
            let committed = w.commit_taken().is_ok();
            log = lock.lock().unwrap_or_else(|p| p.into_inner());
            log.backlog = !committed;
            continue;
        }
        let wait = if !writable {
            PROBE_INTERVAL
        } else if log.pending.is_empty() {
            // Nothing to do until a change (or a close) wakes the writer.
            Duration::from_secs(3600)
        } else {
            CHECKPOINT_INTERVAL.saturating_sub(log.since.elapsed())
        };
        let (guard, waited) = woken.wait_timeout(log, wait).unwrap_or_else(|p| p.into_inner());
        log = guard;
        probe_due = !writable && waited.timed_out();
    }
    #[cfg(test)]
    if w.health.crash.load(Ordering::SeqCst) {
        return;
    }
    w.taken.append(&mut log.pending);
    if w.commit_taken().is_ok() {
        let _ = std::fs::remove_file(journal::path_for(&w.path));
    }
}

/// Appends `change` to a [`Durability::Process`] store's journal: once this returns `Ok`, the
/// change survives the process. Refused while the store is closed, and while a failed
/// checkpoint is still pending (the writer retries it).
fn append(log: &SharedLog, health: &Health, change: Change) -> Result<(), String> {
    // Framed before the lock is taken: under it, only the write.
    let body = postcard::to_stdvec(std::slice::from_ref(&change)).map_err(|e| format!("cannot encode a change: {e}"))?;
    let frame = journal::frame(&body)?;
    let (lock, woken) = &**log;
    let mut log = lock.lock().unwrap_or_else(|p| p.into_inner());
    if log.closed {
        return Err("the store is closed".into());
    }
    if !health.writable.load(Ordering::SeqCst) && (log.backlog || !log.pending.is_empty()) {
        return Err("the session store cannot commit its journal (the disk is full or failing?)".into());
    }
    let written = health.injected().map_err(|e| e.to_string()).and_then(|()| {
        log.journal.append(&frame).map_err(|e| format!("cannot write the session store's journal: {e}"))
    });
    if let Err(e) = written {
        tracing::error!(error = %e, "session store journal write failed");
        health.writable.store(false, Ordering::SeqCst);
        woken.notify_one();
        return Err(e);
    }
    health.writable.store(true, Ordering::SeqCst);
    if log.pending.is_empty() {
        log.since = Instant::now();
        woken.notify_one();
    }
    log.pending.push(change);
    if log.pending.len() >= MAX_PENDING {
        woken.notify_one();
    }
    Ok(())
}

/// What a run of changes does to one session's records, written once however many steps it
/// took: a checkpoint of a session stepped 1,000 times writes its last state and its last
/// replies, not 1,000 of each.
#[derive(Default)]
struct Net<'a> {
    /// The config to write (`Some(None)`: remove it).
    config: Option<Option<&'a [u8]>>,
    /// The state to write (`Some(None)`: remove it).
    state: Option<Option<&'a [u8]>>,
    /// Drop every reply in the file first (a reset or a removal came).
    clear: bool,
    /// Replies to write (`None`: remove it), by step.
    replies: BTreeMap<u64, Option<&'a [u8]>>,
}

/// The net effect of `batch` on each session, the same as applying its changes one by one
/// (each sets or removes whole records, and a later one wins); `None` if the batch holds a
/// quarantine, which moves what the file holds and so is applied in order.
fn net_effect(batch: &[Change]) -> Option<BTreeMap<&str, Net<'_>>> {
    let mut net: BTreeMap<&str, Net<'_>> = BTreeMap::new();
    for change in batch {
        match change {
            Change::Put { id, config, state, replies } => {
                let n = net.entry(id.as_str()).or_default();
                if let Some(c) = config {
                    n.config = Some(Some(c.as_slice()));
                }
                n.state = Some(Some(state.as_slice()));
                match replies {
                    Replies::Add { k, reply, forget } => {
                        n.replies.insert(*k, Some(reply.as_slice()));
                        if let Some(old) = forget {
                            n.replies.insert(*old, None);
                        }
                    }
                    Replies::Clear => {
                        n.clear = true;
                        n.replies.clear();
                    }
                }
            }
            Change::Remove { id } => {
                let n = net.entry(id.as_str()).or_default();
                (n.config, n.state, n.clear) = (Some(None), Some(None), true);
                n.replies.clear();
            }
            Change::Quarantine { .. } => return None,
        }
    }
    Some(net)
}

fn commit(db: &Database, batch: &[Change]) -> Result<(), redb::Error> {
    let txn = db.begin_write()?;
    if let Some(net) = net_effect(batch) {
        let mut configs = txn.open_table(CONFIG)?;
        let mut states = txn.open_table(STATE)?;
        let mut kept = txn.open_table(REPLIES)?;
        for (id, n) in net {
            if n.clear {
                kept.retain_in((id, 0)..=(id, u64::MAX), |_, _| false)?;
            }
            match n.config {
                Some(Some(c)) => drop(configs.insert(id, c)?),
                Some(None) => drop(configs.remove(id)?),
                None => {}
            }
            match n.state {
                Some(Some(s)) => drop(states.insert(id, s)?),
                Some(None) => drop(states.remove(id)?),
                None => {}
            }
            for (k, reply) in n.replies {
                match reply {
                    Some(r) => drop(kept.insert((id, k), r)?),
                    None => drop(kept.remove((id, k))?),
                }
            }
        }
        drop((configs, states, kept));
        txn.commit()?;
        return Ok(());
    }
    {
        let mut configs = txn.open_table(CONFIG)?;
        let mut states = txn.open_table(STATE)?;
        let mut kept = txn.open_table(REPLIES)?;
        let mut aside = if batch.iter().any(|c| matches!(c, Change::Quarantine { .. })) {
            Some(txn.open_table(QUARANTINE)?)
        } else {
            None
        };
        // Every reply of session `id`.
        let clear = |kept: &mut redb::Table<(&str, u64), &[u8]>, id: &str| -> Result<(), redb::Error> {
            kept.retain_in((id, 0)..=(id, u64::MAX), |_, _| false)?;
            Ok(())
        };
        for change in batch {
            match change {
                Change::Put { id, config, state, replies } => {
                    if let Some(c) = config {
                        configs.insert(id.as_str(), c.as_slice())?;
                    }
                    states.insert(id.as_str(), state.as_slice())?;
                    match replies {
                        Replies::Add { k, reply, forget } => {
                            kept.insert((id.as_str(), *k), reply.as_slice())?;
                            if let Some(old) = forget {
                                kept.remove((id.as_str(), *old))?;
                            }
                        }
                        Replies::Clear => clear(&mut kept, id)?,
                    }
                }
                Change::Remove { id } => {
                    configs.remove(id.as_str())?;
                    states.remove(id.as_str())?;
                    clear(&mut kept, id)?;
                }
                Change::Quarantine { id, reason } => {
                    let aside = aside.as_mut().expect("opened for a batch with a quarantine");
                    aside.insert(format!("{id}/reason").as_str(), reason.as_bytes())?;
                    if let Some(c) = configs.remove(id.as_str())? {
                        aside.insert(format!("{id}/config").as_str(), c.value())?;
                    }
                    if let Some(s) = states.remove(id.as_str())? {
                        aside.insert(format!("{id}/state").as_str(), s.value())?;
                    }
                    let mut replies = Vec::new();
                    for row in kept.range((id.as_str(), 0)..=(id.as_str(), u64::MAX))? {
                        let (key, value) = row?;
                        replies.push((key.value().1, value.value().to_vec()));
                    }
                    for (k, value) in replies {
                        aside.insert(format!("{id}/reply/{k}").as_str(), value.as_slice())?;
                    }
                    clear(&mut kept, id)?;
                }
            }
        }
    }
    // Immediate durability (the default) is an fsync: the commit survives kill -9 and power loss.
    txn.commit()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Input;

    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("payload-mpc-store-{}-{name}", std::process::id()));
        let _ = std::fs::remove_file(&dir);
        dir
    }

    fn state(next_k: u64) -> StateRecord {
        let controller = ControllerState {
            u_prev: Input::new(4.2, 0.1, -0.2, 1e-300),
            steps: next_k,
            estimator: Some(vec![0.1; 16]),
            actuator: Input::new(4.1, 0.05, -0.1, 2e-300),
            active: vec![3, 140],
            torque_adaptation: Some(vec![12.0, 1.25, 0.5, 2.0, -1e-3]),
        };
        StateRecord { next_k, controller }
    }

    /// A reply with literal values (every field set, so a layout change shows in its bytes).
    fn reply(k: u64) -> StepReply {
        use crate::mpc::{Diagnostics, SolvePath, Status};
        StepReply {
            k,
            u: Input::new(0.5, -0.25, 1.0 / 3.0, -0.0),
            body_torques: [0.125, f64::MIN_POSITIVE, -7.5],
            status: Status::Softened,
            diagnostics: Diagnostics {
                path: SolvePath::ActiveSet,
                iterations: 13,
                solve_time_us: 23.25,
                active: vec!["output.beta.upper@3".into()],
                slacks: vec![("beta".into(), 1e-3)],
                d_hat: Output::from_column_slice(&[0.5, 0.0, -0.5, 0.0, 0.0, 0.0, 1e-9, 0.0]),
                du: Input::new(0.01, 0.0, -0.02, 0.0),
                model_in_use: 2,
                model_weights: vec![0.125, 0.25, 0.625],
                torque_gain: [1.0, 1.5, 0.75],
                learnt_noise: [0.004, 0.0, 2.5e-3],
            },
        }
    }

    #[test]
    fn records_come_back_exactly_and_removed_ones_do_not() {
        let path = temp("roundtrip");
        let config = ConfigRecord::new([7; 32], &SessionConfig::default());
        {
            let (store, found) = Store::open(&path).unwrap();
            assert!(found.is_empty());
            store.create("a", &config, &state(0)).unwrap();
            store.create("b", &config, &state(0)).unwrap();
            store.create("c", &config, &state(0)).unwrap();
            store.put_state("a", &state(5)).unwrap();
            store.remove("b", true).unwrap();
            // c answers steps 0..4, each step dropping the reply two steps back.
            for k in 0..4 {
                store.put_step("c", &state(k + 1), &reply(k), k.checked_sub(2)).unwrap();
            }
        }
        let (_store, mut found) = Store::open(&path).unwrap();
        found.sort_by(|x, y| x.id.cmp(&y.id));
        let stored = |id: &str, next_k, replies| StoredSession { id: id.into(), config: config.clone(), state: state(next_k), replies };
        assert_eq!(found, vec![stored("a", 5, vec![]), stored("c", 4, vec![reply(2), reply(3)])]);
        assert_eq!(found[0].config.config(), SessionConfig::default());
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn a_reset_and_a_removal_drop_the_kept_replies() {
        let path = temp("replies");
        let config = ConfigRecord::new([7; 32], &SessionConfig::default());
        {
            let (store, _) = Store::open(&path).unwrap();
            for id in ["a", "b"] {
                store.create(id, &config, &state(0)).unwrap();
                store.put_step(id, &state(1), &reply(0), None).unwrap();
            }
            store.put_state("a", &state(0)).unwrap();
            store.remove("b", true).unwrap();
            // A new session under b's id starts with no replies of the old one.
            store.create("b", &config, &state(0)).unwrap();
        }
        let (_store, found) = Store::open(&path).unwrap();
        assert_eq!(found.iter().map(|s| (s.id.as_str(), s.replies.len())).collect::<Vec<_>>(), [("a", 0), ("b", 0)]);
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn a_reply_under_another_step_is_refused() {
        let path = temp("moved-reply");
        let config = ConfigRecord::new([7; 32], &SessionConfig::default());
        {
            let (store, _) = Store::open(&path).unwrap();
            store.create("a", &config, &state(0)).unwrap();
            store.put_step("a", &state(1), &reply(0), None).unwrap();
        }
        // Move the record of step 0 to step 1, tag and all.
        {
            let db = Database::create(&path).unwrap();
            let txn = db.begin_write().unwrap();
            {
                let mut t = txn.open_table(REPLIES).unwrap();
                let bytes = t.get(("a", 0)).unwrap().unwrap().value().to_vec();
                t.remove(("a", 0)).unwrap();
                t.insert(("a", 1), bytes.as_slice()).unwrap();
            }
            txn.commit().unwrap();
        }
        let e = Store::open(&path).map(|(_, found)| found.len()).unwrap_err();
        assert!(e.reason.contains("session a: reply 1"), "{e}");
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn a_store_held_by_another_handle_is_refused_with_its_path() {
        let path = temp("locked");
        let (_held, _) = Store::open(&path).unwrap();
        let e = Store::open(&path).unwrap_err();
        assert!(e.reason.contains("already open"), "{e}");
        assert!(e.to_string().contains(&path.display().to_string()), "{e}");
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn a_file_that_is_not_a_store_is_refused() {
        let path = temp("garbage");
        std::fs::write(&path, vec![0x5a; 8192]).unwrap();
        assert!(Store::open(&path).is_err());
        let _ = std::fs::remove_file(&path);
    }

    /// Rewrites a stored value behind the store's back, as a damaged disk (or an editor) would.
    fn tamper(path: &Path, table: TableDefinition<&str, &[u8]>, id: &str, f: impl FnOnce(&mut Vec<u8>)) {
        let db = Database::create(path).unwrap();
        let txn = db.begin_write().unwrap();
        {
            let mut t = txn.open_table(table).unwrap();
            let mut v = t.get(id).unwrap().unwrap().value().to_vec();
            f(&mut v);
            t.insert(id, v.as_slice()).unwrap();
        }
        txn.commit().unwrap();
    }

    #[test]
    fn a_changed_byte_or_a_record_under_another_id_is_refused_naming_the_session() {
        let path = temp("tampered");
        let config = ConfigRecord::new([7; 32], &SessionConfig::default());
        let fresh = || {
            let _ = std::fs::remove_file(&path);
            let (store, _) = Store::open(&path).unwrap();
            store.create("a", &config, &state(3)).unwrap();
            store.create("b", &config, &state(4)).unwrap();
        };
        // One flipped bit in the middle of the controller state (a value postcard still reads).
        fresh();
        tamper(&path, STATE, "a", |v| {
            let i = v.len() / 2;
            v[i] ^= 0x04;
        });
        let e = Store::open(&path).unwrap_err();
        assert!(e.reason.contains("session a: state record: fails its integrity check"), "{e}");
        // A whole valid record copied from another session.
        fresh();
        let db = Database::create(&path).unwrap();
        let b = db.begin_read().unwrap().open_table(STATE).unwrap().get("b").unwrap().unwrap().value().to_vec();
        drop(db);
        tamper(&path, STATE, "a", |v| *v = b);
        assert!(Store::open(&path).unwrap_err().reason.contains("session a: state record: fails"));
        // The config record too.
        fresh();
        tamper(&path, CONFIG, "b", |v| v[0] ^= 1);
        assert!(Store::open(&path).unwrap_err().reason.contains("session b: config record: fails"));
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn a_recovering_start_sets_the_damaged_sessions_aside_and_serves_the_rest() {
        use crate::service::{Sessions, SessionConfig as Config, StepInput};
        let path = temp("recover");
        let _ = std::fs::remove_file(&path);
        let ids = {
            let sessions = Sessions::durable(Default::default(), crate::service::SystemClock, &path).unwrap();
            let ids: Vec<_> = (0..3).map(|_| sessions.create(Config::default()).unwrap()).collect();
            for c in &ids {
                let input = StepInput { k: 0, outputs: vec![0.0; 8], state: None, reference: None, bounds: None };
                sessions.step(&c.id, &c.secret, &input).unwrap();
            }
            ids
        };
        // One flipped bit in the second session's state, one in the third's kept reply.
        tamper(&path, STATE, &ids[1].id, |v| {
            let i = v.len() / 2;
            v[i] ^= 0x10;
        });
        {
            let db = Database::create(&path).unwrap();
            let txn = db.begin_write().unwrap();
            {
                let mut t = txn.open_table(REPLIES).unwrap();
                let mut v = t.get((ids[2].id.as_str(), 0)).unwrap().unwrap().value().to_vec();
                v[3] ^= 1;
                t.insert((ids[2].id.as_str(), 0), v.as_slice()).unwrap();
            }
            txn.commit().unwrap();
        }
        // Without recovery the start stops, naming a session and saying how to go on.
        let e = Sessions::durable(Default::default(), crate::service::SystemClock, &path).unwrap_err();
        assert!(e.reason.contains("--store-recover") && e.reason.contains("fails its integrity check"), "{e}");
        // With it, the two damaged sessions are set aside with why, and the sound one served.
        let (sessions, aside) =
            Sessions::durable_with(Default::default(), crate::service::SystemClock, &path, StoreOptions { recover: true, ..StoreOptions::default() }).unwrap();
        let mut named: Vec<_> = aside.iter().map(|q| q.id.clone()).collect();
        named.sort();
        let mut expected = vec![ids[1].id.clone(), ids[2].id.clone()];
        expected.sort();
        assert_eq!(named, expected);
        assert!(aside.iter().any(|q| q.reason.starts_with("state record: fails")), "{aside:?}");
        assert!(aside.iter().any(|q| q.reason.starts_with("reply 0 record: fails")), "{aside:?}");
        assert_eq!(sessions.len(), 1);
        let input = StepInput { k: 1, outputs: vec![0.0; 8], state: None, reference: None, bounds: None };
        sessions.step(&ids[0].id, &ids[0].secret, &input).unwrap();
        drop(sessions);
        // The next plain start is clean; the records are kept, as they were, in the quarantine.
        let sessions = Sessions::durable(Default::default(), crate::service::SystemClock, &path).unwrap();
        assert_eq!(sessions.len(), 1);
        drop(sessions);
        let db = Database::create(&path).unwrap();
        let txn = db.begin_read().unwrap();
        let aside = txn.open_table(QUARANTINE).unwrap();
        let b = &ids[1].id;
        let reason = aside.get(format!("{b}/reason").as_str()).unwrap().unwrap();
        assert!(std::str::from_utf8(reason.value()).unwrap().starts_with("state record"));
        assert!(aside.get(format!("{b}/config").as_str()).unwrap().is_some());
        assert!(aside.get(format!("{b}/state").as_str()).unwrap().is_some());
        assert!(aside.get(format!("{}/reply/0", ids[2].id).as_str()).unwrap().is_some());
        drop(txn);
        drop(db);
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn a_byte_flipped_anywhere_in_the_file_is_refused_at_start_or_harmless_never_silently_wrong() {
        use crate::service::{Sessions, SessionConfig as Config, StepInput, SystemClock};
        let original = temp("flips");
        let _ = std::fs::remove_file(&original);
        let input = |k: u64| StepInput {
            k,
            outputs: vec![0.02 * k as f64, -0.01, 0.03, 0.0, 0.0, 0.0, 0.001, -0.002],
            state: None,
            reference: None,
            bounds: None,
        };
        let ids = {
            let sessions = Sessions::durable(Default::default(), SystemClock, &original).unwrap();
            let ids: Vec<_> = (0..2).map(|_| sessions.create(Config::default()).unwrap()).collect();
            for c in &ids {
                for k in 0..5 {
                    sessions.step(&c.id, &c.secret, &input(k)).unwrap();
                }
            }
            ids
        };
        let bytes = std::fs::read(&original).unwrap();
        // What a sound file answers: the retry of step 4 (a kept reply) and the new step 5.
        let answers = |path: &Path| -> Result<Vec<(Input, Input)>, String> {
            let sessions = Sessions::durable(Default::default(), SystemClock, path).map_err(|e| e.to_string())?;
            let mut out = Vec::new();
            for c in &ids {
                let retried = sessions.step(&c.id, &c.secret, &input(4)).map_err(|e| format!("{}: {e}", c.id))?;
                let next = sessions.step(&c.id, &c.secret, &input(5)).map_err(|e| format!("{}: {e}", c.id))?;
                out.push((retried.u, next.u));
            }
            if sessions.len() != ids.len() {
                return Err(format!("{} sessions restored of {}", sessions.len(), ids.len()));
            }
            Ok(out)
        };
        let copy = temp("flips-copy");
        std::fs::write(&copy, &bytes).unwrap();
        let expected = answers(&copy).unwrap();
        // Every byte of every record, and a spread over the rest of the file.
        let mut offsets: Vec<usize> = (0..bytes.len()).step_by((bytes.len() / 150).max(1)).collect();
        {
            let db = Database::create(&original).unwrap();
            let txn = db.begin_read().unwrap();
            let mut records: Vec<Vec<u8>> = Vec::new();
            for table in [CONFIG, STATE] {
                for row in txn.open_table(table).unwrap().iter().unwrap() {
                    records.push(row.unwrap().1.value().to_vec());
                }
            }
            for row in txn.open_table(REPLIES).unwrap().iter().unwrap().take(2) {
                records.push(row.unwrap().1.value().to_vec());
            }
            for r in &records {
                let at = bytes.windows(r.len()).position(|w| w == r.as_slice()).expect("a record is stored whole");
                offsets.extend((at..at + r.len()).step_by((r.len() / 24).max(1)));
            }
        }
        let (mut refused, mut harmless) = (0, 0);
        for &at in &offsets {
            let mut flipped = bytes.clone();
            flipped[at] ^= 0x5a;
            std::fs::write(&copy, &flipped).unwrap();
            let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| answers(&copy)));
            match outcome {
                Err(_) => panic!("a flip at byte {at} of {} panicked", bytes.len()),
                Ok(Err(_)) => refused += 1,
                Ok(Ok(got)) => {
                    assert_eq!(got, expected, "a flip at byte {at} restored silently wrong sessions");
                    harmless += 1;
                }
            }
        }
        assert!(refused > offsets.len() / 4, "{refused} refused, {harmless} harmless of {} flips", offsets.len());
        println!("{} flips: {refused} refused at start, {harmless} harmless", offsets.len());
        let _ = std::fs::remove_file(&copy);
        let _ = std::fs::remove_file(&original);
    }

    #[test]
    fn an_empty_or_truncated_file_is_refused_not_taken_for_a_new_store() {
        let path = temp("truncated");
        std::fs::write(&path, b"").unwrap();
        assert!(Store::open(&path).unwrap_err().reason.contains("empty file"));
        let config = ConfigRecord::new([7; 32], &SessionConfig::default());
        for keep in [0.5, 0.9] {
            let _ = std::fs::remove_file(&path);
            {
                let (store, _) = Store::open(&path).unwrap();
                for i in 0..20 {
                    store.create(&format!("s{i}"), &config, &state(i)).unwrap();
                }
            }
            let len = std::fs::metadata(&path).unwrap().len();
            let f = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
            f.set_len((len as f64 * keep) as u64).unwrap();
            drop(f);
            // An error naming the file, never a panic and never an empty store.
            let e = Store::open(&path).map(|(_, found)| found.len());
            assert!(e.is_err(), "a store cut to {keep} of its length opened with {e:?} sessions");
        }
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn a_failed_commit_makes_the_store_unwritable_until_a_probe_succeeds() {
        for durability in [Durability::Process, Durability::Power] {
            a_failed_commit_makes_the_store_unwritable(durability);
        }
    }

    fn a_failed_commit_makes_the_store_unwritable(durability: Durability) {
        let path = temp(&format!("health-{}", durability.name()));
        let config = ConfigRecord::new([7; 32], &SessionConfig::default());
        let (store, _) = open_as(&path, durability);
        store.create("a", &config, &state(0)).unwrap();
        assert!(store.is_writable());
        // The change fails, and so do the next two probes (the disk is still full).
        store.fail_next_commits(3);
        assert!(store.put_state("a", &state(1)).is_err());
        assert!(!store.is_writable(), "a store whose last commit failed says so");
        let start = std::time::Instant::now();
        while !store.is_writable() {
            assert!(start.elapsed() < Duration::from_secs(20), "the store never became writable again");
            std::thread::sleep(Duration::from_millis(20));
        }
        // Not before the two failing probes: at least two probe intervals went by.
        assert!(start.elapsed() >= PROBE_INTERVAL, "writable after {:?}", start.elapsed());
        store.put_state("a", &state(2)).unwrap();
        drop(store);
        let (_store, found) = Store::open(&path).unwrap();
        assert_eq!(found[0].state, state(2));
        let _ = std::fs::remove_file(&path);
    }

    /// Every row of the three session tables, as bytes.
    fn rows(db: &Database) -> Vec<(String, Vec<u8>)> {
        let txn = db.begin_read().unwrap();
        let mut out = Vec::new();
        for (name, t) in [("config", CONFIG), ("state", STATE)] {
            for row in txn.open_table(t).unwrap().iter().unwrap() {
                let (k, v) = row.unwrap();
                out.push((format!("{name}/{}", k.value()), v.value().to_vec()));
            }
        }
        for row in txn.open_table(REPLIES).unwrap().iter().unwrap() {
            let (k, v) = row.unwrap();
            let (id, step) = k.value();
            out.push((format!("reply/{id}/{step}"), v.value().to_vec()));
        }
        out
    }

    #[test]
    fn a_batch_committed_at_once_leaves_what_its_changes_one_by_one_leave() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let ids = ["a", "b", "c"];
        for round in 0..20 {
            let (at_once, one_by_one) = (temp(&format!("net-{round}-a")), temp(&format!("net-{round}-b")));
            let (a, b) = (Database::create(&at_once).unwrap(), Database::create(&one_by_one).unwrap());
            let mut batch = Vec::new();
            for i in 0..200u64 {
                let id = ids[rng.random_range(0..ids.len())].to_string();
                let bytes = |what: &str| format!("{what} {i}").into_bytes();
                batch.push(match rng.random_range(0..10) {
                    0 => Change::Remove { id },
                    1 => Change::Put { id, config: Some(bytes("config")), state: bytes("state"), replies: Replies::Clear },
                    2 => Change::Put { id, config: None, state: bytes("state"), replies: Replies::Clear },
                    _ => {
                        let k = rng.random_range(0..12);
                        let forget = rng.random_bool(0.7).then(|| rng.random_range(0..12));
                        Change::Put { id, config: None, state: bytes("state"), replies: Replies::Add { k, reply: bytes("reply"), forget } }
                    }
                });
            }
            // Both files start from the same records, some of which the batch clears or keeps.
            let (start, rest) = batch.split_at(20);
            for db in [&a, &b] {
                commit(db, start).unwrap();
            }
            commit(&a, rest).unwrap();
            for change in rest {
                commit(&b, std::slice::from_ref(change)).unwrap();
            }
            let (got, want) = (rows(&a), rows(&b));
            assert!(!want.is_empty(), "round {round}: nothing left to compare");
            assert_eq!(got, want, "round {round}");
            drop((a, b));
            let _ = (std::fs::remove_file(&at_once), std::fs::remove_file(&one_by_one));
        }
    }

    fn open_as(path: &Path, durability: Durability) -> (Store, Vec<StoredSession>) {
        let (store, found, _) = Store::open_with(path, StoreOptions { durability, ..StoreOptions::default() }).unwrap();
        (store, found)
    }

    /// Two sessions, one stepped five times (a retry window of 2 kept), one reset; what the
    /// store must give back after them.
    fn some_changes(store: &Store) -> Vec<StoredSession> {
        let config = ConfigRecord::new([7; 32], &SessionConfig::default());
        store.create("a", &config, &state(0)).unwrap();
        store.create("b", &config, &state(0)).unwrap();
        for k in 0..5 {
            store.put_step("a", &state(k + 1), &reply(k), k.checked_sub(2)).unwrap();
        }
        store.put_state("b", &state(9)).unwrap();
        let stored = |id: &str, next_k, replies| StoredSession { id: id.into(), config: config.clone(), state: state(next_k), replies };
        vec![stored("a", 5, vec![reply(3), reply(4)]), stored("b", 9, vec![])]
    }

    fn sorted(mut found: Vec<StoredSession>) -> Vec<StoredSession> {
        found.sort_by(|x, y| x.id.cmp(&y.id));
        found
    }

    #[test]
    fn a_killed_process_store_loses_no_acknowledged_change() {
        let path = temp("crash");
        let log = journal::path_for(&path);
        let opened = Instant::now();
        let (store, _) = open_as(&path, Durability::Process);
        let want = some_changes(&store);
        store.crash();
        let quick = opened.elapsed() < CHECKPOINT_INTERVAL / 2;
        assert!(std::fs::metadata(&log).unwrap().len() > 0, "the changes are in the journal");
        let saved = std::fs::read(&log).unwrap();
        std::fs::remove_file(&log).unwrap();
        if quick {
            // The file alone does not have them: no checkpoint was due yet.
            assert_eq!(Store::open(&path).unwrap().1, vec![], "no checkpoint ran, yet the file has sessions");
        }
        // With the journal, every acknowledged change is back, whichever durability the
        // restart asks for; the replay empties the journal.
        std::fs::write(&log, &saved).unwrap();
        let (again, found) = open_as(&path, Durability::Power);
        assert_eq!(sorted(found), want);
        assert_eq!(std::fs::metadata(&log).unwrap().len(), 0, "the replay empties the journal");
        drop(again);
        // Replaying the same journal a second time (a crash between a checkpoint and emptying
        // the journal) changes nothing: every change sets or removes whole records.
        std::fs::write(&log, &saved).unwrap();
        assert_eq!(sorted(Store::open(&path).unwrap().1), want);
        let _ = std::fs::remove_file(&path);
        let _ = std::fs::remove_file(&log);
    }

    #[test]
    fn a_journal_set_aside_by_a_checkpoint_is_replayed_before_the_new_one() {
        let path = temp("set-aside");
        let (log, old) = (journal::path_for(&path), journal::old_path_for(&path));
        let (store, _) = open_as(&path, Durability::Process);
        let mut want = some_changes(&store);
        store.crash();
        // Killed during a checkpoint: its changes' journal set aside, one more step in the new one.
        std::fs::rename(&log, &old).unwrap();
        let later = Change::Put {
            id: "a".into(),
            config: None,
            state: sealed("state", "a", encode(&state(6)).unwrap()),
            replies: Replies::Add { k: 5, reply: sealed("replies", &reply_key("a", 5), encode(&reply(5)).unwrap()), forget: Some(3) },
        };
        let body = postcard::to_stdvec(&vec![later]).unwrap();
        Journal::open(&log).unwrap().append(&journal::frame(&body).unwrap()).unwrap();
        want[0].state = state(6);
        want[0].replies = vec![reply(4), reply(5)];
        assert_eq!(sorted(Store::open(&path).unwrap().1), want, "the old journal first, then the new one");
        assert!(!old.exists() && !log.exists(), "both journals are gone after a replay and a clean stop");
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn a_batch_that_passes_its_tag_but_does_not_decode_whole_is_refused_naming_the_journal() {
        let path = temp("undecodable");
        let log = journal::path_for(&path);
        drop(Store::open(&path).unwrap());
        // One change and a byte after it: a batch written by another layout, not a torn one.
        let change = Change::Remove { id: "a".into() };
        let mut body = postcard::to_stdvec(&vec![change]).unwrap();
        body.push(0);
        Journal::open(&log).unwrap().append(&journal::frame(&body).unwrap()).unwrap();
        let e = Store::open(&path).unwrap_err();
        assert!(e.reason.contains("cannot be decoded") && e.reason.contains(&log.display().to_string()), "{e}");
        assert!(std::fs::metadata(&log).unwrap().len() > 0, "a refused journal is left as it was");
        let _ = std::fs::remove_file(&path);
        let _ = std::fs::remove_file(&log);
    }

    #[test]
    fn a_torn_last_batch_is_left_out_and_the_rest_replayed() {
        let path = temp("torn");
        let log = journal::path_for(&path);
        let (store, _) = open_as(&path, Durability::Process);
        let want = some_changes(&store);
        store.crash();
        // A server killed halfway through writing one more batch.
        let mut bytes = std::fs::read(&log).unwrap();
        bytes.extend_from_slice(&[200, 1, 0, 0, 1, 2, 3]);
        std::fs::write(&log, &bytes).unwrap();
        assert_eq!(sorted(Store::open(&path).unwrap().1), want);
        let _ = std::fs::remove_file(&path);
        let _ = std::fs::remove_file(&log);
    }

    #[test]
    fn a_checkpoint_commits_the_journal_within_its_interval_and_a_clean_stop_removes_it() {
        let path = temp("checkpoint");
        let log = journal::path_for(&path);
        let (store, _) = open_as(&path, Durability::Process);
        let want = some_changes(&store);
        let start = Instant::now();
        let old = journal::old_path_for(&path);
        // Done: the changes' journal was set aside, committed and removed; a fresh one is empty.
        while std::fs::metadata(&log).map_or(true, |m| m.len() > 0) || old.exists() {
            assert!(start.elapsed() < CHECKPOINT_INTERVAL * 10, "no checkpoint after {:?}", start.elapsed());
            std::thread::sleep(Duration::from_millis(20));
        }
        store.crash();
        std::fs::remove_file(&log).unwrap();
        assert_eq!(sorted(Store::open(&path).unwrap().1), want, "the checkpoint put every change in the file");
        assert!(!log.exists(), "a clean stop leaves no journal");
        // A power store acknowledges only what is committed, and keeps no journal.
        let (store, _) = open_as(&path, Durability::Power);
        store.put_state("b", &state(11)).unwrap();
        assert!(!log.exists(), "a power store writes no journal");
        store.crash();
        let found = sorted(Store::open(&path).unwrap().1);
        assert_eq!(found[1].state, state(11));
        let _ = std::fs::remove_file(&path);
    }

    #[cfg(unix)]
    #[test]
    fn the_file_is_readable_by_its_owner_only() {
        use std::os::unix::fs::PermissionsExt;
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        // A new store is created 0600.
        let path = temp("mode-new");
        drop(Store::open(&path).unwrap());
        assert_eq!(mode(&path), 0o600);
        // A store left 0644 (by an older build, or a copy) is tightened when opened.
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        let (_store, found) = Store::open(&path).unwrap();
        assert!(found.is_empty());
        assert_eq!(mode(&path), 0o600);
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn a_store_that_cannot_be_created_is_refused_naming_the_path() {
        let path = temp("no-such-dir").join("sessions.redb");
        let e = Store::open(&path).map(|(_, found)| found.len()).unwrap_err();
        assert_eq!(e.path, path.display().to_string());
        assert!(e.reason.contains("cannot create it"), "{e}");
    }

    #[test]
    fn a_closed_store_refuses_changes() {
        let path = temp("closed");
        let (store, _) = Store::open(&path).unwrap();
        store.close();
        assert!(store.put_state("a", &state(1)).is_err());
        let _ = std::fs::remove_file(&path);
    }

    /// The exact bytes of one config, one state and one reply record (each sealed under its
    /// table and key): their length and SHA-256. Every value is a literal or pinned here (the
    /// config is the default one with the values its defaults had when this digest was taken, so
    /// that a change of default values does not read as a change of layout), so the bytes depend only on the
    /// record layout (postcard, the field order and types of the records, `Settings`,
    /// `ControllerState` and `StepReply`) and on the tag scheme.
    ///
    /// If this fails, the on-disk layout changed: a store written before would no longer read
    /// back. Bump `FORMAT` (old stores are then refused with a clear message), then put the new
    /// length and digest here.
    #[test]
    fn the_record_layout_is_format_12() {
        let mut pinned = SessionConfig::default();
        pinned.settings.actuator_lag = [0.0; crate::model::NU];
        pinned.settings.kalman.measurement = 1e-5;
        pinned.settings.kalman.disturbance = 1e-2;
        pinned.settings.kalman.cable_bank = crate::mpc::CableBank::new(&[0.6, 1.5]).unwrap();
        pinned.settings.torque_adaptation = Some(crate::mpc::TorqueAdaptation { prior: 0.03, forgetting: 0.99 });
        pinned.settings.kalman.noise_reference = [0.0, 0.0, 1.6e-4];
        pinned.settings.kalman.estimate_noise = true;
        pinned.settings.kalman.initial_disturbance = [3.0, 3.0, 0.0];
        let config = ConfigRecord::new([7; 32], &pinned);
        let mut bytes = sealed("config", "golden", encode(&config).unwrap());
        bytes.extend(sealed("state", "golden", encode(&state(42)).unwrap()));
        bytes.extend(sealed("replies", &reply_key("golden", 41), encode(&reply(41)).unwrap()));
        let digest: String = Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(FORMAT, 12, "FORMAT changed: update this test's name, length and digest with it");
        assert_eq!(
            (bytes.len(), digest.as_str()),
            (1799, "16b257326262317bacea899fd742ef16f2a43f2c59c02156daed92c94ea86de6"),
            "the store's record layout changed (see this test's comment): bump FORMAT"
        );
    }
}
