//! TLS settings of both clients: which certificate authorities an `https://` connection trusts, and how a failed handshake becomes a clear error.

use std::path::Path;

use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, TrustAnchor};
use rustls::{CertificateError, RootCertStore};

use crate::{Error, Result};

/// Which certificate authorities a client trusts when it connects to an `https://` URL.
///
/// The default ([`TlsConfig::new`]) trusts the system's roots: the platform's store as
/// `rustls-native-certs` reads it (on Linux the OpenSSL files, `SSL_CERT_FILE` and
/// `SSL_CERT_DIR` honoured). [`TlsConfig::with_ca_pem`] and [`TlsConfig::with_ca_file`] add a
/// certificate authority of your own (a private CA, or a self-signed server certificate);
/// [`TlsConfig::with_system_roots`]`(false)` then makes it the only one trusted. Both
/// transports take the same value: [`GrpcClient::connect_with_tls`](crate::GrpcClient::connect_with_tls),
/// [`RestClient::new_with_tls`](crate::RestClient::new_with_tls). The crypto is rustls on ring.
///
/// ```no_run
/// # async fn demo() -> payload_mpc_client::Result<()> {
/// use payload_mpc_client::{GrpcClient, RestClient, TlsConfig};
///
/// let tls = TlsConfig::new().with_ca_file("ca.pem")?.with_system_roots(false);
/// let grpc = GrpcClient::connect_with_tls("https://mpc.example:50051", &tls).await?;
/// let rest = RestClient::new_with_tls("https://mpc.example:8443", &tls)?;
/// # Ok(()) }
/// ```
#[derive(Clone)]
pub struct TlsConfig {
    /// The certificate authorities given, each already accepted as a trust anchor.
    cas: Vec<CertificateDer<'static>>,
    system_roots: bool,
}

impl std::fmt::Debug for TlsConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // The certificates' bytes say nothing to a reader; their count does.
        f.debug_struct("TlsConfig").field("cas", &self.cas.len()).field("system_roots", &self.system_roots).finish()
    }
}

impl Default for TlsConfig {
    fn default() -> Self {
        Self::new()
    }
}

impl TlsConfig {
    /// Trusts the system's roots and nothing else (what a bare `https://` URL gets).
    pub fn new() -> Self {
        Self { cas: Vec::new(), system_roots: true }
    }

    /// Also trusts the certificate authorities in `pem` (one or more `BEGIN CERTIFICATE`
    /// blocks; other blocks are skipped).
    ///
    /// # Errors
    ///
    /// [`Error::Tls`] when `pem` holds no certificate or a certificate that cannot be a trust
    /// anchor.
    pub fn with_ca_pem(self, pem: impl AsRef<[u8]>) -> Result<Self> {
        self.with_ca_pem_from(pem.as_ref(), "the CA certificate PEM")
    }

    /// Also trusts the certificate authorities in the PEM file at `path` (as
    /// [`TlsConfig::with_ca_pem`]).
    ///
    /// # Errors
    ///
    /// [`Error::Tls`] naming the file when it cannot be read or holds no usable certificate.
    pub fn with_ca_file(self, path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let pem = std::fs::read(path).map_err(|e| Error::Tls {
            message: format!("cannot read the CA certificate file {}: {e}", path.display()),
        })?;
        self.with_ca_pem_from(&pem, &format!("the CA certificate file {}", path.display()))
    }

    /// Whether the system's roots are trusted as well as the given authorities (default
    /// `true`). With `false` and no authority given, no server can be trusted: connecting
    /// fails with [`Error::Tls`].
    pub fn with_system_roots(mut self, trust: bool) -> Self {
        self.system_roots = trust;
        self
    }

    fn with_ca_pem_from(mut self, pem: &[u8], what: &str) -> Result<Self> {
        let bad = |reason: String| Error::Tls { message: format!("{what}: {reason}") };
        let certs = CertificateDer::pem_slice_iter(pem)
            .collect::<std::result::Result<Vec<_>, _>>()
            .map_err(|e| bad(format!("expected PEM certificates, got unreadable PEM ({e})")))?;
        if certs.is_empty() {
            return Err(bad("expected at least one `BEGIN CERTIFICATE` block, got none".to_string()));
        }
        // Checked here, once, so that a bad certificate is named where it was given rather
        // than at the first connection.
        let mut check = RootCertStore::empty();
        for (i, cert) in certs.iter().enumerate() {
            check.add(cert.clone()).map_err(|e| bad(format!("certificate {} is not a usable CA certificate: {e}", i + 1)))?;
        }
        self.cas.extend(certs);
        Ok(self)
    }

    /// The certificates to trust, each accepted by rustls: the given ones, then the system's
    /// (those it can parse; a store with a few odd entries still serves).
    pub(crate) fn trusted(&self) -> Result<Trusted> {
        let mut store = RootCertStore::empty();
        let mut ders = Vec::new();
        for cert in &self.cas {
            // Accepted once already by `with_ca_pem_from`.
            if store.add(cert.clone()).is_ok() {
                ders.push(cert.clone());
            }
        }
        let mut system_note = String::new();
        if self.system_roots {
            let found = rustls_native_certs::load_native_certs();
            for cert in found.certs {
                if store.add(cert.clone()).is_ok() {
                    ders.push(cert);
                }
            }
            if let Some(e) = found.errors.first() {
                system_note = format!(" (reading the system's roots: {e})");
            }
        }
        if ders.is_empty() {
            let message = if self.system_roots {
                format!(
                    "no certificate authority to trust: the system has no root certificates{system_note}; \
                     install them (ca-certificates) or give the server's CA with TlsConfig::with_ca_file"
                )
            } else {
                "no certificate authority to trust: system roots are off and no CA was given \
                 (TlsConfig::with_ca_pem / with_ca_file)"
                    .to_string()
            };
            return Err(Error::Tls { message });
        }
        Ok(Trusted { anchors: store.roots, ders })
    }
}

