"""The TLS certificates of a classroom, made with the openssl command: a certificate authority
in ``tls/``, the router's server certificate and one client certificate per drone and viewer
(``tls/clients/NAME.pem`` and ``NAME.key``), the keys readable by their owner only.

Used by ``pidrone classroom credentials --tls`` (:mod:`pidrone.services.tools.credentials`).
"""

from __future__ import annotations

import secrets
import shutil
import subprocess
import tempfile
from pathlib import Path

from pidrone.services.password_file import CredentialsError, check_private
from pidrone.services.tools.classroom_config import is_ip
from pidrone.services.tools.private_files import write_private, write_public

CLIENTS_DIR = "clients"  # under tls/: one NAME.pem and NAME.key per drone and viewer
CA_DAYS = 3650
CERT_DAYS = 730


class Openssl:
    """A classroom certificate authority in ``tls/``, and the certificates it signs."""

    def __init__(self, tls_dir: Path) -> None:
        binary = shutil.which("openssl")
        if binary is None:
            raise CredentialsError("--tls needs the openssl command, which is not on PATH")
        self.binary = binary
        self.dir = tls_dir
        self.ca_key = tls_dir / "ca.key"
        self.ca_cert = tls_dir / "ca.pem"

    def _run(self, *args: str, stdin: str | None = None) -> str:
        result = subprocess.run(
            [self.binary, *args],
            input=stdin,
            capture_output=True,
            text=True,
            check=False,
        )
        if result.returncode != 0:
            last = (result.stderr.strip().splitlines() or ["no message"])[-1]
            raise CredentialsError(f"openssl {args[0]} failed: {last}")
        return result.stdout

    def _new_key(self, path: Path) -> None:
        write_private(
            path, self._run("genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256")
        )

    def ensure_ca(self) -> None:
        """The classroom's CA: made once, kept, since every certificate hangs off it."""
        self.dir.mkdir(exist_ok=True, mode=0o700)
        (self.dir / CLIENTS_DIR).mkdir(exist_ok=True, mode=0o700)
        if self.ca_key.exists() and self.ca_cert.exists():
            check_private(self.ca_key)
            return
        self._new_key(self.ca_key)
        self._run(
            "req", "-x509", "-new", "-key", str(self.ca_key), "-sha256",
            "-days", str(CA_DAYS), "-subj", "/CN=pidrone classroom CA",
            "-addext", "basicConstraints=critical,CA:TRUE",
            "-addext", "keyUsage=critical,keyCertSign,cRLSign",
            "-out", str(self.ca_cert),
        )  # fmt: skip

    def issue(self, cert: Path, key: Path, common_name: str, server_names: list[str]) -> None:
        """A certificate for ``common_name`` signed by the CA: a server certificate valid for
        ``server_names`` (the router), or a client certificate when that list is empty."""
        if not key.exists():
            self._new_key(key)
        check_private(key)
        extensions = ["basicConstraints=critical,CA:FALSE", "keyUsage=critical,digitalSignature"]
        if server_names:
            alt = [f"IP:{n}" if is_ip(n) else f"DNS:{n}" for n in dict.fromkeys(server_names)]
            extensions += ["extendedKeyUsage=serverAuth", f"subjectAltName={','.join(alt)}"]
        else:
            extensions.append("extendedKeyUsage=clientAuth")
        request = self._run("req", "-new", "-key", str(key), "-subj", f"/CN={common_name}")
        with tempfile.TemporaryDirectory() as scratch:
            extfile = Path(scratch) / "ext.cnf"
            extfile.write_text("\n".join(extensions) + "\n")
            pem = self._run(
                "x509", "-req", "-CA", str(self.ca_cert), "-CAkey", str(self.ca_key),
                "-set_serial", str(secrets.randbits(63)), "-days", str(CERT_DAYS),
                "-sha256", "-extfile", str(extfile),
                stdin=request,
            )  # fmt: skip
        write_public(cert, pem)

    def client(self, name: str) -> tuple[Path, Path]:
        """(certificate, key) of a drone or viewer, issued on first use and kept after."""
        cert = self.dir / CLIENTS_DIR / f"{name}.pem"
        key = self.dir / CLIENTS_DIR / f"{name}.key"
        if not (cert.exists() and key.exists()):
            self.issue(cert, key, name, [])
        return cert, key
