"""`kust run` stops cleanly: SIGINT, two SIGINTs 0.3 s apart and SIGTERM each stop every process of the
run within a few seconds, the recording is finished, and the exit code is 130 or 143. The run's processes
(the launcher's descendants) are listed before and after: nothing is left behind."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest

from swarmproc import KustRun, alive, descendants, write_profile


@pytest.mark.parametrize("signals, code", [((signal.SIGINT,), 130), ((signal.SIGINT, signal.SIGINT), 130),
                                           ((signal.SIGTERM,), 143)], ids=["sigint", "sigint-twice", "sigterm"])
def test_a_signal_stops_every_process_of_the_run(tmp_path, signals, code):
    prof = write_profile(tmp_path / "p.toml", stride=2, tof_step=1.0)  # ~10 s of work: the signal comes mid-run
    run = KustRun(["--profile", str(prof), "--out", str(tmp_path / "out")], cwd=tmp_path)
    try:
        assert run.wait_line(lambda l: l.startswith("stage 1: ") and "tasks done" in l), run.output
        before = descendants(run.proc.pid)
        assert len(before) >= 5, before  # coordinator, recorder (+ its writer), 2 screeners
        t0 = time.monotonic()
        for k, sig in enumerate(signals):
            if k:
                time.sleep(0.3)  # the second Ctrl-C of an impatient user, while the first is being handled
            run.proc.send_signal(sig)
        rc = run.wait(20)
        took = time.monotonic() - t0
        assert rc == code, run.output
        assert took < 10, took
        assert alive(before) == set(), "left behind: " + str(alive(before))
        assert f"interrupted by {signal.Signals(signals[0]).name}" in run.output
    finally:
        run.kill_everything()
    rep = subprocess.run([sys.executable, "-m", "kust", "inspect", "--json", str(tmp_path / "out" / "run.mcap")],
                         capture_output=True, text=True, timeout=60)
    assert rep.returncode == 0, rep.stderr
    rep = json.loads(rep.stdout)
    assert not rep["truncated"], rep  # the recorder finished its file
