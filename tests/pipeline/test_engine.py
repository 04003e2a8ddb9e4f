"""The Ray engine: the local cluster listens on loopback only, a killed worker's task is retried, a cluster is joined by address."""

import ipaddress
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from pipeline.batch import process_source
from pipeline.engine import TaskFailed, run_tasks

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "data" / "sample-recording"
RAY = Path(sys.executable).with_name("ray")


def _descendants(pid: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    out, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            out.add(child)
            todo.append(child)
    return out


def _listening(pids: set[int]) -> list[str]:
    """The addresses the processes listen on (TCP, IPv4 and IPv6), from /proc: each socket's inode and /proc/net/tcp*."""
    inodes = set()
    for pid in pids:
        try:
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                target = os.readlink(fd)
                if target.startswith("socket:["):
                    inodes.add(target[8:-1])
        except OSError:
            continue
    out = []
    for table, family in (("tcp", socket.AF_INET), ("tcp6", socket.AF_INET6)):
        for line in Path(f"/proc/net/{table}").read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A" and fields[9] in inodes:  # state LISTEN
                raw = bytes.fromhex(fields[1].split(":")[0])
                # the kernel writes each 32-bit word in host (little-endian) order
                packed = b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4))
                out.append(socket.inet_ntop(family, packed))
    return out


def _is_loopback(address: str) -> bool:
    ip = ipaddress.ip_address(address)
    return ip.is_loopback or (ip.version == 6 and ip.ipv4_mapped is not None and ip.ipv4_mapped.is_loopback)


def test_the_local_cluster_listens_on_loopback_only(ray_cluster):
    assert "127.0.0.1" in ray_cluster
    addresses = _listening(_descendants(os.getpid()) | {os.getpid()})
    assert len(addresses) >= 3  # GCS, raylet, object manager at least
    assert all(_is_loopback(a) for a in addresses), addresses


def _run_killing_the_first_worker_seen_running(retries: int):
    """``process_source`` on the sample as a task, its worker killed (SIGKILL) as soon as it runs; (result, killed pid)."""
    killed = []

    def kill():
        deadline = time.monotonic() + 120
        while not killed and time.monotonic() < deadline:
            for pid in _descendants(os.getpid()):
                try:
                    title = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0]
                except OSError:
                    continue
                if title == b"ray::process_source":
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
                    return
            time.sleep(0.005)

    killer = threading.Thread(target=kill)
    killer.start()
    results = {}
    run_tasks(process_source, [(str(SAMPLE), ())], results.__setitem__, retries=retries, progress=False)
    killer.join()
    assert killed, "no worker was seen running the task"
    return results[0]


def test_a_killed_worker_is_retried_and_the_result_is_the_local_one(ray_cluster):
    result = _run_killing_the_first_worker_seen_running(retries=2)
    assert not isinstance(result, TaskFailed), result
    assert result.files["poses.csv"] == process_source(str(SAMPLE)).files["poses.csv"]


def test_a_worker_killed_more_often_than_the_retries_is_a_failure(ray_cluster):
    result = _run_killing_the_first_worker_seen_running(retries=0)
    assert isinstance(result, TaskFailed) and "WorkerCrashedError" in str(result)


def test_a_task_that_raises_is_a_failure_and_not_retried(ray_cluster):
    results = {}
    run_tasks(process_source, [(str(SAMPLE / "nowhere"), ())], results.__setitem__, retries=2, progress=False)
    assert isinstance(results[0], TaskFailed) and "no such file or folder" in str(results[0])


@pytest.mark.slow
def test_a_cluster_is_joined_by_address_with_the_project_shipped(ray_cluster, tmp_path, run_cli):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"} | {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}  # a loopback head
    head = subprocess.Popen([str(RAY), "start", "--head", "--block", "--node-ip-address", "127.0.0.1", "--port", str(port),
                             "--num-cpus", "2", "--include-dashboard", "false", "--disable-usage-stats"],
                            cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        # a driver in its own process (this one already has its local cluster), joining by RAY_ADDRESS, started outside
        # the project's folder (Ray puts the driver's working directory on the workers' path): where workers import pipeline
        probe = ("import importlib.util; from pipeline.engine import connect, run_tasks\n"
                 "with connect() as c:\n"
                 "    got = {}; run_tasks(importlib.util.find_spec, [('pipeline',)], got.__setitem__, progress=False)\n"
                 "    print(c); print(got[0].origin)\n")
        deadline = time.monotonic() + 120
        while True:
            done = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env | {"RAY_ADDRESS": f"127.0.0.1:{port}"},
                                  capture_output=True, text=True, timeout=300)
            if done.returncode == 0 or time.monotonic() > deadline:
                break
            time.sleep(1)  # the head is still starting
        assert done.returncode == 0, done.stderr
        description, origin = done.stdout.strip().splitlines()[-2:]
        assert f"head 127.0.0.1:{port}" in description
        assert "runtime_resources" in origin and not origin.startswith(str(ROOT)), origin
        # a sweep run on the joined cluster equals the same sweep on the local one
        scenario = tmp_path / "short.toml"
        scenario.write_text((ROOT / "data/scenarios/paper-experiment.toml").read_text().replace("duration_s = 20.0", "duration_s = 1.0"))
        argv = ["-m", "pipeline", "sweep", str(scenario), "--samples", "3", "--modes", "detach,avoid", "--quiet",
                "--vary", "objects.b.end_center_um=box([-1500,-1500,-1000],[1500,1500,1000])"]
        joined = subprocess.run([sys.executable, *argv, "--out", str(tmp_path / "joined"), "--address", f"127.0.0.1:{port}"],
                                cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
        assert joined.returncode == 0, joined.stderr
        assert f"head 127.0.0.1:{port}" in joined.stdout
        code, _, err = run_cli(*argv[2:], "--out", tmp_path / "local")  # this session's local cluster
        assert code == 0, err
        assert (tmp_path / "joined" / "runs.csv").read_bytes() == (tmp_path / "local" / "runs.csv").read_bytes()
    finally:
        head.send_signal(signal.SIGTERM)
        head.wait(timeout=60)


@pytest.mark.parametrize("address, message", [
    ("127.0.0.1:1", "no Ray head answers there"),
    ("nonsense", "expected HOST:PORT"),
    ("ray://127.0.0.1:10001", "Ray Client addresses are not supported"),
])
def test_a_wrong_address_is_refused_at_once(run_cli, tmp_path, address, message):
    code, _, err = run_cli("batch", SAMPLE, "--out", tmp_path / "out", "--address", address)
    assert code == 2 and message in err and "Traceback" not in err
