//! `Session`: one controller session with its step index tracked, stepped unary or over a gRPC stream.

use crate::types::{Reference, SessionConfig, SessionInfo, SessionKey, StepBounds, StepReply, StepRequest};
use crate::{Client, Result, StepStream};

/// One controller session on the server, with its key (id and secret) and the index of its
/// next step.
///
/// The key is the only way back to the session: keep [`Session::key`] (it serializes) to
/// [`Session::attach`] again after a restart.
///
/// `k` advances only when a step succeeds, so a failed step can simply be called again: the
/// same `k` is sent, and the server answers the reply it already computed if the first try
/// reached it (a retry never steps twice). After [`crate::Error::Conflict`] (someone else
/// stepped the session) [`Session::resync`] reads the server's index.
///
/// **Call [`Session::close`] when done.** Dropping a `Session` cannot delete it on the server
/// (`Drop` cannot await a network call): an abandoned session lives until the server's idle
/// timeout (10 minutes by default) evicts it, counting against its session limit meanwhile.
#[derive(Debug)]
pub struct Session {
    client: Client,
    key: SessionKey,
    next_k: u64,
    stream: Option<StepStream>,
}

impl Session {
    /// Creates a session on the server.
    pub async fn create(client: impl Into<Client>, config: &SessionConfig) -> Result<Self> {
        let client = client.into();
        let created = client.create_session(config).await?;
        Ok(Self { client, key: created.key, next_k: created.info.next_k, stream: None })
    }

    /// Takes over an existing session given its key (as [`Session::key`] gave it, say before
    /// a restart), at the server's next index. A wrong secret is
    /// [`crate::Error::PermissionDenied`].
    pub async fn attach(client: impl Into<Client>, key: SessionKey) -> Result<Self> {
        let client = client.into();
        let info = client.get_session(&key).await?;
        Ok(Self { client, key, next_k: info.next_k, stream: None })
    }

    /// The session id.
    pub fn id(&self) -> &str {
        self.key.id()
    }

    /// The session's key: its id and secret, everything needed to [`Session::attach`] again.
    pub fn key(&self) -> &SessionKey {
        &self.key
    }

    /// The index the next step will carry.
    pub fn next_k(&self) -> u64 {
        self.next_k
    }

    /// The client this session talks through.
    pub fn client(&self) -> &Client {
        &self.client
    }

    /// Whether steps go over a gRPC `StepStream`.
    pub fn is_streaming(&self) -> bool {
        self.stream.as_ref().is_some_and(StepStream::is_usable)
    }

    /// From now on, steps go over a gRPC `StepStream` (less overhead per step). Over REST,
    /// which has no stream, this does nothing and steps stay one request each. If the
    /// stream breaks, the step that saw it fails and later steps go unary again (call this
    /// once more to reopen).
    pub async fn open_stream(&mut self) -> Result<()> {
        if let Client::Grpc(c) = &self.client {
            if !self.is_streaming() {
                self.stream = Some(c.step_stream(&self.key).await?);
            }
        }
        Ok(())
    }

    /// Steps with the measured outputs (and, for the full-state estimator, the state),
    /// tracking the session's setpoint.
    pub async fn step(&mut self, outputs: [f64; 8], state: Option<[f64; 16]>) -> Result<StepReply> {
        self.send(self.request(outputs, state, None, None)).await
    }

    /// Steps tracking `reference` instead of the session's setpoint.
    pub async fn step_with(
        &mut self,
        outputs: [f64; 8],
        state: Option<[f64; 16]>,
        reference: Reference,
    ) -> Result<StepReply> {
        self.send(self.request(outputs, state, Some(reference), None)).await
    }

    /// Steps with `bounds` over this step's horizon in place of the session's, tracking
    /// `reference` (`None`: the session's setpoint).
    pub async fn step_with_bounds(
        &mut self,
        outputs: [f64; 8],
        state: Option<[f64; 16]>,
        reference: Option<Reference>,
        bounds: StepBounds,
    ) -> Result<StepReply> {
        self.send(self.request(outputs, state, reference, Some(bounds))).await
    }

    fn request(
        &self,
        outputs: [f64; 8],
        state: Option<[f64; 16]>,
        reference: Option<Reference>,
        bounds: Option<StepBounds>,
    ) -> StepRequest {
        StepRequest { session: self.key.clone(), k: self.next_k, outputs, state, reference, bounds }
    }

    async fn send(&mut self, request: StepRequest) -> Result<StepReply> {
        let reply = match &mut self.stream {
            Some(stream) if stream.is_usable() => {
                let r = stream.step(&request).await;
                if !stream.is_usable() {
                    self.stream = None;
                }
                r
            }
            _ => self.client.step(&request).await,
        }?;
        self.next_k = reply.k + 1;
        Ok(reply)
    }

    /// The server's description of the session.
    pub async fn info(&self) -> Result<SessionInfo> {
        self.client.get_session(&self.key).await
    }

    /// Reads the server's next index (after a [`crate::Error::Conflict`]).
    pub async fn resync(&mut self) -> Result<SessionInfo> {
        let info = self.info().await?;
        self.next_k = info.next_k;
        Ok(info)
    }

    /// Back to step 0: fresh estimator, hover as the previous input.
    pub async fn reset(&mut self) -> Result<SessionInfo> {
        let info = self.client.reset_session(&self.key).await?;
        self.next_k = info.next_k;
        Ok(info)
    }

    /// Closes the stream, if any, and deletes the session on the server.
    pub async fn close(mut self) -> Result<()> {
        if let Some(stream) = self.stream.take() {
            // The stream's end does not matter once the session is deleted.
            let _ = stream.close().await;
        }
        self.client.delete_session(&self.key).await
    }
}