/// What a connection trusts, in the two forms the transports take.
pub(crate) struct Trusted {
    /// For tonic (gRPC).
    pub(crate) anchors: Vec<TrustAnchor<'static>>,
    /// For reqwest (REST): the same certificates, as DER.
    pub(crate) ders: Vec<CertificateDer<'static>>,
}

/// The rustls error somewhere in `e`'s causes, if a TLS handshake is what failed. An
/// `io::Error` hides the error it wraps from `source()` (and reqwest's connector wraps
/// tokio-rustls's `io::Error` in another), so each one is opened on the way.
pub(crate) fn tls_cause<'a>(e: &'a (dyn std::error::Error + 'static)) -> Option<&'a rustls::Error> {
    let mut next = Some(e);
    while let Some(err) = next {
        if let Some(t) = err.downcast_ref::<rustls::Error>() {
            return Some(t);
        }
        next = match err.downcast_ref::<std::io::Error>().and_then(std::io::Error::get_ref) {
            Some(inner) => Some(inner),
            None => err.source(),
        };
    }
    None
}

/// The error of a failed handshake with `target`: what rustls said, and what usually fixes it.
pub(crate) fn handshake_error(target: &str, e: &rustls::Error) -> Error {
    let hint = match e {
        rustls::Error::InvalidCertificate(CertificateError::UnknownIssuer | CertificateError::BadSignature) => {
            "; the server's certificate is not signed by a trusted authority: give its CA with \
             TlsConfig::with_ca_pem / with_ca_file"
        }
        rustls::Error::InvalidCertificate(
            CertificateError::NotValidForName | CertificateError::NotValidForNameContext { .. },
        ) => "; the certificate does not name the host in the URL: connect by a name the certificate holds",
        // webpki's reason, which rustls passes on only as text.
        rustls::Error::InvalidCertificate(CertificateError::Other(other))
            if other.to_string().contains("CaUsedAsEndEntity") =>
        {
            "; the server presents a CA certificate as its own: a self-signed server certificate \
             must say `CA:FALSE` (openssl req -x509 makes a CA unless told \
             `-addext basicConstraints=critical,CA:FALSE`)"
        }
        rustls::Error::InvalidMessage(_) => {
            "; the server did not answer in TLS: is it serving plaintext (an http:// URL) on this port?"
        }
        // Without a trusted issuer, webpki may report what failed on the way (an algorithm
        // mismatch against some system root, say) rather than `UnknownIssuer`.
        rustls::Error::InvalidCertificate(_) => {
            "; the server's certificate was refused: if your own CA (or the server itself) signed it, \
             give that certificate with TlsConfig::with_ca_pem / with_ca_file"
        }
        _ => "",
    };
    Error::Tls { message: format!("TLS handshake with {target} failed: {e}{hint}") }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pem_without_a_certificate_is_refused_by_name() {
        let e = TlsConfig::new().with_ca_pem("no PEM here").unwrap_err();
        assert!(matches!(&e, Error::Tls { message } if message.contains("got none")), "{e}");
        let e = TlsConfig::new().with_ca_pem("-----BEGIN CERTIFICATE-----\nAAAA\n-----END CERTIFICATE-----\n").unwrap_err();
        assert!(matches!(&e, Error::Tls { message } if message.contains("certificate 1")), "{e}");
    }

    #[test]
    fn an_unreadable_ca_file_is_named() {
        let e = TlsConfig::new().with_ca_file("/nonexistent/ca.pem").unwrap_err();
        assert!(
            matches!(&e, Error::Tls { message } if message.contains("/nonexistent/ca.pem") && message.contains("cannot read")),
            "{e}"
        );
        assert!(!e.is_retryable(), "a TLS setup error does not go away by retrying");
    }

    #[test]
    fn nothing_to_trust_is_an_error_before_connecting() {
        let e = TlsConfig::new().with_system_roots(false).trusted().err().expect("no roots, no CA");
        assert!(matches!(&e, Error::Tls { message } if message.contains("no certificate authority")), "{e}");
    }

    #[test]
    fn rustls_errors_are_found_behind_io_errors() {
        // As reqwest's connector reports it: tokio-rustls's io::Error inside another one.
        let io = std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            rustls::Error::InvalidCertificate(CertificateError::UnknownIssuer),
        );
        let outer: Box<dyn std::error::Error + Send + Sync> = Box::new(std::io::Error::other(io));
        let found = tls_cause(outer.as_ref()).expect("the rustls error behind the io::Error");
        let e = handshake_error("localhost:1", found);
        assert!(matches!(&e, Error::Tls { message } if message.contains("with_ca_file") && message.contains("localhost:1")), "{e}");
        let plain = std::io::Error::new(std::io::ErrorKind::ConnectionRefused, "refused");
        assert!(tls_cause(&plain).is_none());
    }
}
