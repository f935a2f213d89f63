"""Studies beyond one machine (issue 14, part 4): the host-aware run lock."""

import json
import os
import socket
import subprocess
import sys
import threading
import time

import pytest

pytest.importorskip("uav_env")

from sb3_agdqn.experiments import build_specs, run_one
from sb3_agdqn.experiments.locks import (
    LOCK_FILE,
    Heartbeat,
    RunLocked,
    _move_aside,
    acquire_lock,
    lock_text,
    parse_holder,
    release_lock,
)

TINY = {"*": dict(learning_starts=50, buffer_size=800, batch_size=4, target_update_interval=100)}
STEPS = 500


def tiny_specs(seeds=(0, 1)):
    return build_specs("comparison", algos=["ddqn"], seeds=list(seeds), steps=STEPS, eval_freq=100, eval_episodes=2,
                       image_size=36, overrides=TINY, checkpoint_freq=100)


def write_lock(run_dir, text, age_s=0.0):
    run_dir.mkdir(parents=True, exist_ok=True)
    lock = run_dir / LOCK_FILE
    lock.write_text(text)
    then = time.time() - age_s
    os.utime(lock, (then, then))
    return lock


# ------------------------------------------------------------------------------------------------- lock
def test_a_fresh_lock_of_another_host_is_held(tmp_path):
    write_lock(tmp_path, "node-7.cluster:4242", age_s=30)
    with pytest.raises(RunLocked, match=r"process 4242 on host node-7\.cluster \(lock refreshed 30 s ago; "
                                         r"taken over once it has not been refreshed for 600 s\)"):
        acquire_lock(tmp_path)
    assert (tmp_path / LOCK_FILE).read_text() == "node-7.cluster:4242"


def test_a_stale_lock_of_another_host_is_taken_over(tmp_path):
    write_lock(tmp_path, "node-7.cluster:4242", age_s=601)
    lock = acquire_lock(tmp_path)
    assert lock.read_text() == lock_text() == f"{socket.gethostname()}:{os.getpid()}"
    release_lock(lock)
    write_lock(tmp_path, "node-7.cluster:4242", age_s=5)  # the timeout is configurable
    with pytest.raises(RunLocked):
        acquire_lock(tmp_path, timeout=10)
    assert acquire_lock(tmp_path, timeout=2).read_text() == lock_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == [LOCK_FILE]  # no temporary file left


def test_an_old_pid_only_lock_is_read_as_this_hosts(tmp_path):
    holder = parse_holder("1234\n", age_s=0.0)
    assert (holder.host, holder.pid, holder.on_this_host) == (socket.gethostname(), 1234, True)
    write_lock(tmp_path, str(os.getpid()), age_s=3600)  # a live pid of this host: held, however old
    with pytest.raises(RunLocked, match=f"being run by process {os.getpid()} on this host"):
        acquire_lock(tmp_path)
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    write_lock(tmp_path, str(child.pid))  # a dead pid of this host: stale at once
    assert acquire_lock(tmp_path).read_text() == lock_text()
    write_lock(tmp_path, f"{socket.gethostname()}:{child.pid}")  # the same in the new format
    assert acquire_lock(tmp_path).read_text() == lock_text()


def test_taking_over_a_stale_lock_leaves_a_lock_made_meanwhile(tmp_path):
    # Two processes found the same stale lock; the other one took it over first: ours must not remove its lock.
    lock = write_lock(tmp_path, "node-7.cluster:4242", age_s=601)
    seen = os.stat(lock)
    lock.unlink()
    write_lock(tmp_path, "node-8.cluster:99")
    _move_aside(lock, seen, "node-7.cluster:4242")
    assert lock.read_text() == "node-8.cluster:99"
    with pytest.raises(RunLocked, match=r"node-8\.cluster"):
        acquire_lock(tmp_path)


def test_the_heartbeat_refreshes_the_lock_and_notices_a_take_over(tmp_path):
    lock = acquire_lock(tmp_path)
    os.utime(lock, (time.time() - 500, time.time() - 500))
    heartbeat = Heartbeat(lock, interval=0.02).start()
    try:
        deadline = time.monotonic() + 10
        while time.time() - lock.stat().st_mtime > 100:
            assert time.monotonic() < deadline
            time.sleep(0.02)
        assert not heartbeat.lost
        lock.write_text("node-8.cluster:99")  # another host took it over (it saw no refresh for the timeout)
        while not heartbeat.lost:
            assert time.monotonic() < deadline
            time.sleep(0.02)
    finally:
        heartbeat.stop()
    release_lock(lock)  # not ours any more: left alone
    assert lock.read_text() == "node-8.cluster:99"


def test_a_run_whose_lock_is_taken_over_stops_without_writing(tmp_path):
    spec = tiny_specs(seeds=[0])[0]
    run_dir = tmp_path / spec.run_id
    pointer = run_dir / "checkpoint.json"

    def take_over() -> None:
        deadline = time.monotonic() + 60
        while not pointer.is_file() and time.monotonic() < deadline:
            time.sleep(0.01)
        (run_dir / LOCK_FILE).write_text("node-8.cluster:99")

    thief = threading.Thread(target=take_over)
    thief.start()
    try:
        with pytest.raises(RunLocked, match="its lock was taken over by another process"):
            run_one(spec, tmp_path, verbose=0, lock_timeout=0.5)  # a heartbeat every 0.05 s
    finally:
        thief.join()
    assert not (run_dir / "final.json").exists() and not (run_dir / "model.zip").exists()
    assert (run_dir / LOCK_FILE).read_text() == "node-8.cluster:99"  # the new holder's lock stays
    assert json.loads(pointer.read_text())["num_timesteps"] < STEPS
