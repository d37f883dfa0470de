//! Session credentials from call metadata: the session's secret (`x-session-secret`) and the routing id (`x-session-id`).

use tonic::metadata::MetadataMap;

use super::status::Fault;

/// Metadata key of the session secret every call on a session carries.
pub const SECRET_METADATA: &str = "x-session-secret";

/// Metadata key of the session id, sent so that a proxy can route by session without
/// decoding the body; when present it must name the request's session.
pub const SESSION_ID_METADATA: &str = "x-session-id";

/// What a session call's metadata says about its session.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct SessionMetadata {
    /// The secret given, empty when none was: the service refuses both the same way.
    pub secret: String,
    /// The session id of `x-session-id`, when given.
    pub session_id: Option<String>,
}

impl SessionMetadata {
    /// Reads both keys. A secret that is not visible ASCII cannot be one the server handed out
    /// (they are hex), so it reads as a wrong secret; an `x-session-id` that is not visible
    /// ASCII is refused, naming it.
    pub fn read(metadata: &MetadataMap) -> Result<Self, Fault> {
        let secret = metadata.get(SECRET_METADATA).map(|v| v.to_str().unwrap_or("\u{0}").to_string()).unwrap_or_default();
        let session_id = match metadata.get(SESSION_ID_METADATA) {
            None => None,
            Some(v) => Some(
                v.to_str()
                    .map_err(|_| {
                        Fault::invalid(SESSION_ID_METADATA, "expected a session id in visible ASCII, got other bytes")
                    })?
                    .to_string(),
            ),
        };
        Ok(Self { secret, session_id })
    }

    /// Whether a secret was given at all (for the message of a refusal).
    pub fn has_secret(&self) -> bool {
        !self.secret.is_empty()
    }

    /// Refuses a request whose `session_id` is not the one `x-session-id` names (a proxy routed
    /// the call by the metadata, so the two must agree).
    pub fn check(&self, session_id: &str) -> Result<(), Fault> {
        match &self.session_id {
            Some(routed) if routed != session_id => Err(Fault::invalid(
                "session_id",
                format!(
                    "expected the session the `{SESSION_ID_METADATA}` metadata names, `{routed}`, got `{session_id}`"
                ),
            )),
            _ => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tonic::metadata::MetadataValue;

    fn metadata(pairs: &[(&'static str, &str)]) -> MetadataMap {
        let mut m = MetadataMap::new();
        for (k, v) in pairs {
            m.insert(*k, MetadataValue::try_from(*v).unwrap());
        }
        m
    }

    #[test]
    fn absent_keys_are_an_empty_secret_and_no_routing_id() {
        let meta = SessionMetadata::read(&MetadataMap::new()).unwrap();
        assert_eq!(meta, SessionMetadata { secret: String::new(), session_id: None });
        assert!(!meta.has_secret());
        assert!(meta.check("anything").is_ok());
    }

    #[test]
    fn a_routing_id_must_match_the_request() {
        let meta = SessionMetadata::read(&metadata(&[(SECRET_METADATA, "ab"), (SESSION_ID_METADATA, "s1")])).unwrap();
        assert_eq!(meta.secret, "ab");
        assert!(meta.check("s1").is_ok());
        let fault = meta.check("s2").unwrap_err();
        assert_eq!(fault.code, tonic::Code::InvalidArgument);
        assert_eq!(fault.field, "session_id");
        assert!(fault.description.contains("s1") && fault.description.contains("s2"), "{}", fault.description);
    }
}
