//! TLS for both servers: a PEM certificate chain and key checked once, then served by rustls (ring) on gRPC and HTTP.

use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc;
use tokio::task::JoinHandle;
use tokio_rustls::rustls::pki_types::pem::PemObject;
use tokio_rustls::rustls::pki_types::{CertificateDer, PrivateKeyDer};
use tokio_rustls::rustls::{self, ServerConfig};
use tokio_rustls::server::TlsStream;
use tokio_rustls::TlsAcceptor;

/// A TLS handshake that takes longer than this is dropped, so a client that connects and says
/// nothing holds no more than a socket for this long.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);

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

    /// The same identity for tonic's server.
    pub(crate) fn tonic(&self) -> tonic::transport::ServerTlsConfig {
        tonic::transport::ServerTlsConfig::new().identity(tonic::transport::Identity::from_pem(&self.cert_pem, &self.key_pem))
    }

    /// A listener for `axum::serve` that hands over connections once their handshake is done.
    pub(crate) fn listener(&self, tcp: TcpListener) -> std::io::Result<TlsListener> {
        TlsListener::new(tcp, TlsAcceptor::from(self.config.clone()))
    }
}

/// TCP connections after their TLS handshake. Handshakes run in their own tasks, so a slow
/// client never holds up the others; the accept loop ends when the listener is dropped.
pub(crate) struct TlsListener {
    ready: mpsc::Receiver<(TlsStream<TcpStream>, SocketAddr)>,
    local: SocketAddr,
    accepting: JoinHandle<()>,
}

impl TlsListener {
    fn new(tcp: TcpListener, acceptor: TlsAcceptor) -> std::io::Result<Self> {
        let local = tcp.local_addr()?;
        let (tx, ready) = mpsc::channel(64);
        let accepting = tokio::spawn(async move {
            loop {
                let (socket, peer) = match tcp.accept().await {
                    Ok(c) => c,
                    Err(e) => {
                        // Out of file descriptors and the like: wait rather than spin.
                        tracing::warn!(error = %e, "accepting a TLS connection failed");
                        tokio::time::sleep(Duration::from_millis(50)).await;
                        continue;
                    }
                };
                if tx.is_closed() {
                    break;
                }
                let _ = socket.set_nodelay(true);
                let (acceptor, tx) = (acceptor.clone(), tx.clone());
                tokio::spawn(async move {
                    match tokio::time::timeout(HANDSHAKE_TIMEOUT, acceptor.accept(socket)).await {
                        Ok(Ok(tls)) => {
                            let _ = tx.send((tls, peer)).await;
                        }
                        Ok(Err(e)) => tracing::debug!(%peer, error = %e, "TLS handshake failed"),
                        Err(_) => tracing::debug!(%peer, "TLS handshake timed out"),
                    }
                });
            }
        });
        Ok(Self { ready, local, accepting })
    }
}

impl Drop for TlsListener {
    fn drop(&mut self) {
        self.accepting.abort();
    }
}

impl axum::serve::Listener for TlsListener {
    type Io = TlsStream<TcpStream>;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        match self.ready.recv().await {
            Some(c) => c,
            // The accept loop only stops once this listener is dropped.
            None => std::future::pending().await,
        }
    }

    fn local_addr(&self) -> std::io::Result<Self::Addr> {
        Ok(self.local)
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
