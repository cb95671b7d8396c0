"""Helpers of the plugin tests: the plugin folder on sys.path, and a real CPython 3.9 (the interpreter
Rhino 8 embeds) to run the plugin's pure-Python parts under, when this machine has one."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = ROOT / "plugin"
if str(PLUGIN) not in sys.path:
    sys.path.insert(0, str(PLUGIN))


def python39():
    """``(command, environment)`` running a CPython 3.9 on this machine (``PYTHON39``, ``python3.9`` on
    PATH, or a pyenv 3.9 behind its shim), or None."""
    candidates = []
    if os.environ.get("PYTHON39"):
        candidates.append(([os.environ["PYTHON39"]], None))
    exe = shutil.which("python3.9")
    if exe:
        candidates.append(([exe], None))
        if shutil.which("pyenv"):  # a pyenv shim runs 3.9 only when asked for
            try:
                out = subprocess.run(["pyenv", "versions", "--bare"], capture_output=True, text=True,
                                     timeout=10).stdout.split()
            except (OSError, subprocess.SubprocessError):
                out = []
            for v in out:
                if v.startswith("3.9."):
                    candidates.append(([exe], {"PYENV_VERSION": v}))
    for cmd, extra in candidates:
        env = dict(os.environ, **(extra or {}))
        try:
            p = subprocess.run(cmd + ["-c", "import sys; print(sys.version_info[:2] == (3, 9))"],
                               capture_output=True, text=True, timeout=20, env=env)
        except (OSError, subprocess.SubprocessError):
            continue
        if p.returncode == 0 and p.stdout.strip() == "True":
            return cmd, env
    return None


def free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class running_server:
    """``with running_server() as url:`` the equiclass server on waitress (what ``equiclass serve``
    runs) on a free 127.0.0.1 port, answering before the block starts."""

    def __enter__(self):
        import threading
        import time

        from waitress.server import create_server

        import equiclass_transport as transport
        from equiclass.app import create_app
        self.app = create_app()
        self.srv = create_server(self.app, host="127.0.0.1", port=0, threads=4)
        self.thread = threading.Thread(target=self.srv.run, daemon=True)
        self.thread.start()
        url = f"http://127.0.0.1:{self.srv.effective_port}"
        for _ in range(50):  # bounded wait until it answers
            try:
                transport.check_server(url, timeout=1)
                break
            except transport.TransportError:
                time.sleep(0.1)
        return url

    def __exit__(self, *exc):
        self.srv.close()
        self.thread.join(10)
        self.app.extensions["equiclass"].shutdown(wait=False)
        return False
