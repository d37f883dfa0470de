//! How both transports run service work: here or on the blocking pool, a panic caught either way.
//!
//! REST and gRPC used to carry their own copies of these helpers, and only REST caught panics.
//! Each transport now wraps these in one line that maps [`Panicked`] to its own error (a
//! problem+json 500, a gRPC `INTERNAL`), so a change to how calls run lands once.

use std::any::Any;
use std::panic::{catch_unwind, AssertUnwindSafe};

use crate::service::Service;

/// Work that did not return: it panicked (the message is kept for the log and the error
/// detail), or its task was lost.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Panicked(pub String);

impl std::fmt::Display for Panicked {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "panic in a service call: {}", self.0)
    }
}

impl Panicked {
    /// The panic a `catch_unwind` (or tower-http's `CatchPanicLayer`) caught, logged.
    pub fn caught(panic: &(dyn Any + Send)) -> Self {
        let m = message(panic);
        tracing::error!(panic = %m, "a call panicked");
        Self(m)
    }
}

fn message(panic: &(dyn Any + Send)) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| (*s).to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".into())
}

/// Runs `f` here; a panic becomes [`Panicked`] instead of a dropped connection. The service's
/// locks tolerate poisoning, so the sessions stay usable after one.
pub fn guarded<T>(f: impl FnOnce() -> T) -> Result<T, Panicked> {
    catch_unwind(AssertUnwindSafe(f)).map_err(|p| Panicked::caught(p.as_ref()))
}

/// Runs `f` on the blocking pool (CPU-bound work, or work that waits for the store's fsync),
/// so the runtime's threads keep serving steps.
pub async fn blocking<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> Result<T, Panicked> {
    match tokio::task::spawn_blocking(move || guarded(f)).await {
        Ok(r) => r,
        Err(e) => Err(Panicked(format!("the blocking task was lost: {e}"))),
    }
}

/// Runs a call that changes a session: here when it takes microseconds (sessions in memory, or
/// a store that journals each change with one `write`), less than a hop to the blocking pool;
/// on the blocking pool when the store fsyncs each change (`--durability power`), a wait that
/// must not hold a runtime thread.
pub async fn changing<T: Send + 'static>(
    service: &Service,
    f: impl FnOnce(&Service) -> T + Send + 'static,
) -> Result<T, Panicked> {
    if service.sessions.changes_wait_for_fsync() {
        let service = service.clone();
        blocking(move || f(&service)).await
    } else {
        guarded(|| f(service))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panic_is_an_error_with_its_message() {
        assert_eq!(guarded(|| 7), Ok(7));
        assert_eq!(guarded(|| -> u8 { panic!("boom {}", 1) }), Err(Panicked("boom 1".into())));
        let e = guarded(|| -> u8 { std::panic::panic_any(3u8) }).unwrap_err();
        assert_eq!(e.to_string(), "panic in a service call: a panic without a message");
    }

    #[tokio::test]
    async fn blocking_and_changing_catch_panics_too() {
        assert_eq!(blocking(|| 1).await, Ok(1));
        assert_eq!(blocking(|| -> u8 { panic!("in the pool") }).await, Err(Panicked("in the pool".into())));
        let service = Service::default();
        assert_eq!(changing(&service, |s| s.sessions.len()).await, Ok(0));
        assert_eq!(changing(&service, |_| -> u8 { panic!("inline") }).await, Err(Panicked("inline".into())));
    }
}
