//! TLS for both servers: a PEM certificate chain and key checked once, then served by rustls (ring) on gRPC and HTTP.

use std::path::Path;
use std::sync::Arc;

use tokio_rustls::rustls::pki_types::pem::PemObject;
use tokio_rustls::rustls::pki_types::{CertificateDer, PrivateKeyDer};
use tokio_rustls::rustls::{self, ServerConfig};
use tokio_rustls::TlsAcceptor;

/// Why a certificate or key was refused, naming the flag's file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{what}: {reason}")]
pub struct TlsError {
    /// The file or part at fault (`certificate /path`, `key /path`).
    pub what: String,
    /// What is wrong with it.
    pub reason: String,
}

/// A server identity: a certificate chain (leaf first) and its private key, both PEM, already
/// checked to form a usable rustls configuration.
#[derive(Clone)]
pub struct TlsIdentity {
    cert_pem: Vec<u8>,
    key_pem: Vec<u8>,
    config: Arc<ServerConfig>,
}

impl std::fmt::Debug for TlsIdentity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never print the key.
        f.debug_struct("TlsIdentity").field("cert_pem_bytes", &self.cert_pem.len()).finish_non_exhaustive()
    }
}

impl TlsIdentity {
    /// Reads the certificate chain and key files (PEM: `CERTIFICATE` blocks; a PKCS#8, PKCS#1
    /// or SEC1 private key).
    pub fn from_files(cert: &Path, key: &Path) -> Result<Self, TlsError> {
        let read = |what: &str, p: &Path| {
            std::fs::read(p).map_err(|e| TlsError { what: format!("{what} {}", p.display()), reason: e.to_string() })
        };
        let (cert_pem, key_pem) = (read("certificate", cert)?, read("key", key)?);
        Self::from_pem(cert_pem, key_pem).map_err(|e| {
            let file = if e.what == "certificate" { cert } else { key };
            TlsError { what: format!("{} {}", e.what, file.display()), ..e }
        })
    }

    /// The identity from PEM text in memory.
    pub fn from_pem(cert_pem: Vec<u8>, key_pem: Vec<u8>) -> Result<Self, TlsError> {
        let bad = |what: &str, reason: String| TlsError { what: what.into(), reason };
        let certs = CertificateDer::pem_slice_iter(&cert_pem)
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| bad("certificate", format!("not PEM certificates: {e}")))?;
        if certs.is_empty() {
            return Err(bad("certificate", "no `BEGIN CERTIFICATE` block".into()));
        }
        let key = PrivateKeyDer::from_pem_slice(&key_pem)
            .map_err(|e| bad("key", format!("no PEM private key (PKCS#8, PKCS#1 or SEC1): {e}")))?;
        // ring, as tonic's `tls-ring` uses: it builds with a C compiler alone (aws-lc-rs, the
        // provider with post-quantum key exchange that rustls now nudges towards with this
        // deprecation, needs cmake). Classic ECDHE key exchange is what clients negotiate.
        #[allow(deprecated)]
        let provider = Arc::new(rustls::crypto::ring::default_provider());
        let mut config = ServerConfig::builder_with_provider(provider)
            .with_safe_default_protocol_versions()
            .map_err(|e| bad("certificate", e.to_string()))?
            .with_no_client_auth()
            .with_single_cert(certs, key)
            .map_err(|e| bad("key", format!("does not fit the certificate: {e}")))?;
        config.alpn_protocols = vec![b"h2".to_vec(), b"http/1.1".to_vec()];
        Ok(Self { cert_pem, key_pem, config: Arc::new(config) })
    }

    /// The same identity for tonic's server; a handshake must finish within `handshake` (the
    /// preface timeout of [`crate::api::conn`]).
    pub(crate) fn tonic(&self, handshake: std::time::Duration) -> tonic::transport::ServerTlsConfig {
        tonic::transport::ServerTlsConfig::new()
            .identity(tonic::transport::Identity::from_pem(&self.cert_pem, &self.key_pem))
            .timeout(handshake)
    }

    /// The same identity for the REST server's connections.
    pub(crate) fn acceptor(&self) -> TlsAcceptor {
        TlsAcceptor::from(self.config.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pair() -> (Vec<u8>, Vec<u8>) {
        let c = rcgen::generate_simple_self_signed(vec!["localhost".to_string()]).unwrap();
        (c.cert.pem().into_bytes(), c.signing_key.serialize_pem().into_bytes())
    }

    #[test]
    fn a_matching_certificate_and_key_are_accepted() {
        let (cert, key) = pair();
        TlsIdentity::from_pem(cert, key).unwrap();
    }

    #[test]
    fn bad_material_is_refused_naming_the_part() {
        let (cert, key) = pair();
        let (_, other_key) = pair();
        let e = TlsIdentity::from_pem(b"hello".to_vec(), key.clone()).unwrap_err();
        assert_eq!(e.what, "certificate", "{e}");
        let e = TlsIdentity::from_pem(cert.clone(), b"-----BEGIN NOTHING-----".to_vec()).unwrap_err();
        assert_eq!(e.what, "key", "{e}");
        let e = TlsIdentity::from_pem(cert, other_key).unwrap_err();
        assert_eq!(e.what, "key", "{e}");
        assert!(e.reason.contains("does not fit"), "{e}");
    }

    #[test]
    fn missing_files_are_named() {
        let e = TlsIdentity::from_files(Path::new("/nonexistent/cert.pem"), Path::new("/nonexistent/key.pem")).unwrap_err();
        assert!(e.what.contains("/nonexistent/cert.pem"), "{e}");
    }
}
