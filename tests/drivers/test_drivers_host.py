"""The process plumbing every rig process shares (``drivers.host``): stop signals taken by a
sigwait thread, real-time settings reported rather than raised, child processes with their own
signal mask and a stop with a timeout, free loopback ports.

Whatever blocks signals or changes scheduling runs in a child process, never in the test's own.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time

import pytest

from drivers.host import realtime
from drivers.host.ports import free_tcp_endpoint, free_tcp_port
from drivers.host.processes import ManagedProcess

LINUX = sys.platform.startswith("linux")


def _script(processes, body: str) -> subprocess.Popen:
    """``python -c body``, its stdout read line by line by the test."""
    return processes.start(
        [sys.executable, "-c", textwrap.dedent(body)], stdout=subprocess.PIPE, text=True
    )


def _line(proc: subprocess.Popen) -> str:
    assert proc.stdout is not None
    return proc.stdout.readline().strip()


# ---- signals ---------------------------------------------------------------------------------

_WAITER = """
    import os, signal, threading
    from drivers.host.signals import SignalThread

    def stop(sig):
        print("stop", sig.name, threading.current_thread().name, flush=True)

    def repeat(sig):
        print("repeat", sig.name, flush=True)
        os._exit(3)

    st = SignalThread(stop, repeat, name="test-signals").start()
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, [])
    print("ready", int(signal.SIGTERM in blocked), flush=True)
    st.event.wait(20)
    print("event", st.name, flush=True)
    threading.Event().wait(20)
