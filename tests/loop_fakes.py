"""Test helpers for the loop/safety/run tests: an in-process lockstep backend over VirtualRig.

Records every DA command it is asked to send, so tests can check that nothing non-finite or
unsaturated ever reaches the "wire", and can drop samples or raise fault flags on demand.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from drivers.backends.base import AdSample, IoBackend, check_da_volts
from drivers.card import code_to_volts


class RigFake(IoBackend):
    """Lockstep backend: ``request_sample`` advances the in-process VirtualRig by ``step_s``."""

    name = "fake"
    timing = "lockstep"

    def __init__(self, seed: int = 1, config=None) -> None:
        from virtual_hw.rig import VirtualRig

        self.rig = VirtualRig(config, seed=seed)
        self.rig.lockstep = True
        self.seq = 0
        self.armed = False
        self.writes: list[np.ndarray] = []
        self.zeroed = 0
        self.closed = False
        self.drop_after_s: float | None = None  # no samples from this rig time on
        self.fault_after_s: float | None = None  # amplifier fault flag from this rig time on
        self.override_volts: dict[int, float] = {}  # AD channel -> volts (e.g. a rail)
        self.override_after_s: float = 0.0

    def open(self) -> None:
        pass

    def request_sample(self, step_s: float) -> None:
        self.rig.advance(step_s)

    def read_sample(self, timeout_s: float):
        t = self.rig.time_s
        if self.drop_after_s is not None and t >= self.drop_after_s:
            return None
        codes, hw, status = self.rig.sample()
        if self.fault_after_s is not None and t >= self.fault_after_s:
            status = dataclasses.replace(status, amplifier_fault=True)
        volts = np.array([code_to_volts(int(c)) for c in codes])
        if self.override_volts and t >= self.override_after_s:
            for ch, v in self.override_volts.items():
                volts[ch] = v
        self.seq += 1
        return AdSample(self.seq, hw, np.asarray(codes), volts, status, time.perf_counter_ns())

    def write_da(self, volts) -> None:
        v = check_da_volts(volts)
        self.writes.append(v.copy())
        self.rig.apply_da(v, arm=not self.armed)
        self.armed = True

    def zero_outputs(self) -> None:
        self.zeroed += 1
        self.rig.apply_da((0.0, 0.0), zero=True)

    def close(self) -> None:
        if not self.closed:
            self.zero_outputs()
        self.closed = True

    def maintenance(self, op: str, **kwargs):
        raise NotImplementedError


# ---- processes (virtual-hw, rig run) for the process-level tests ------------------------------

import contextlib  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import shutil  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402
from mcap.reader import make_reader  # noqa: E402

from drivers.host.ports import free_tcp_endpoint  # noqa: E402
from drivers.host.processes import stop_process  # noqa: E402

FREE_SPACE = ["--set", "trajectory.kind=expression", "--set", "x1=-0.07", "--set", "x2=-0.21"]


class VirtualHw:
    """A ``python -m virtual_hw`` process on its own udp_multicast group/port or zenoh port."""

    def __init__(self, log: Path, mode: str = "realtime", transport: str = "udp_multicast",
                 seed: int = 1, watchdog_ms: float = 50.0,
                 on: VirtualHw | None = None) -> None:  # fmt: skip
        """``on``: serve on that rig's udp_multicast group and port (a second rig on its bus)."""
        from drivers.backends.carrier import free_udp_multicast_config

        cmd = [sys.executable, "-m", "virtual_hw", "--mode", mode, "--seed", str(seed),
               "--watchdog-ms", str(watchdog_ms)]  # fmt: skip
        if transport == "zenoh":
            self.endpoint = free_tcp_endpoint()
            cmd += ["--transport", "zenoh", "--endpoint", self.endpoint, "--rig-id", "virtual"]
            self.run_args = ["--transport", "zenoh", "--endpoint", self.endpoint]
            self.backend_opts = {"interface": "zenoh", "channel": "virtual",
                                 "endpoint": self.endpoint}  # fmt: skip
        else:
            free = free_udp_multicast_config() if on is None else vars(on)
            self.channel, self.port = free["channel"], free["port"]
            cmd += ["--transport", "can", "--can-interface", "udp_multicast",
                    "--can-channel", self.channel, "--can-port", str(self.port)]  # fmt: skip
            self.run_args = ["--can-channel", self.channel, "--can-port", str(self.port)]
            self.backend_opts = {"interface": "udp_multicast", "channel": self.channel,
                                 "port": self.port}  # fmt: skip
        if mode == "realtime":
            # as `rig run` starts its rig: SCHED_FIFO when permitted (hardware answers on time),
            # applied by the rig itself once it is on the bus, not from exec on
            cmd += ["--rt-priority", "45"]
        self.log = log
        self._fh = open(log, "wb")  # noqa: SIM115
        self.proc = subprocess.Popen(cmd, stdout=self._fh, stderr=subprocess.STDOUT)

    def wait_ready(self, timeout: float = 30.0) -> None:
        """Until the rig answers a ping."""
        deadline = time.monotonic() + timeout
        while True:
            assert self.proc.poll() is None, self.log.read_text()
            try:
                b = self.client()
                try:
                    b.maintenance("ping")
                    return
                finally:
                    b.close()
            except Exception:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.3)

    def client(self):
        """A monitor (claim=False: never takes the lease, so the loop's stays intact); it may
        only read (ping, read_da, read_true)."""
        from drivers.backends import load_backend

        b = load_backend("can", **self.backend_opts, mode="realtime", heartbeat_s=0.0,
                         open_timeout_s=10.0, maintenance_timeout_s=2.0,
                         claim=False)  # fmt: skip
        b.open()
        return b

    def read_da(self) -> list[float]:
        b = self.client()
        try:
            deadline = time.monotonic() + 10
            while True:
                try:
                    return b.maintenance("read_da")["volts"]
                except Exception:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.2)
        finally:
            b.close()  # (its zero command comes after the reading)

    def stop(self) -> None:
        try:
            stop_process(self.proc)
        finally:
            self._fh.close()


