"""The environment turns against a run: its parent is killed, it is sent SIGTERM, a worker is
killed, the disk fills up, the artifact folder is read-only (issue 18, item 2).

Each case runs ``softtrack`` in a subprocess, on the small beam, and checks that nothing is
lost (the previous artifacts keep their bytes), nothing is written afterwards, no worker is
left, no temporary file stays, and the message is one located line with the right exit.

A full disk and a read-only folder are real: a small tmpfs and a read-only bind mount in a
private mount namespace (``unshare -rm``, or ``unshare -m`` as root; skipped, saying why,
where neither is allowed), and, everywhere, a file-size limit (``RLIMIT_FSIZE``, the kernel's
EFBIG), which crashed the HDF5 writer the same way a full disk did.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BEAM = ROOT / "configs" / "beam.yaml"


def _softtrack(*args: str) -> list[str]:
    return [sys.executable, "-m", "softtrack_cli", *args]


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(".") or p.suffix == ".tmp")


def _snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    return {p.name: (p.stat().st_size, p.stat().st_mtime_ns) for p in folder.iterdir()}


def _children(pid: int) -> list[tuple[int, str]]:
    """The child processes of ``pid`` (from /proc), with their command lines."""
    kids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            kids.append((int(entry), cmdline))
    return kids


def _alive(pid: int) -> bool:
    """A process that runs (a zombie, ended but not yet reaped, does not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


def _start_parallel_run(out: Path, *extra: str) -> tuple[subprocess.Popen, list[int]]:
    """``softtrack run beam --jobs 2`` in its own session, stopped once reduce has written:
    bound and synth-observer then run in the two workers. Returns the parent and the pids
    of its workers."""
    out.mkdir(exist_ok=True)
    proc = subprocess.Popen(_softtrack("run", str(BEAM), "--out", str(out), "-q", "--jobs", "2", *extra),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.time() + 120
    while not (out / "reduced.h5").exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    assert proc.poll() is None, proc.communicate()
    workers = [pid for pid, cmd in _children(proc.pid) if "spawn_main" in cmd]
    assert workers, _children(proc.pid)
    return proc, workers


def _wait_gone(pids: list[int], timeout: float = 5.0) -> list[int]:
    deadline = time.time() + timeout
    while time.time() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.05)
    return [p for p in pids if _alive(p)]


pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc to find the workers")


def test_workers_die_with_a_killed_parent_and_write_nothing_after_it(tmp_path):
    """SIGKILL of ``softtrack run --jobs 2`` mid-run: its workers end with it, and no file of
    the artifact folder changes or appears afterwards."""
    out = tmp_path / "out"
    proc, workers = _start_parallel_run(out)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    try:
        assert _wait_gone(workers) == [], "workers outlived their killed parent"
    finally:
        for pid in workers:  # never leave them running, even when the test fails
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
    before = _snapshot(out)
    time.sleep(3.0)
    assert _snapshot(out) == before


def test_sigterm_stops_a_parallel_run_like_ctrl_c(tmp_path):
    """SIGTERM to the parent only (as systemd, a CI runner's timeout or ``kill`` send it): the
    running stages stop, write nothing, remove their temporary files; exit 143 and one
    message."""
    out = tmp_path / "out"
    proc, workers = _start_parallel_run(out)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    try:
        assert proc.returncode == 143, err
        assert _wait_gone(workers) == []
    finally:
        for pid in workers:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
    assert "terminated (signal 15)" in err and "Traceback" not in err, err
    assert err.count("error:") == 1, err
    assert _leftovers(out) == []
    assert not (out / "bound.h5").exists()
    before = _snapshot(out)
    time.sleep(1.0)
    assert _snapshot(out) == before


def test_sigterm_stops_a_sequential_run(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    proc = subprocess.Popen(_softtrack("run", str(BEAM), "--out", str(out), "-q", "--jobs", "1"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (out / "reduced.h5").exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert "terminated" in err and "Traceback" not in err, err
    assert _leftovers(out) == []


def test_a_killed_worker_is_one_located_message(tmp_path):
    """A worker killed under its stage (the OOM killer, a stray ``kill -9``): exit 1, the
    stages it took down named, no "BrokenProcessPool … bug"."""
    out = tmp_path / "out"
    proc, workers = _start_parallel_run(out)
    os.kill(workers[0], signal.SIGKILL)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, err
    assert "ended abruptly" in err and "bug" not in err and "Traceback" not in err, err
    assert _wait_gone(workers) == []


# --------------------------------------------------------------------------------------
# a full disk, a read-only folder
# --------------------------------------------------------------------------------------

def _with_file_size_limit(limit: int):
    def limit_writes() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # write() then fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return limit_writes


@pytest.fixture(scope="module")
def beam_mesh(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("beam") / "out"
    subprocess.run(_softtrack("run", str(BEAM), "--out", str(out), "-q", "--until", "assemble"), check=True)
    return out


def test_a_file_size_limit_is_one_message_and_keeps_the_previous_artifact(beam_mesh, tmp_path):
    """The HDF5 writer used to crash (SIGSEGV, dozens of h5py tracebacks, a temporary file
    left) when a write failed mid-file. Now: exit 1, one message, the old model.h5 intact."""
    out = tmp_path / "out"
    shutil.copytree(beam_mesh, out)
    before = (out / "model.h5").read_bytes()
    size = len(before)
    proc = subprocess.run(_softtrack("assemble", str(BEAM), "--out", str(out), "--force", "-q"),
                          capture_output=True, text=True, preexec_fn=_with_file_size_limit(size // 3))
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr and proc.stderr.count("error:") == 1, proc.stderr
    assert "model.h5: cannot write: the file-size limit" in proc.stderr
    assert (out / "model.h5").read_bytes() == before
    assert _leftovers(out) == []


_NAMESPACE_DRIVER = textwrap.dedent("""
    import json, os, shutil, subprocess, sys
    kind, folder, *commands = sys.argv[1:]
    if kind == "tmpfs":
        size_k = int(commands.pop(0))
        subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_k}k", "tmpfs", folder], check=True)
        src = commands.pop(0)
        for name in os.listdir(src):
            shutil.copy2(os.path.join(src, name), folder)
        free = shutil.disk_usage(folder).free
        with open(os.path.join(folder, "filler"), "wb") as f:  # leave 64 kB
            f.write(bytes(max(0, free - 65536)))
    else:
        subprocess.run(["mount", "--bind", folder, folder], check=True)
        subprocess.run(["mount", "-o", "remount,ro,bind", folder], check=True)
    results = []
    for command in commands:
        p = subprocess.run([sys.executable, "-m", "softtrack_cli", *json.loads(command)], capture_output=True, text=True)
        results.append({"rc": p.returncode, "stderr": p.stderr, "stdout": p.stdout})
    listing = {n: os.path.getsize(os.path.join(folder, n)) for n in os.listdir(folder)}
    digest = {n: __import__("hashlib").sha256(open(os.path.join(folder, n), "rb").read()).hexdigest()
              for n in listing if n.endswith(".h5")}
    print(json.dumps({"results": results, "listing": listing, "digest": digest}))
""")


def _namespace() -> list[str] | None:
    """A command prefix that runs a command in a private mount namespace where it may mount."""
    if shutil.which("unshare") is None or shutil.which("mount") is None:
        return None
    for prefix in (["unshare", "-rm"], ["unshare", "-m"]):
        probe = subprocess.run(prefix + ["sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt"], capture_output=True)
        if probe.returncode == 0:
            return prefix
    return None


NAMESPACE = _namespace()
needs_namespace = pytest.mark.skipif(NAMESPACE is None, reason="no private mount namespace here (unshare -rm and "
                                     "unshare -m are refused): the file-size-limit test covers a failed write")


def _in_namespace(kind: str, folder: Path, *args: str, commands: list[list[str]]) -> dict:
    proc = subprocess.run(NAMESPACE + [sys.executable, "-c", _NAMESPACE_DRIVER, kind, str(folder), *args,
                                       *[json.dumps(c) for c in commands]],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


@needs_namespace
def test_a_full_disk_is_one_message_and_keeps_the_previous_artifact(beam_mesh, tmp_path):
    """A 4 MB tmpfs with 64 kB left: ``assemble --force`` cannot write model.h5. Exit 1, one
    message with the folder's free space, the old model.h5 byte for byte, no temporary file."""
    import hashlib

    folder = tmp_path / "disk"
    folder.mkdir()
    report = _in_namespace("tmpfs", folder, "4096", str(beam_mesh),
                           commands=[["assemble", str(BEAM), "--out", str(folder), "--force", "-q"]])
    (result,) = report["results"]
    assert result["rc"] == 1, result["stderr"]
    assert "Traceback" not in result["stderr"] and result["stderr"].count("error:") == 1, result["stderr"]
    assert "model.h5: cannot write: no space left on the device" in result["stderr"]
    assert report["digest"]["model.h5"] == hashlib.sha256((beam_mesh / "model.h5").read_bytes()).hexdigest()
    assert sorted(report["listing"]) == sorted([*os.listdir(beam_mesh), "filler"])


@needs_namespace
def test_a_read_only_folder_refuses_writes_but_runs_what_is_up_to_date(beam_mesh, tmp_path):
    """On a read-only mount (root ignores permissions, not a read-only file system): a stage
    to compute is refused before it computes (exit 2, the folder named); a run whose stages
    are all up to date succeeds (it used to fail touching the files for make)."""
    folder = tmp_path / "ro"
    shutil.copytree(beam_mesh, folder)
    before = _snapshot(folder)
    report = _in_namespace("ro", folder, commands=[
        ["run", str(BEAM), "--out", str(folder), "--until", "assemble"],
        ["mesh", str(BEAM), "--out", str(folder), "--force"],
        ["reduce", str(BEAM), "--out", str(folder)],
        ["mesh", str(BEAM), "--out", str(folder / "sub")],
    ])
    up_to_date, forced, reduce, sub = report["results"]
    assert up_to_date["rc"] == 0 and up_to_date["stdout"].count("is up to date") == 2, up_to_date
    for result in (forced, reduce, sub):
        assert result["rc"] == 2, result["stderr"]
        assert "read-only file system" in result["stderr"] and "Traceback" not in result["stderr"], result["stderr"]
    assert _snapshot(folder) == before