"""


def test_sigterm_calls_the_stop_callback_and_a_second_one_escalates(processes):
    proc = _script(processes, _WAITER)
    assert _line(proc) == "ready 1"  # blocked in the main thread: only the waiter takes it
    proc.send_signal(signal.SIGTERM)
    assert _line(proc) == "stop SIGTERM test-signals"
    assert _line(proc) == "event SIGTERM"
    proc.send_signal(signal.SIGINT)
    assert _line(proc) == "repeat SIGINT"
    assert proc.wait(10) == 3


def test_repeated_signals_after_the_parent_died_do_not_escalate(tmp_path):
    """A child of a killed ``rig run`` gets its parent-death SIGTERM again as each of the
    parent's threads ends (prctl(2)): that burst made the loop process and the virtual rig
    "stop now", skipping their orderly stop. Once the parent is gone, a repeated signal only
    counts; the orderly stop runs. (While the parent lives, it escalates:
    test_sigterm_calls_the_stop_callback_and_a_second_one_escalates.)"""
    out = tmp_path / "waiter.txt"
    starter = f"""
        import subprocess, sys, time
        w = subprocess.Popen([sys.executable, "-c", {textwrap.dedent(_WAITER)!r}],
                             stdout=open({str(out)!r}, "w"), stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, start_new_session=True)
        while "ready" not in open({str(out)!r}).read():  # it knows its parent: then go
            time.sleep(0.05)
        print(w.pid, flush=True)
    """
    r = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(starter)], capture_output=True, text=True, timeout=30
    )
    assert r.returncode == 0, r.stderr
    pid = int(r.stdout)  # its parent has exited
    try:
        for _ in range(3):
            os.kill(pid, signal.SIGTERM)
            time.sleep(0.2)
        time.sleep(0.5)
        said = out.read_text().splitlines()
        assert said[:3] == ["ready 1", "stop SIGTERM test-signals", "event SIGTERM"], said
        assert not any(line.startswith("repeat") for line in said), said
        os.kill(pid, 0)  # still there: no stop-now exit
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def test_signal_before_the_target_is_passed_on_when_it_is_set(processes):
    proc = _script(
        processes,
        """
        import signal, threading
        from drivers.host.signals import SignalThread
        st = SignalThread().start()
        print("ready", flush=True)
        st.event.wait(20)
        st.set_target(lambda sig: print("late", sig.name, flush=True))
        """,
    )
    assert _line(proc) == "ready"
    proc.send_signal(signal.SIGTERM)
    assert _line(proc) == "late SIGTERM"
    assert proc.wait(10) == 0


def test_without_escalation_a_second_signal_waits_for_close(processes):
    """Calibration's use: the first signal sets the event; a second one stays pending until the
    ``with`` ends, and then takes its usual effect (SIGTERM: the process ends there)."""
    code = """
        import signal, sys
        from drivers.host.signals import SignalThread
        with SignalThread(signals=(signal.SIGINT, signal.SIGTERM, signal.SIGHUP)) as st:
            print("ready", flush=True)
            st.event.wait(20)
            print("stopping", st.name, flush=True)
            sys.stdin.readline()
            print("closing", flush=True)
        print("not reached", flush=True)
    """
    proc = processes.start(
        [sys.executable, "-c", textwrap.dedent(code)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert _line(proc) == "ready"
    proc.send_signal(signal.SIGHUP)
    assert _line(proc) == "stopping SIGHUP"
    proc.send_signal(signal.SIGTERM)  # pending: blocked, and nobody waits for it now
    proc.stdin.write("\n")
    proc.stdin.flush()
    assert _line(proc) == "closing"
    assert proc.wait(10) == -signal.SIGTERM
    assert proc.stdout.read() == ""


def test_close_unblocks_the_signals_and_ends_the_thread():
    code = """
        import signal, threading
        from drivers.host.signals import SignalThread
        with SignalThread() as st:
            assert signal.SIGTERM in signal.pthread_sigmask(signal.SIG_BLOCK, [])
        assert signal.SIGTERM not in signal.pthread_sigmask(signal.SIG_BLOCK, [])
        assert not any(t.name == "stop-signals" for t in threading.enumerate())
        assert st.received == [] and not st.event.is_set()
        print("ok")
    """
    r = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=30
    )
    assert r.stdout.strip() == "ok", r.stderr


def test_loop_signal_waiter_requests_a_stop_then_raises_in_the_main_thread(processes):
    """rig.run.safety.SignalWaiter on the shared thread: the first SIGTERM reaches the
    supervisor's request_stop; a second raises SafetyStop in the main thread."""
    proc = _script(
        processes,
        """
        import time
        from rig.run.safety import SafetyStop, SignalWaiter
        w = SignalWaiter()

        class Sup:
            def request_stop(self, kind, what):
                print("request", kind, what, flush=True)

        w.attach(Sup())
        try:  # "ready" inside: the second signal may come as soon as it is printed
            print("ready", flush=True)
            for _ in range(600):  # the loop's short waits (bus.recv(timeout))
                time.sleep(0.05)
        except SafetyStop as exc:
            print("raised", exc.kind, exc.message, flush=True)
        """,
    )
    assert _line(proc) == "ready"
    proc.send_signal(signal.SIGTERM)
    assert _line(proc) == "request signal SIGTERM"
    proc.send_signal(signal.SIGTERM)
    assert _line(proc) == "raised signal SIGTERM received again: stopping now"
    assert proc.wait(10) == 0


# ---- real-time settings ----------------------------------------------------------------------


def test_apply_reports_not_permitted_without_raising(monkeypatch):
    def refuse(*_a):
        raise PermissionError(1, "Operation not permitted")

    class Libc:
        def mlockall(self, _flags):
            ctypes.set_errno(1)  # EPERM
            return -1

    monkeypatch.setattr(os, "sched_setscheduler", refuse, raising=False)
    monkeypatch.setattr(realtime, "_libc", Libc)
    for all_threads in (False, True):
        report = realtime.apply(priority=10, gc_freeze=False, all_threads=all_threads)
        assert report["affinity"] == "off" and report["gc_freeze"] == "off"
        assert report["sched_fifo"].startswith("not permitted: Operation not permitted")
        assert "CAP_SYS_NICE" in report["sched_fifo"]
        assert (
            report["mlockall"].startswith("not permitted") and "CAP_IPC_LOCK" in report["mlockall"]
        )
        realtime.restore(report)  # nothing to undo: no call
    assert list(report) == ["affinity", "sched_fifo", "mlockall", "gc_freeze"]
    assert realtime.set_fifo(0).startswith("not available: priority 0 outside")
    assert realtime.summary({"a": "ok", "b": "off"}) == "a: ok; b: off"


