"""pneuseal sweep --backend ray on a real multi-node Ray cluster, with faults.

One machine hosts the cluster (``ray.cluster_utils.Cluster``): a head with no CPUs, so every
task runs on one of two 1-CPU worker nodes. Each fault must leave runs.csv equal, byte for
byte, to the local backend's: a worker process killed mid-task (Ray reruns the task), the
driver killed (``--resume`` on the same cluster finishes the sweep), a worker node removed
mid-sweep (Ray reruns its task on the other node). One cluster serves the three tests (it
takes most of their time to start); the node removal comes last, as it leaves one node.
"""

import json
import signal
import textwrap
import threading
import time

import psutil  # a dependency of Ray
import pytest
import ray  # noqa: F401  the [ray] extra, installed by scripts/test.sh: missing is a failure, not a skip
from test_sweep import kill_sweep_after_rows

from pneuseal_mj.cli import main
from pneuseal_mj.sweep import execute as sweep

pytestmark = pytest.mark.slow

SPEC = """
[base]
duration = 0.3
settle_time = 0.1
[grid]
beta_bar = [250.0, 400.0]
[perturb]
samples = 3
seed = 11
"sea.air_mass_front_kg" = { relative = 0.1 }
"""


def text(path):
    return path.read_bytes().decode()


@pytest.fixture(scope="module")
def cluster():
    from ray.cluster_utils import Cluster

    # Ray's node start installs its own SIGTERM handler and shutdown leaves it; a later sweep
    # test in this process checks that a sweep restores the handler it found
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    # A node is declared dead after 3 missed health checks 0.5 s apart (Ray's default: 5 x 3 s,
    # which would make the node-removal test wait 15 s for nothing).
    c = Cluster(
        initialize_head=True,
        head_node_args={
            "num_cpus": 0,
            "include_dashboard": False,
            "_system_config": {
                "health_check_initial_delay_ms": 0,
                "health_check_period_ms": 500,
                "health_check_failure_threshold": 3,
            },
        },
    )
    try:
        nodes = [c.add_node(num_cpus=1) for _ in range(2)]
        c.wait_for_nodes()
        yield c, nodes
    finally:
        c.shutdown()
        for s, handler in handlers.items():
            signal.signal(s, handler)


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    """The spec and the local backend's runs.csv."""
    d = tmp_path_factory.mktemp("local")
    spec = d / "spec.toml"
    spec.write_text(textwrap.dedent(SPEC))
    assert main(["sweep", str(spec), "--out", str(d / "out"), "--no-figures"]) == 0
    return spec, text(d / "out" / "runs.csv")


def chunk_tasks(node):
    """The worker processes of ``node`` running a sweep chunk (Ray titles them ray::_chunk_task)."""
    raylet = psutil.Process(node.all_processes["raylet"][0].process.pid)
    found = []
    for proc in raylet.children(recursive=True):
        try:
            if "_chunk_task" in " ".join(proc.cmdline()):
                found.append(proc)
        except psutil.Error:
            pass
    return found


def when_running(nodes, action, timeout_s=120):
    """Start a thread that calls ``action(node, process)`` once, as soon as a chunk task runs on
    one of ``nodes``; returns the list it appends the victim's pid to."""
    done = []

    def watch():
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and not done:
            for node in nodes:
                procs = chunk_tasks(node)
                if procs:
                    done.append(procs[0].pid)
                    action(node, procs[0])
                    return
            time.sleep(0.05)

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    return done, thread


def ray_sweep(spec, out, address, *extra):
    return main(
        [
            "sweep",
            str(spec),
            "--out",
            str(out),
            "--backend",
            "ray",
            "--address",
            address,
            "--chunk-size",
            "1",
            "--no-figures",
            *extra,
        ]
    )


def test_a_worker_killed_mid_task_is_rerun(cluster, local, tmp_path):
    c, nodes = cluster
    spec, expected = local
    killed, thread = when_running(nodes, lambda node, proc: proc.send_signal(signal.SIGKILL))
    assert ray_sweep(spec, tmp_path / "out", c.address) == 0
    thread.join(timeout=5)
    assert killed, "no chunk task was seen running"
    assert (
        not psutil.pid_exists(killed[0])
        or psutil.Process(killed[0]).status() == psutil.STATUS_ZOMBIE
    )
    assert text(tmp_path / "out" / "runs.csv") == expected


def test_the_driver_killed_then_resume_on_the_same_cluster(cluster, local, tmp_path):
    c, _ = cluster
    spec, expected = local
    out = tmp_path / "out"
    # one chunk's rows on disk, then the driver is killed
    kill_sweep_after_rows(
        spec,
        out,
        1,
        "--backend",
        "ray",
        "--address",
        c.address,
        "--chunk-size",
        "1",
        "--no-figures",
        wait_s=30,
    )
    info = json.loads((out / "sweep.json").read_text())
    assert info["status"] == "running" and 1 <= info["runs_written"] < 6  # no finally ran
    assert ray_sweep(spec, out, c.address, "--resume") == 0
    assert text(out / "runs.csv") == expected
    assert json.loads((out / "sweep.json").read_text())["status"] == "completed"


def test_a_worker_node_removed_mid_sweep(cluster, local, tmp_path):
    c, nodes = cluster
    spec, expected = local
    removed, thread = when_running(
        nodes[1:], lambda node, proc: c.remove_node(node, allow_graceful=False)
    )
    assert ray_sweep(spec, tmp_path / "out", c.address) == 0
    thread.join(timeout=30)
    assert removed, "no chunk task was seen running on the second node"
    assert nodes[1] not in c.worker_nodes
    assert text(tmp_path / "out" / "runs.csv") == expected
    assert sweep.RAY_TASK_RETRIES >= 1