class RigRun:
    """``python -m rig.cli run ...`` with its stderr collected line by line."""

    def __init__(self, args: list[str], cwd: Path | None = None) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1", COLUMNS="200")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "rig.cli", "run", *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd, env=env,
        )  # fmt: skip
        self.lines: list[str] = []
        self.out: list[str] = []
        self._t = threading.Thread(target=self._read, args=(self.proc.stderr, self.lines))
        self._t.daemon = True
        self._t.start()
        self._t2 = threading.Thread(target=self._read, args=(self.proc.stdout, self.out))
        self._t2.daemon = True
        self._t2.start()

    @staticmethod
    def _read(stream, sink: list[str]) -> None:
        for line in stream:
            sink.append(line.rstrip("\n"))

    def wait_for(self, text: str, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(text in ln for ln in self.lines):
                return
            if self.proc.poll() is not None:
                time.sleep(0.2)
                if any(text in ln for ln in self.lines):
                    return
                raise AssertionError(f"rig run exited ({self.proc.returncode}):\n" + self.text())
            time.sleep(0.05)
        raise AssertionError(f"no {text!r} within {timeout} s:\n" + self.text())

    def wait(self, timeout: float = 60.0) -> int:
        code = self.proc.wait(timeout)
        self._t.join(5)
        self._t2.join(5)
        return code

    def text(self) -> str:
        return "\n".join(self.lines + self.out)

    def signal(self, sig: int) -> None:
        os.kill(self.proc.pid, sig)

    def stop(self) -> None:
        stop_process(self.proc, timeout_s=10.0)


def _sigint_default() -> None:
    """The child's SIGINT as at a terminal: a test run in the background of a non-interactive
    shell (CI) inherits SIGINT ignored, and Python then installs no KeyboardInterrupt for it."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def interruptible(argv: list[str], until: Callable[[str], bool], **kw) -> tuple:
    """``argv`` in a session of its own with SIGINT as at a terminal (Ctrl-C is then
    ``os.killpg(proc.pid, SIGINT)``), its stderr read until a line ``until`` accepts; returns
    (the process, the stderr lines read). Fails if it ends first."""
    proc = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
        text=True, start_new_session=True, preexec_fn=_sigint_default, **kw,
    )  # fmt: skip
    assert proc.stderr is not None
    seen: list[str] = []
    for line in proc.stderr:  # ends at EOF if the process ends first
        seen.append(line)
        if until(line):
            return proc, seen
    proc.wait(30)
    raise AssertionError("".join(seen) or f"{argv[:3]} ended before the line it was waited for")


def ctrl_c(proc: subprocess.Popen, seen: list[str], timeout_s: float) -> tuple[str, str]:
    """SIGINT to the process group of an :func:`interruptible` process (what Ctrl-C at a
    terminal does); its stdout and its whole stderr once it has ended (fails after
    ``timeout_s``)."""
    os.killpg(proc.pid, signal.SIGINT)
    try:
        out, rest = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{proc.args!r} did not stop on SIGINT within {timeout_s:g} s")
    return out, "".join(seen) + rest


def read_json(path: Path) -> dict:
    return json.loads(Path(path).read_text())


def kill_pid(pid: int, sig: int = signal.SIGKILL) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, sig)


def small_disk(processes, mountpoint: Path, size: str) -> subprocess.Popen:
    """A holder process whose private mount namespace has a tmpfs of ``size`` at
    ``mountpoint``; skips the test if the system refuses the mount."""
    if os.geteuid() != 0 or not shutil.which("unshare") or not shutil.which("nsenter"):
        pytest.skip("needs root, unshare and nsenter to mount a small tmpfs")
    mountpoint.mkdir(parents=True, exist_ok=True)
    holder = processes.start(
        ["unshare", "-m", "--propagation", "private", "sh", "-c",
         f"mount -t tmpfs -o size={size} none '{mountpoint}' && echo mounted && exec sleep 600"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    line = holder.stdout.readline().strip()
    if line != "mounted":
        holder.wait(10)
        pytest.skip(f"tmpfs mount refused in a private namespace: {holder.stderr.read().strip()}")
    return holder


def inside_namespace(holder: subprocess.Popen, path: Path) -> Path:
    """``path`` as the processes in the holder's mount namespace see it."""
    return Path(f"/proc/{holder.pid}/root") / str(path).lstrip("/")


def stock_messages(path: Path) -> list[tuple[str, dict]]:
    """Every message through the stock mcap reader (raises if it cannot read the file)."""
    with open(path, "rb") as fh:
        return [(ch.topic, json.loads(m.data)) for _, ch, m in make_reader(fh).iter_messages()]


def rig_run_in_namespace(processes, holder, args: list[str]) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1", COLUMNS="200")
    # entering a mount namespace moves to its root: keep this working directory (python -m)
    cmd = ["nsenter", "-t", str(holder.pid), "-m", f"--wd={os.getcwd()}", "--",
           sys.executable, "-m", "rig.cli", "run", *args]  # fmt: skip
    return processes.start(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, timeout_s=20
    )


def sim_run_with_faults(tmp_path: Path, faults: str, rate_hz: float, duration_s: float) -> dict:
    """The metrics of a lockstep run of the in-process rig whose TOML holds ``faults`` (the
    lines of its ``[faults]`` section)."""
    from rig.results.report import run_and_report
    from rig.run.experiment import load_experiment

    rig_toml = tmp_path / "faults.toml"
    rig_toml.write_text(f"[faults]\n{faults}\n")
    cfg = load_experiment(overrides=[
        "backend.name=sim", "mode=lockstep", f"rate_hz={rate_hz:g}", f"duration_s={duration_s:g}",
        f"virtual_rig.config={str(rig_toml)!r}", "telemetry.enabled=false",
    ])  # fmt: skip
    return run_and_report(cfg, tmp_path / "run", status=False, figures=False, loop_process=False)
