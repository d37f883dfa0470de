"""TLS on both transports: a server started with --tls-cert/--tls-key and a certificate made here serves a client that trusts it; a client that does not trust it, reaches it by a name it does not hold, or speaks TLS to a plaintext server gets a TlsError saying so."""

from __future__ import annotations

import datetime
import pathlib
from dataclasses import dataclass
from typing import Iterator

import grpc
import numpy as np
import pytest
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from conftest import Server, start_server, stop_server
from payload_mpc_client import BaseClient, GrpcClient, RestClient, TlsError, Unavailable


def self_signed(host: str = "localhost") -> tuple[bytes, bytes]:
    """A self-signed server certificate for ``host`` (P-256, one day) and its key, both PEM.
    ``CA:FALSE``: a server certificate that says it is a CA is refused by rustls clients."""
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, host)])
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(x509.SubjectAlternativeName([x509.DNSName(host)]), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
        .sign(key, hashes.SHA256())
    )
    key_pem = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    return cert.public_bytes(serialization.Encoding.PEM), key_pem


@dataclass
class TlsServer:
    """A server serving both transports over TLS, and the certificate a client must trust."""

    server: Server
    cert: bytes
    cert_file: pathlib.Path

    @property
    def grpc_port(self) -> str:
        return self.server.grpc.rsplit(":", 1)[1]

    @property
    def http_port(self) -> str:
        return self.server.http.rsplit(":", 1)[1]

    def client(self, transport: str, host: str = "localhost", **tls: object) -> BaseClient:
        """A client of this server reached as ``host`` (the certificate names ``localhost``)."""
        if transport == "grpc":
            return GrpcClient(f"https://{host}:{self.grpc_port}", timeout=10, **tls)  # type: ignore[arg-type]
        return RestClient(f"https://{host}:{self.http_port}", timeout=10, **tls)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def tls_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TlsServer]:
    cert, key = self_signed()
    d = tmp_path_factory.mktemp("tls")
    (d / "cert.pem").write_bytes(cert)
    (d / "key.pem").write_bytes(key)
    s = start_server("--tls-cert", str(d / "cert.pem"), "--tls-key", str(d / "key.pem"))
    yield TlsServer(s, cert, d / "cert.pem")
    stop_server(s)


def assert_tls_error(exc: pytest.ExceptionInfo[TlsError], *says: str) -> None:
    message = str(exc.value)
    for part in says:
        assert part in message, f"expected the TLS error to say {part!r}, got: {message}"
    assert isinstance(exc.value, Unavailable), "a refused handshake is a kind of Unavailable"
    assert exc.value.code == "UNAVAILABLE"


@pytest.mark.parametrize("transport", ["grpc", "rest"])
@pytest.mark.parametrize("trust", ["ca_file", "root_certificates"])
def test_a_session_is_created_and_stepped_over_tls(tls_server: TlsServer, transport: str, trust: str) -> None:
    given = {"ca_file": tls_server.cert_file} if trust == "ca_file" else {"root_certificates": tls_server.cert}
    with tls_server.client(transport, **given) as c:
        assert c.health() is True
        info = c.create_session()
        assert info.secret is not None and len(info.secret) == 64
        for k in range(3):
            r = c.step(info.id, k, np.zeros(8), secret=info.secret)
            assert r.k == k and r.u[0] > 0.0, r
        assert c.get_session(info.id, secret=info.secret).next_k == 3
        c.delete_session(info.id, secret=info.secret)
        # The session helper too; over gRPC it steps on one StepStream, so the stream runs over TLS.
        with c.session() as s:
            if isinstance(c, GrpcClient):
                s.stream()
            assert [s.step(np.zeros(8)).k for _ in range(3)] == [0, 1, 2]


def test_grpc_tls_true_with_a_bare_target_speaks_tls(tls_server: TlsServer) -> None:
    with GrpcClient(f"localhost:{tls_server.grpc_port}", root_certificates=tls_server.cert, timeout=10) as c:
        assert c.tls is True
        assert c.create_session().secret is not None
    # Without TLS settings a bare target is plaintext, which the TLS port does not serve.
    with GrpcClient(f"localhost:{tls_server.grpc_port}", timeout=10) as c:
        assert c.tls is False
        with pytest.raises(Unavailable):
            c.create_session()


