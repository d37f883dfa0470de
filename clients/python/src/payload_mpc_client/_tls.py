"""TLS settings both clients share: the CA certificates to trust, read and checked once, and the words that tell a refused handshake apart."""

from __future__ import annotations

import os
import re
import ssl
from typing import Optional, Union

from .errors import TlsError

PathLike = Union[str, "os.PathLike[str]"]
"""A file path, as a string or a path object."""

# What grpc core and OpenSSL say when a handshake fails (grpc gives no structured cause).
_HANDSHAKE = re.compile(
    r"(ssl|tls) handshake failed|certificate_verify_failed|certificate verify failed|tsi_|wrong.version.number"
    r"|hostname verification",
    re.I,
)
_UNTRUSTED = re.compile(r"certificate_verify_failed|certificate verify failed|self.signed|unable to get local issuer", re.I)
_WRONG_NAME = re.compile(r"hostname mismatch|ip address mismatch|doesn't match|not valid for|hostname verification", re.I)
_PLAINTEXT = re.compile(r"wrong.version.number|packet length too long|record layer failure|http request", re.I)


def load_root_certificates(ca_file: Optional[PathLike], root_certificates: Union[bytes, str, None]) -> Optional[bytes]:
    """The PEM bytes of the CA certificates to trust (``None``: the default roots), from a file
    or given directly, checked to hold at least one certificate OpenSSL can load. Raises
    :class:`TlsError` naming the file or argument at fault, ``ValueError`` when both are given."""
    if ca_file is not None and root_certificates is not None:
        raise ValueError("give ca_file or root_certificates, not both")
    if ca_file is not None:
        what = f"the CA certificate file {os.fspath(ca_file)}"
        try:
            with open(ca_file, "rb") as f:
                pem = f.read()
        except OSError as e:
            raise TlsError(f"cannot read {what}: {e.strerror or e}") from e
    elif root_certificates is not None:
        what = "root_certificates"
        pem = root_certificates.encode("ascii", "replace") if isinstance(root_certificates, str) else bytes(root_certificates)
    else:
        return None
    if b"-----BEGIN CERTIFICATE-----" not in pem:
        raise TlsError(f"{what}: expected at least one PEM `BEGIN CERTIFICATE` block, got none")
    try:
        ssl_context(pem)
    except ssl.SSLError as e:
        raise TlsError(f"{what}: not usable PEM certificates ({e})") from e
    return pem


def ssl_context(pem: bytes) -> ssl.SSLContext:
    """A client context (hostname checked, certificate required) that trusts ``pem`` alone."""
    return ssl.create_default_context(cadata=pem.decode("ascii", "replace"))


def is_handshake_failure(text: str) -> bool:
    """Whether an error's text is a TLS handshake failure's."""
    return bool(_HANDSHAKE.search(text))


def handshake_error(target: str, text: str) -> TlsError:
    """The error of a refused handshake with ``target``: what the TLS library said, and what
    usually fixes it."""
    if _WRONG_NAME.search(text):
        hint = "the certificate does not name the host in the address: connect by a name the certificate holds"
    elif _UNTRUSTED.search(text):
        hint = "the server's certificate is not signed by a trusted authority: give its CA with ca_file= or root_certificates="
    elif _PLAINTEXT.search(text):
        hint = "the server did not answer in TLS: is it serving plaintext on this port?"
    else:
        hint = ""
    message = f"TLS handshake with {target} failed: {text}"
    return TlsError(f"{message}; {hint}" if hint else message)
