"""Where a view goes: the native viewer rerun-sdk installs, an .rrd file, or a web viewer
served on 127.0.0.1."""

from __future__ import annotations

import ctypes
import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import quote

import rerun as rr
import rerun.blueprint as rrb

from atn_data.errors import AtnDataError
from atn_data.safe_write import commit, temp_path_for

APPLICATION_ID = "atn-data"
SPAWN, SAVE, SERVE = "spawn", "save", "serve"


class ViewerError(AtnDataError):
    """The viewer cannot be started here (no display, no rerun binary, port taken)."""


def has_display() -> bool:
    """Whether a native window can open: always on macOS and Windows, on Linux only with an X11
    or Wayland display."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def rerun_binary() -> str:
    """The `rerun` executable rerun-sdk ships (found the way `python -m rerun_cli` finds it), so
    the viewer starts even when the venv's bin folder is not on PATH."""
    override = os.environ.get("RERUN_CLI_PATH")
    if override:
        return override
    import rerun_cli

    base = Path(rerun_cli.__file__).parent
    if sys.platform == "darwin" and (base / "Rerun.app").exists():
        return str(base / "Rerun.app" / "Contents" / "MacOS" / "Rerun")
    exe = base / ("rerun.exe" if sys.platform == "win32" else "rerun")
    if not exe.exists():
        raise ViewerError(f"rerun-sdk's viewer binary is missing ({exe})")
    return str(exe)


def _die_with_parent() -> None:
    """Linux: the served viewer gets SIGTERM when this process dies, however it dies."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _check_free(port: int, option: str) -> None:
    """Refuse a taken port up front: the served viewer would fail to bind it, and the data
    would go to whatever listens there instead."""
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError as exc:
            raise ViewerError(
                f"port {port} is in use ({exc.strerror}); choose another with {option}"
            ) from None


def _wait_for_port(port: int, proc: subprocess.Popen | None, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise ViewerError(f"rerun exited with code {proc.returncode}")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise ViewerError(f"nothing listens on 127.0.0.1:{port} after {timeout_s:.0f} s")


@dataclass
class ViewSession:
    """A Rerun recording stream attached to one sink; use as a context manager.

    save: the .rrd appears under its final name only when the block ends without an exception.
    serve: `url` is the address to open; the server lives until `close()` (or `wait()` ends).
    """

    mode: str = SAVE
    save_path: Path | None = None
    web_port: int = 9090
    grpc_port: int = 9877  # beside, not on, the native viewer's 9876
    viewer_port: int = 9876
    recording_id: str | None = None
    rec: rr.RecordingStream = field(init=False)
    url: str | None = field(default=None, init=False)
    _tmp: Path | None = field(default=None, init=False)
    _server: subprocess.Popen | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        if self.mode not in (SPAWN, SAVE, SERVE):
            raise ValueError(self.mode)
        if self.mode == SAVE and self.save_path is None:
            raise ValueError("save mode needs save_path")

    def __enter__(self) -> ViewSession:
        if self.mode == SPAWN and not has_display():
            raise ViewerError(
                "no display to open the Rerun viewer on (DISPLAY and WAYLAND_DISPLAY are unset); "
                "use --save out.rrd to write a file, or --serve to open it in a browser"
            )
        self.rec = rr.RecordingStream(
            APPLICATION_ID, recording_id=self.recording_id or uuid.uuid4().hex
        )
        # Rerun's automatic wall-clock `log_time` would clash with the MCAP log time timeline.
        self.rec.set_log_time_enabled(False)
        self.rec.set_log_tick_enabled(False)
        try:
            self._attach()
        except BaseException:
            self._teardown(ok=False)
            raise
        return self

    def _attach(self) -> None:
        if self.mode == SAVE:
            self.save_path = Path(self.save_path)
            self.save_path.parent.mkdir(parents=True, exist_ok=True)
            self._tmp = temp_path_for(self.save_path)
            self.rec.save(self._tmp)
        elif self.mode == SPAWN:
            self._spawn()
        else:
            self._serve()

    def _spawn(self) -> None:
        """Start the native viewer (or reuse one already listening) and connect to it; a viewer
        that dies at once (a display that does not answer) is reported, not waited on."""
        hint = "use --save out.rrd or --serve instead"
        try:
            rr.spawn(
                port=self.viewer_port,
                connect=False,
                executable_path=rerun_binary(),
                recording=self.rec,
            )
            _wait_for_port(self.viewer_port, None, timeout_s=5.0)
        except (OSError, RuntimeError, ViewerError) as exc:
            display = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
            raise ViewerError(
                f"the Rerun viewer did not start on display {display!r} ({exc}); {hint}"
            ) from exc
        self.rec.connect_grpc(f"rerun+http://127.0.0.1:{self.viewer_port}/proxy")

    def _serve(self) -> None:
        # The SDK's own web server binds every interface; the rerun binary binds the address
        # it is given, so it hosts both the web viewer and the gRPC proxy on 127.0.0.1.
        _check_free(self.web_port, "--web-port")
        _check_free(self.grpc_port, "--grpc-port")
        cmd = [
            rerun_binary(),
            "--serve-web",
            "--bind",
            "127.0.0.1",
            "--web-viewer-port",
            str(self.web_port),
            "--port",
            str(self.grpc_port),
            "--server-memory-limit",
            "50%",
        ]
        self._server = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
        )
        _wait_for_port(self.grpc_port, self._server)
        _wait_for_port(self.web_port, self._server)
        grpc = f"rerun+http://127.0.0.1:{self.grpc_port}/proxy"
        self.rec.connect_grpc(grpc)
        self.url = f"http://127.0.0.1:{self.web_port}/?url={quote(grpc, safe='')}"

    def send_blueprint(self, blueprint: rrb.Blueprint) -> None:
        self.rec.send_blueprint(blueprint, make_active=True, make_default=True)

    def __exit__(self, exc_type, exc, tb) -> None:
        self._teardown(ok=exc_type is None)

    def _teardown(self, ok: bool) -> None:
        rec = getattr(self, "rec", None)
        if rec is not None:
            if ok:
                rec.flush()
            if self.mode != SERVE:
                rec.disconnect()  # finalises the .rrd footer / hands data to the viewer
        if self.mode == SAVE and self._tmp is not None:
            if ok:
                commit(self._tmp, self.save_path)
            else:
                self._tmp.unlink(missing_ok=True)
        if not ok:
            self.close()

    def wait(self) -> None:
        """Keep serving until Ctrl-C, SIGTERM or the server exits."""

        def stop(_sig: int, _frame: object) -> None:
            raise KeyboardInterrupt

        previous = signal.signal(signal.SIGTERM, stop)
        try:
            while self._server is not None and self._server.poll() is None:
                time.sleep(0.5)
        except KeyboardInterrupt:
            pass
        finally:
            signal.signal(signal.SIGTERM, previous)
            self.close()

    def close(self) -> None:
        """Stop the web viewer server, if one runs."""
        if self._server is not None:
            if getattr(self, "rec", None) is not None:
                self.rec.disconnect()
            self._server.terminate()
            try:
                self._server.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._server.kill()
                self._server.wait()
            self._server = None