@pytest.mark.parametrize("transport", ["grpc", "rest"])
def test_a_certificate_signed_by_another_authority_is_refused(tls_server: TlsServer, transport: str) -> None:
    other, _ = self_signed()
    with tls_server.client(transport, root_certificates=other) as c:
        with pytest.raises(TlsError) as e:
            c.create_session()
        assert_tls_error(e, "handshake", "not signed by a trusted authority")
        assert c.health() is False


@pytest.mark.parametrize("transport", ["grpc", "rest"])
def test_the_default_roots_do_not_trust_a_self_signed_certificate(tls_server: TlsServer, transport: str) -> None:
    with tls_server.client(transport) as c:
        with pytest.raises(TlsError) as e:
            c.create_session()
        assert_tls_error(e, "handshake", "localhost")


@pytest.mark.parametrize("transport", ["grpc", "rest"])
def test_an_address_the_certificate_does_not_name_is_refused(tls_server: TlsServer, transport: str) -> None:
    with tls_server.client(transport, host="127.0.0.1", root_certificates=tls_server.cert) as c:
        with pytest.raises(TlsError) as e:
            c.create_session()
        assert_tls_error(e, "handshake", "does not name the host")


@pytest.mark.parametrize("transport", ["grpc", "rest"])
def test_tls_to_a_plaintext_server_says_so(server: Server, transport: str) -> None:
    cert, _ = self_signed()
    port = (server.grpc if transport == "grpc" else server.http).rsplit(":", 1)[1]
    c: BaseClient
    if transport == "grpc":
        c = GrpcClient(f"https://localhost:{port}", root_certificates=cert, timeout=10)
    else:
        c = RestClient(f"https://localhost:{port}", root_certificates=cert, timeout=10)
    with c:
        with pytest.raises(TlsError) as e:
            c.create_session()
        assert_tls_error(e, "handshake", "plaintext")


@pytest.mark.parametrize("transport", ["grpc", "rest"])
def test_ca_settings_are_checked_before_connecting(tmp_path: pathlib.Path, transport: str) -> None:
    make = GrpcClient if transport == "grpc" else RestClient
    url = "https://localhost:1"
    missing = tmp_path / "missing.pem"
    with pytest.raises(TlsError) as e:
        make(url, ca_file=missing)
    assert str(missing) in str(e.value) and "cannot read" in str(e.value)

    empty = tmp_path / "empty.pem"
    empty.write_text("not a certificate\n")
    with pytest.raises(TlsError) as e:
        make(url, ca_file=empty)
    assert str(empty) in str(e.value) and "BEGIN CERTIFICATE" in str(e.value)

    broken = b"-----BEGIN CERTIFICATE-----\nAAAA\n-----END CERTIFICATE-----\n"
    with pytest.raises(TlsError, match="root_certificates: not usable"):
        make(url, root_certificates=broken)

    cert, _ = self_signed()
    with pytest.raises(ValueError, match="not both"):
        make(url, ca_file=missing, root_certificates=cert)
    # TLS settings with a plaintext URL are refused rather than ignored.
    with pytest.raises(ValueError, match="https://"):
        make("http://localhost:1", root_certificates=cert)


def test_grpc_refuses_tls_false_with_a_ca() -> None:
    cert, _ = self_signed()
    with pytest.raises(ValueError, match="tls=False"):
        GrpcClient("localhost:1", tls=False, root_certificates=cert)
    with pytest.raises(ValueError, match="target"):
        GrpcClient("ftp://localhost:1")


def test_grpc_tls_errors_keep_the_grpc_status(tls_server: TlsServer) -> None:
    other, _ = self_signed()
    with tls_server.client("grpc", root_certificates=other) as c:
        with pytest.raises(TlsError) as e:
            c.create_session()
        assert e.value.status == grpc.StatusCode.UNAVAILABLE