@pytest.mark.skipif(not LINUX, reason="Linux scheduling API")
@pytest.mark.realtime
def test_apply_gives_every_thread_the_priority_or_says_why_not():
    """In a child: SCHED_FIFO 1 and the CPU for every thread (one started before) when
    permitted, an honest report when not; restore() puts every thread back to SCHED_OTHER."""
    code = """
        import json, os, threading
        from drivers.host import realtime
        threading.Thread(target=threading.Event().wait, args=(10,), daemon=True).start()
        cpu = min(os.sched_getaffinity(0))
        report = realtime.apply(priority=1, cpus=[cpu], all_threads=True, gc_disable=False)
        fifo = {t: os.sched_getscheduler(t) for t in realtime.thread_ids()}
        cpus = [sorted(os.sched_getaffinity(t)) for t in realtime.thread_ids()]
        realtime.restore(report, all_threads=True)
        other = {t: os.sched_getscheduler(t) for t in realtime.thread_ids()}
        print(json.dumps({"report": report, "cpu": cpu, "fifo": list(fifo.values()),
                          "other": list(other.values()), "cpus": cpus}))
    """
    r = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=30
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    rep = out["report"]
    n = len(out["fifo"])
    assert rep["affinity"] == f"ok (cpus [{out['cpu']}] on {n}/{n} threads)"
    assert out["cpus"] == [[out["cpu"]]] * n
    assert rep["gc_freeze"].startswith("ok (frozen") and "collector on" in rep["gc_freeze"]
    assert rep["mlockall"].startswith(("ok", "not permitted"))
    assert len(out["fifo"]) >= 2
    if rep["sched_fifo"].startswith("ok"):
        n = len(out["fifo"])
        assert rep["sched_fifo"] == f"ok (SCHED_FIFO priority 1 on {n}/{n} threads)"
        assert set(out["fifo"]) == {os.SCHED_FIFO}
    else:
        assert rep["sched_fifo"].startswith("not permitted"), rep
    assert set(out["other"]) == {os.SCHED_OTHER}


def test_cpu_latency_is_held_while_the_file_is_open_and_released_on_restore(tmp_path):
    """The limit is written as the kernel reads it (a native int32) and held by the open file;
    restore() closes it (the kernel then drops the request); a missing device is reported."""
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    assert realtime.hold_cpu_latency(0, path=str(dev)) == "ok (0 us while the run lasts)"
    fd = realtime._cpu_latency_fd
    assert fd is not None and os.fstat(fd).st_ino == dev.stat().st_ino
    assert dev.read_bytes() == (0).to_bytes(4, sys.byteorder, signed=True)
    report = {"cpu_latency": "ok (0 us while the run lasts)"}
    realtime.restore(report)
    assert realtime._cpu_latency_fd is None
    with pytest.raises(OSError):
        os.fstat(fd)  # closed
    missing = str(tmp_path / "none")
    assert realtime.hold_cpu_latency(0, path=missing).startswith("not available: no ")
    assert realtime.hold_cpu_latency(-1, path=str(dev)).startswith("refused")
    assert "cpu_latency" not in realtime.apply(gc_freeze=False, sched_fifo=False, mlockall=False)


# ---- child processes -------------------------------------------------------------------------

_SHOW_CHILD = (
    "import os; mask = [l.split()[1] for l in open('/proc/self/status') "
    "if l.startswith('SigBlk')][0]; print(int(mask, 16), os.sched_getscheduler(0))"
)
_OPERATOR_STOP = sum(1 << (s - 1) for s in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP))


