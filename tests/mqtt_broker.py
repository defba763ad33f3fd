"""A real mosquitto broker for the tests, on a free loopback port, started and stopped (or
killed) by the test. ``.ci/run`` installs mosquitto; without it the MQTT tests skip."""

import os
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest

MOSQUITTO = shutil.which("mosquitto") or next((p for p in ("/usr/sbin/mosquitto",) if os.path.exists(p)), None)
MOSQUITTO_PASSWD = shutil.which("mosquitto_passwd") or next(
    (p for p in ("/usr/bin/mosquitto_passwd",) if os.path.exists(p)), None)
needs_mosquitto = pytest.mark.skipif(MOSQUITTO is None, reason="the mosquitto broker is not installed (Debian "
                                                               "package mosquitto; .ci/run installs it)")


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Broker:
    """mosquitto on 127.0.0.1:``port``; with ``users`` {name: password} anonymous clients are refused."""

    def __init__(self, folder: Path, port: int | None = None, users: dict[str, str] | None = None,
                 tls: bool = False):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.port = port or free_tcp_port()
        self.users = users
        self.tls = tls
        self.proc: subprocess.Popen | None = None
        if tls:
            make_certificates(self.folder)

    def start(self) -> "Broker":
        conf = [f"listener {self.port} 127.0.0.1", "persistence false", "log_dest stderr",
                f"allow_anonymous {'false' if self.users else 'true'}"]
        if os.geteuid() == 0:  # as root mosquitto would become 'mosquitto', who cannot read the test's folder
            conf.append("user root")
        if self.users:
            pw = self.folder / "passwords"
            pw.unlink(missing_ok=True)
            for i, (name, secret) in enumerate(self.users.items()):
                subprocess.run([MOSQUITTO_PASSWD, "-b"] + (["-c"] if i == 0 else []) + [str(pw), name, secret],
                               check=True, capture_output=True)
            os.chmod(pw, 0o644)
            conf.append(f"password_file {pw}")
        if self.tls:
            conf += [f"cafile {self.folder / 'ca.pem'}", f"certfile {self.folder / 'server.pem'}",
                     f"keyfile {self.folder / 'server.key'}"]
        (self.folder / "mosquitto.conf").write_text("\n".join(conf) + "\n")
        self.log = open(self.folder / "mosquitto.log", "ab")
        self.proc = subprocess.Popen([MOSQUITTO, "-c", str(self.folder / "mosquitto.conf")], stdout=self.log,
                                     stderr=self.log)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"mosquitto exited: {(self.folder / 'mosquitto.log').read_text()[-2000:]}")
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.2):
                    return self
            except OSError:
                time.sleep(0.05)
        raise RuntimeError("mosquitto did not listen within 10 s")

    def kill(self) -> None:
        """SIGKILL: the broker dies as a crashed one does (no goodbye to its clients)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(5)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.proc = None

    @property
    def url(self) -> str:
        return f"{'mqtts' if self.tls else 'mqtt'}://127.0.0.1:{self.port}"

    @property
    def ca_file(self) -> Path:
        return self.folder / "ca.pem"


OPENSSL = shutil.which("openssl")


def make_certificates(folder: Path) -> None:
    """A throw-away CA and a server certificate for 127.0.0.1 signed by it (openssl)."""
    def run(*args):
        subprocess.run([OPENSSL, *args], cwd=folder, check=True, capture_output=True)
    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj", "/CN=swingdamp test CA",
        "-keyout", "ca.key", "-out", "ca.pem")
    run("req", "-newkey", "rsa:2048", "-nodes", "-subj", "/CN=127.0.0.1", "-keyout", "server.key", "-out",
        "server.csr")
    (folder / "san.ext").write_text("subjectAltName = IP:127.0.0.1\n")
    run("x509", "-req", "-in", "server.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial", "-days", "2",
        "-extfile", "san.ext", "-out", "server.pem")
    for f in ("server.key", "ca.key"):
        os.chmod(folder / f, 0o644)
