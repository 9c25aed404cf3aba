"""Locks on run, import and cache folders: a second writer is refused (or waits), a killed holder leaves none."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from followme_core.data.track_import import import_tracks
from followme_core.errors import OptionError
from followme_core.locks import folder_lock, lock_path

HOLD = "import sys, time\nfrom followme_core.locks import folder_lock\nwith folder_lock(sys.argv[1], 'train'):\n    print('held', flush=True)\n    time.sleep(60)\n"

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="flock is POSIX")


def hold_in_another_process(folder):
    process = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True)
    assert process.stdout.readline().strip() == "held"
    return process


def test_a_second_writer_is_refused_and_a_killed_holder_leaves_no_lock(tmp_path):
    folder = tmp_path / "run"
    holder = hold_in_another_process(folder)
    try:
        with pytest.raises(OptionError, match=rf"run: in use by another followme process \(pid {holder.pid}, train\)"):
            with folder_lock(folder, "train"):
                pass
        with pytest.raises(OptionError, match="in use by another followme process"):
            import_tracks("tracks", tmp_path, folder)
    finally:
        os.kill(holder.pid, signal.SIGKILL)
        holder.wait()
    assert lock_path(folder).exists()
    with folder_lock(folder, "train"):  # the kernel released the killed process's lock
        assert lock_path(folder).read_text() == f"{os.getpid()}\n"
    assert not lock_path(folder).exists()


def test_waiting_for_a_lock_gets_it_once_released(tmp_path, capsys):
    holder = hold_in_another_process(tmp_path / "entry")
    started = time.perf_counter()
    subprocess.Popen(["sh", "-c", f"sleep 0.5; kill {holder.pid}"])
    with folder_lock(tmp_path / "entry", "building windows", wait=True):
        assert time.perf_counter() - started >= 0.4
    holder.wait()
    assert f"waiting for process {holder.pid}" in capsys.readouterr().err


def test_staging_folders_of_killed_imports_are_removed(tmp_path):
    src = tmp_path / "t.csv"
    src.write_text("track_id,frame,x,y,lead_id\n0,0,1.0,2.0,\n")
    (tmp_path / "t.json").write_text('{"unit": "ft", "frame_rate": 10}')
    stale = tmp_path / ".out.importing-999999"
    stale.mkdir()
    (stale / "half.csv").write_text("x")
    import_tracks("tracks", src, tmp_path / "out")
    assert not stale.exists() and (tmp_path / "out" / "t.csv").exists()


def test_train_into_a_folder_another_process_writes_is_refused(tmp_path):
    from click.testing import CliRunner

    from followme_cli.main import cli

    holder = hold_in_another_process(tmp_path / "run")
    try:
        args = ["train", "--predictor", "kalman", "--dataset", "synthetic", "--horizon", "3s", "--out", str(tmp_path / "run")]
        result = CliRunner().invoke(cli, args)
    finally:
        os.kill(holder.pid, signal.SIGKILL)
        holder.wait()
    assert result.exit_code == 1 and f"in use by another followme process (pid {holder.pid}, train)" in result.stderr
    assert not (tmp_path / "run" / "run.json").exists()