@pytest.mark.skipif(not LINUX, reason="/proc, pthread_sigmask in the child")
def test_child_mask_is_set_not_inherited_and_no_real_time_from_exec():
    """A child of a process whose sigwait thread blocks SIGINT/SIGTERM/SIGHUP gets them
    (mask empty), or the three blocked from exec on with block_signals; it starts at
    SCHED_OTHER whatever its parent runs at."""
    code = f"""
        import signal, subprocess, sys
        from drivers.host.processes import ManagedProcess
        from drivers.host.signals import SignalThread
        SignalThread(signals=(signal.SIGINT, signal.SIGTERM, signal.SIGHUP)).start()
        for block in (False, True):
            p = ManagedProcess("show", [sys.executable, "-c", {_SHOW_CHILD!r}], None,
                               block_signals=block, stdout=subprocess.PIPE, text=True)
            print(p.proc.stdout.read().strip(), flush=True)
            assert p.stop() == 0
    """
    r = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=30
    )
    assert r.returncode == 0, r.stderr
    free, blocked = (tuple(map(int, ln.split())) for ln in r.stdout.split("\n")[:2])
    assert free == (0, os.SCHED_OTHER)
    assert blocked == (_OPERATOR_STOP, os.SCHED_OTHER)


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
@pytest.mark.realtime
def test_a_child_starts_on_the_cpus_it_is_given_not_its_parents():
    """``rig run`` moves itself off the real-time CPUs before it starts the loop and the rig:
    inherited, that affinity put both children's start-up on the one CPU left. Given ``cpus``,
    the child runs on those; without, it inherits as before."""
    code = """
        import os, subprocess, sys
        from drivers.host.processes import ManagedProcess
        every = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {min(every)})
        shown = "import os; print(sorted(os.sched_getaffinity(0)))"
        for cpus in (every, None):
            p = ManagedProcess("show", [sys.executable, "-c", shown], None, cpus=cpus,
                               stdout=subprocess.PIPE, text=True)
            print(p.proc.stdout.read().strip(), flush=True)
            assert p.stop() == 0
    """
    r = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=30
    )
    assert r.returncode == 0, r.stderr
    given, inherited = r.stdout.split("\n")[:2]
    every = sorted(os.sched_getaffinity(0))
    assert json.loads(given) == every
    assert json.loads(inherited) == [min(every)]


def test_stop_kills_a_child_that_ignores_sigterm():
    code = (
        "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
        "print('up', flush=True); time.sleep(60)"
    )
    p = ManagedProcess("stubborn", [sys.executable, "-c", code], None, stdout=subprocess.PIPE)
    try:
        assert p.proc.stdout.readline().strip() == b"up"
        assert p.alive()
        assert p.stop(timeout_s=0.5) == -signal.SIGKILL
        assert not p.alive() and p.stop() == -signal.SIGKILL  # stopping again: no error
    finally:
        p.stop(0.5)


def test_calibration_starts_its_rig_like_rig_run():
    """The virtual rig calibration starts asks for its priority on the command line
    (``--rt-priority``, applied once it is on the bus), only when real time."""
    from calibration.session import RigConnection

    rt = RigConnection(mode="realtime").planned().virtual_hw_command()
    assert rt[rt.index("--rt-priority") + 1] == "40"
    assert "--rt-priority" not in RigConnection(mode="lockstep").planned().virtual_hw_command()


# ---- ports -----------------------------------------------------------------------------------


def test_free_tcp_port_can_be_bound():
    port = free_tcp_port()
    assert 0 < port < 65536
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", port))
        s.listen()
    host, _, p = free_tcp_endpoint().removeprefix("tcp/").rpartition(":")
    assert host == "127.0.0.1" and 0 < int(p) < 65536
