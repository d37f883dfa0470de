//! The bearer token both transports require: checked once at start, parsed and compared one way.
//!
//! REST reads it from the `Authorization` header and gRPC from the `authorization` metadata;
//! both hand the raw value to [`check`], so they accept exactly the same credentials: the scheme
//! `Bearer` in any case (RFC 9110 §11.1: auth schemes are case-insensitive), one or more spaces,
//! then the token, compared in constant time.

use subtle::ConstantTimeEq;

/// Why a configured token cannot be used, or `Ok` when it can.
///
/// A token must be non-empty and visible ASCII (`!` to `~`): an HTTP header or gRPC metadata
/// value cannot carry anything else, and an empty token would be one nobody can present — or, if
/// treated as "no token", an open server that believes it is guarded.
pub fn validate_token(token: &str) -> Result<(), String> {
    if token.is_empty() {
        return Err("is empty: give a token, or leave it unset to serve without authentication".into());
    }
    if let Some((i, c)) = token.char_indices().find(|(_, c)| !('!'..='~').contains(c)) {
        return Err(format!(
            "has {c:?} at byte {i}: a token must be visible ASCII (no spaces, control characters or \
             non-ASCII letters), since HTTP headers and gRPC metadata cannot carry anything else"
        ));
    }
    Ok(())
}

/// What a request's credential says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// The right bearer token.
    Granted,
    /// No `Authorization` value at all.
    Missing,
    /// A value that is not `Bearer <the token>`.
    Wrong,
}

/// Checks an `Authorization` value against the server's token. The comparison takes the same
/// time whatever prefix of a guess is right; an empty presented token is never accepted, so an
/// (invalid) empty server token refuses everything rather than letting everything in.
pub fn check(given: Option<&[u8]>, token: &str) -> Verdict {
    let Some(value) = given else { return Verdict::Missing };
    let split = value.iter().position(|&b| b == b' ').unwrap_or(value.len());
    let (scheme, rest) = value.split_at(split);
    let presented = rest.trim_ascii();
    let granted = scheme.eq_ignore_ascii_case(b"bearer")
        && !presented.is_empty()
        && bool::from(presented.ct_eq(token.as_bytes()));
    if granted {
        Verdict::Granted
    } else {
        Verdict::Wrong
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_must_be_visible_ascii_and_not_empty() {
        assert!(validate_token("s3cr3t-~!").is_ok());
        assert!(validate_token("").unwrap_err().contains("empty"));
        assert!(validate_token("tökén").unwrap_err().contains("byte 1"));
        assert!(validate_token("two words").unwrap_err().contains("visible ASCII"));
        assert!(validate_token("tab\there").is_err());
    }

    #[test]
    fn the_scheme_is_case_insensitive_and_the_token_exact() {
        assert_eq!(check(Some(b"Bearer abc"), "abc"), Verdict::Granted);
        assert_eq!(check(Some(b"bearer abc"), "abc"), Verdict::Granted);
        assert_eq!(check(Some(b"BEARER   abc  "), "abc"), Verdict::Granted);
        assert_eq!(check(Some(b"Bearer abd"), "abc"), Verdict::Wrong);
        assert_eq!(check(Some(b"Bearer ABC"), "abc"), Verdict::Wrong);
        assert_eq!(check(Some(b"Basic abc"), "abc"), Verdict::Wrong);
        assert_eq!(check(Some(b"abc"), "abc"), Verdict::Wrong);
        assert_eq!(check(Some(b"Bearer abcd"), "abc"), Verdict::Wrong);
        assert_eq!(check(None, "abc"), Verdict::Missing);
        // An empty server token lets nobody in.
        assert_eq!(check(Some(b"Bearer "), ""), Verdict::Wrong);
        assert_eq!(check(Some(b"Bearer"), ""), Verdict::Wrong);
    }
}
