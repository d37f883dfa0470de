//! `Client`: either transport behind one type, for code (and the `Session` helper) that should not care which.

use serde_json::Value;

use crate::types::{
    Health, MissionResult, NewSession, SessionConfig, SessionInfo, SessionKey, StepReply, StepRequest, SweepProgress,
};
use crate::{GrpcClient, RestClient, Result};

/// A client over gRPC or REST; every method behaves the same on both. Cheap to clone.
#[derive(Clone, Debug)]
pub enum Client {
    /// Over gRPC.
    Grpc(GrpcClient),
    /// Over REST.
    Rest(RestClient),
}

impl From<GrpcClient> for Client {
    fn from(c: GrpcClient) -> Self {
        Self::Grpc(c)
    }
}

impl From<RestClient> for Client {
    fn from(c: RestClient) -> Self {
        Self::Rest(c)
    }
}

/// Calls the same method on whichever client this is.
macro_rules! either {
    ($self:ident . $method:ident ( $($arg:expr),* )) => {
        match $self {
            Client::Grpc(c) => c.$method($($arg),*).await,
            Client::Rest(c) => c.$method($($arg),*).await,
        }
    };
}

impl Client {
    /// `"grpc"` or `"rest"`, for messages.
    pub fn transport(&self) -> &'static str {
        match self {
            Self::Grpc(_) => "grpc",
            Self::Rest(_) => "rest",
        }
    }

    /// Creates a session and answers its key (see [`GrpcClient::create_session`]).
    pub async fn create_session(&self, config: &SessionConfig) -> Result<NewSession> {
        either!(self.create_session(config))
    }

    /// Describes one session.
    pub async fn get_session(&self, key: &SessionKey) -> Result<SessionInfo> {
        either!(self.get_session(key))
    }

    /// Every live session, ordered by id: an operator's call (see [`GrpcClient::list_sessions`]).
    pub async fn list_sessions(&self) -> Result<Vec<SessionInfo>> {
        either!(self.list_sessions())
    }

    /// Back to step 0.
    pub async fn reset_session(&self, key: &SessionKey) -> Result<SessionInfo> {
        either!(self.reset_session(key))
    }

    /// Deletes a session.
    pub async fn delete_session(&self, key: &SessionKey) -> Result<()> {
        either!(self.delete_session(key))
    }

    /// One controller step (unary on gRPC).
    pub async fn step(&self, request: &StepRequest) -> Result<StepReply> {
        either!(self.step(request))
    }

    /// Flies one mission (see [`GrpcClient::run_mission`]).
    pub async fn run_mission(&self, mission: &Value) -> Result<MissionResult> {
        either!(self.run_mission(mission))
    }

    /// Flies many missions (see [`GrpcClient::run_sweep`]).
    pub async fn run_sweep(
        &self,
        missions: &[Value],
        on_progress: impl FnMut(SweepProgress) + Send,
    ) -> Result<Vec<Result<MissionResult>>> {
        either!(self.run_sweep(missions, on_progress))
    }

    /// Whether the server is serving.
    pub async fn health(&self) -> Result<Health> {
        either!(self.health())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Session, StepStream};

    fn is_send<T: Send>(_: &T) {}

    /// Compiles only if the futures can be spawned on a multi-threaded runtime.
    #[allow(dead_code)]
    fn futures_are_send(c: &Client, s: &mut Session, stream: &mut StepStream, req: &StepRequest, v: &Value) {
        is_send(&c.create_session(&SessionConfig::default()));
        is_send(&c.step(req));
        is_send(&c.run_mission(v));
        is_send(&c.run_sweep(std::slice::from_ref(v), |_| {}));
        is_send(&c.health());
        is_send(&GrpcClient::connect("http://127.0.0.1:1"));
        is_send(&stream.step(req));
        is_send(&s.step([0.0; 8], None));
    }
}
