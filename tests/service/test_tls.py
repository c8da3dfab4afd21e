"""Tests of ``paradeguard serve --ssl-certfile/--ssl-keyfile``: a real process serving HTTPS
with a self-signed certificate made by the ``openssl`` CLI, and bad pairs refused before it
listens."""

from __future__ import annotations

import argparse
import shutil
import ssl
import subprocess
from pathlib import Path

import httpx
import pytest

from service import serve
from tests.service.test_serve import ServeProcess, write_tokens

OP = "op-7d1c2b9e8f4a6c3d5e0b1a2f"

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI")


def _self_signed(directory: Path, name: str = "localhost") -> tuple[Path, Path]:
    """A self-signed certificate for localhost and 127.0.0.1, and its unencrypted key."""
    cert, key = directory / f"{name}.crt", directory / f"{name}.key"
    subprocess.run(
        [
            *("openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1"),
            *("-subj", f"/CN={name}", "-addext", "subjectAltName=DNS:localhost,IP:127.0.0.1"),
            *("-keyout", str(key), "-out", str(cert)),
        ],
        check=True,
        capture_output=True,
        timeout=60,
    )
    return cert, key


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return _self_signed(tmp_path_factory.mktemp("tls"))


def test_serve_speaks_https_with_the_given_certificate(
    tmp_path: Path, pair: tuple[Path, Path]
) -> None:
    """/healthz over https verifies against the certificate; plain http to the same port and
    a client trusting only the system CAs both fail."""
    cert, key = pair
    write_tokens(tmp_path / "tokens.txt", f"{OP} operator alice\n")
    args = ("--tokens", "tokens.txt", "--db", "x.db", "--ssl-certfile", str(cert))
    with ServeProcess(*args, "--ssl-keyfile", str(key), cwd=tmp_path) as server:
        assert server.url.startswith("https://127.0.0.1:")
        trust = ssl.create_default_context(cafile=str(cert))
        with httpx.Client(base_url=server.url, verify=trust, timeout=5.0) as client:
            health = client.get("/healthz")
            assert health.status_code == 200 and health.json()["status"] == "ok"
            missions = client.get("/v1/missions", headers={"Authorization": f"Bearer {OP}"})
            assert missions.status_code == 200
        with pytest.raises(httpx.TransportError):
            httpx.get(server.url.replace("https://", "http://") + "/healthz", timeout=5.0)
        with pytest.raises(httpx.ConnectError, match="CERTIFICATE_VERIFY_FAILED"):
            httpx.get(server.url + "/healthz", timeout=5.0)
    assert server.stopped_cleanly()


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    serve.add_arguments(parser)
    return parser.parse_args(list(argv))


def test_bad_tls_files_exit_2_before_listening(
    tmp_path: Path, pair: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    """A missing file, half a pair, a key of another certificate, an encrypted key, a file
    that is not PEM: exit status 2 and a message naming the problem."""
    cert, key = pair
    _, other_key = _self_signed(tmp_path, "other")
    encrypted = tmp_path / "encrypted.key"
    subprocess.run(
        [
            *("openssl", "pkey", "-in", str(key), "-aes256", "-passout", "pass:secret12345"),
            *("-out", str(encrypted)),
        ],
        check=True,
        capture_output=True,
        timeout=60,
    )
    tokens = tmp_path / "tokens.txt"
    write_tokens(tokens, f"{OP} operator alice\n")
    base = ("--tokens", str(tokens), "--db", str(tmp_path / "x.db"))
    cases = [
        (("--ssl-certfile", str(tmp_path / "none.crt"), "--ssl-keyfile", str(key)), "cannot read"),
        (("--ssl-certfile", str(cert)), "both ssl_certfile and ssl_keyfile"),
        (("--ssl-certfile", str(cert), "--ssl-keyfile", str(other_key)), "KEY_VALUES_MISMATCH"),
        (("--ssl-certfile", str(cert), "--ssl-keyfile", str(encrypted)), "key is encrypted"),
        (("--ssl-certfile", str(tokens), "--ssl-keyfile", str(key)), "not a PEM certificate"),
    ]
    for flags, reason in cases:
        assert serve.run(_args(*base, *flags)) == 2, flags
        err = capsys.readouterr().err
        assert err.startswith("paradeguard serve:") and reason in err, (flags, err)
