"""A run that fails to start leaves no run directory, and says why in one line that names what
it could not reach (issue 13, "Failed starts leave junk")."""

from __future__ import annotations

import socket

import pytest
from loop_fakes import RigRun
from typer.testing import CliRunner

from drivers.backends.carrier import free_udp_multicast_config
from rig.cli import app


def _invoke(*args: str):
    return CliRunner().invoke(app, ["run", *map(str, args)])


def test_an_unknown_backend_is_refused_before_a_run_directory_is_made(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = _invoke("--backend", "nosuch", "--duration", "1", "--no-telemetry")
    assert r.exit_code == 2, r.output
    assert "'nosuch' is not an installed I/O backend" in r.output and "sim" in r.output
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())
    r = _invoke("--backend", "nosuch", "--out", tmp_path / "given")
    assert r.exit_code == 2 and not (tmp_path / "given").exists()


def test_a_missing_calibration_file_is_refused_before_a_run_directory_is_made(
    tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    r = _invoke("--backend", "sim", "--mode", "lockstep", "--calibration", "missing.toml")
    assert r.exit_code == 2, r.output
    assert "missing.toml" in r.output and "not found" in r.output
    assert not (tmp_path / "runs").exists()
    r = _invoke("--backend", "sim", "--calibration", "missing.toml", "--out", tmp_path / "a/b")
    assert r.exit_code == 2 and not (tmp_path / "a").exists()


def _no_rig(tmp_path, *extra: str) -> RigRun:
    """``rig run --connect`` to a udp_multicast group nobody serves (a 1 s timing probe, tried
    for 1 s)."""
    free = free_udp_multicast_config()
    return RigRun(
        ["--connect", "--can-channel", free["channel"], "--can-port", str(free["port"]),
         "--duration", "1", "--no-telemetry", "--quiet", "--set",
         "backend.options={open_timeout_s=1.0}", "--set", "backend.startup_timeout_s=1",
         *extra],
        cwd=tmp_path,
    ), free  # fmt: skip


@pytest.mark.slow
def test_a_run_whose_loop_never_starts_leaves_no_run_directory(processes, tmp_path):
    run, free = _no_rig(tmp_path)
    processes.add(run)
    assert run.wait(60) == 1, run.text()
    text = run.text()
    assert "run failed to start" in text
    # the message names the bus it listened on, not "unknown"
    where = f"udp_multicast channel {free['channel']} port {free['port']}"
    assert f"no rig on {where}" in text and "on unknown" not in text
    assert text.count("no rig on") == 1  # said once, by the stop line (not again at the end)
    assert "Is a rig running" in text  # not a hint about authentication: nothing answered
    assert "removed (the run did not start)" in text
    runs = tmp_path / "runs"
    assert not runs.exists() or not any(runs.iterdir()), list(runs.iterdir())
    assert "run directory:" not in text and "None" not in text  # no summary of nothing


@pytest.mark.slow
def test_a_virtual_rig_that_exits_at_start_up_is_the_reason_given(processes, tmp_path):
    """The rig this run starts cannot open its bus (socketcan: no such device here) and exits
    with code 2 before the first sample; the loop, stopped by rig run, said "stopped (signal):
    SIGTERM received", as if someone had pressed Ctrl-C. The stop now says the rig exited."""
    run = RigRun(
        ["--can-interface", "socketcan", "--can-channel", "vcan-none", "--duration", "1",
         "--no-telemetry", "--quiet"],
        cwd=tmp_path,
    )  # fmt: skip
    processes.add(run)
    assert run.wait(90) == 1, run.text()
    said = " ".join(run.text().split())
    assert "stopped (exception): start-up failed: the virtual rig exited (code 2)" in said, said
    assert "SIGTERM" not in said and "run failed to start (exception, above)" in said
    assert "cannot open the can bus" in said  # the rig's own error, from its log
    runs = tmp_path / "runs"
    assert not runs.exists() or not any(runs.iterdir()), list(runs.iterdir())


@pytest.mark.slow
def test_a_failed_start_into_an_old_directory_keeps_what_was_there(processes, tmp_path):
    out = tmp_path / "old"
    out.mkdir()
    (out / "notes.txt").write_text("kept")
    run, _ = _no_rig(tmp_path, "--out", str(out), "--overwrite")
    processes.add(run)
    assert run.wait(60) == 1, run.text()
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"], run.text()
    assert "removed what the run wrote" in run.text()


@pytest.fixture
def taken_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    try:
        yield s.getsockname()[1]
    finally:
        s.close()


def test_a_taken_telemetry_port_is_said_in_one_line_without_rust_paths(taken_port):
    from rig.run.experiment import ExperimentConfig
    from rig.run.record import record_layout
    from rig.run.telemetry import TelemetryPublisher

    said: list[str] = []
    pub = TelemetryPublisher(
        record_layout(ExperimentConfig()), endpoint=f"tcp/127.0.0.1:{taken_port}", warn=said.append
    )
    try:
        assert pub.start() is False
    finally:
        pub.close()
    assert len(said) == 1 and "\n" not in said[0], said
    assert said[0].startswith(f"telemetry off: tcp/127.0.0.1:{taken_port} is in use"), said
    assert ".rs" not in said[0] and ".cargo" not in said[0] and "[" not in said[0], said


@pytest.mark.slow
def test_rig_run_goes_on_when_its_telemetry_port_is_taken(processes, tmp_path, taken_port):
    run = RigRun(
        ["--backend", "sim", "--mode", "lockstep", "--duration", "0.2", "--no-figures",
         "--quiet", "--telemetry-endpoint", f"tcp/127.0.0.1:{taken_port}",
         "--out", str(tmp_path / "run")],
    )  # fmt: skip
    processes.add(run)
    assert run.wait(60) == 0, run.text()
    text = run.text()
    said = [ln for ln in run.lines if "telemetry off" in ln]
    assert len(said) == 1, text  # one line on stderr (a pipe: not wrapped)
    assert f"telemetry off: tcp/127.0.0.1:{taken_port} is in use by another program" in said[0]
    assert said[0].rstrip().endswith("--no-telemetry)"), said
    assert ".rs:" not in text and ".cargo" not in text
