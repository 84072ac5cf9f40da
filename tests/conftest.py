"""Shared fixtures: repository paths, the paper configuration, installed executables, ROS 2 isolation.

Every ROS test gets its own ROS_DOMAIN_ID, localhost-only discovery and a private ROS_LOG_DIR/ROS_HOME,
both in this process (for in-process nodes) and in the environment handed to subprocesses.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import itertools
import os
import re
from pathlib import Path

import pytest
import yaml

REPO_ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = REPO_ROOT / "config"
PAPER_CONFIG = CONFIG_DIR / "paper.yaml"
INSTALL_DIR = REPO_ROOT / "ros2_ws" / "install"


def installed_executable(package: str, name: str) -> str:
    """Path of a node executable in this worktree's colcon install (where ``ros2 run`` looks)."""
    return str(INSTALL_DIR / package / "lib" / package / name)


@functools.cache
def _paper_document() -> dict:
    return yaml.safe_load(PAPER_CONFIG.read_text(encoding="utf-8"))


def paper_yaml() -> dict:
    """config/paper.yaml as plain YAML (a fresh copy: callers may change it)."""
    return copy.deepcopy(_paper_document())


def paper_section(node: str) -> dict:
    """The ``ros__parameters`` of one section of config/paper.yaml (``/**`` for the shared keys; a node's
    section is keyed ``/**/<node>``, which matches it in any namespace)."""
    document = paper_yaml()
    return document[node if node in document else f"/**/{node}"]["ros__parameters"]


@pytest.fixture(scope="module")
def params():
    """The paper's vehicle (Tables 1-2): ``VehicleParams`` from the shared ``vehicle`` keys."""
    from quadpend_sim.settings.schema import VehicleParams

    return VehicleParams(**paper_section("/**")["vehicle"])

_domain_counter = itertools.count()


def allocate_domain_id() -> int:
    """A domain id that differs between consecutive tests of this run and, likely, between runs.

    Drawn from 1..100, or from ``QUADPEND_TEST_DOMAINS=LO-HI`` (inclusive, within 0..232) so that test
    sessions running side by side on one machine can be given disjoint ranges. Not above 101 by default: the
    DDS ports of higher ids fall in Linux's ephemeral port range, where another socket may hold them. A whole
    session uses about 106 ids, so its last few tests take the ids of its first ones again, in order, minutes
    after those tests stopped their processes.
    """
    low, high = 1, 100
    spec = os.environ.get("QUADPEND_TEST_DOMAINS")
    if spec:
        low, high = (int(part) for part in spec.split("-"))
    return low + (os.getpid() * 7 + next(_domain_counter)) % (high - low + 1)


# m1 != m2 and L1 != L2: with the paper's m1 = m2, L1 = L2 a term with m1 and m2 (or L1 and L2) swapped
# computes the same number, so the physics and linearisation tests run on this vehicle too
ASYMMETRIC_PENDULUM = {"mass1_kg": 0.2, "mass2_kg": 0.5, "link1_length_m": 0.6, "link2_length_m": 0.45}


@pytest.fixture(scope="module", params=["paper", "asymmetric"])
def vehicle(request, params):
    """The paper's vehicle, then one with an asymmetric pendulum (:data:`ASYMMETRIC_PENDULUM`)."""
    return params if request.param == "paper" else params.replace(**ASYMMETRIC_PENDULUM)
@pytest.fixture(scope="session", autouse=True)
def compiled_plant() -> None:
    """Ready the plant's kernels once, before any test starts a node. With the JIT build (no compiled
    extension) that compiles them into numba's cache, so a node process loads machine code instead of compiling
    inside its first tick."""
    from quadpend_sim.physics import kernels

    kernels.compile_all()


SHM_DIR = Path("/dev/shm")


def _shm_files_in_use() -> set[str]:
    """Names of the files in /dev/shm that a live process has mapped or open."""
    names = set()
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            for line in (proc / "maps").read_text().splitlines():
                if "/dev/shm/" in line:
                    names.add(line.rsplit("/", 1)[1].removesuffix(" (deleted)"))
            for fd in (proc / "fd").iterdir():
                target = os.readlink(fd)
                if target.startswith("/dev/shm/"):
                    names.add(target.rsplit("/", 1)[1])
        except OSError:  # the process ended meanwhile, or is not ours to read
            continue
    return names


_FASTDDS_PORT_FILE = re.compile(r"(?:sem\.)?fastdds_port(\d+)(?:_el|_sl|_mutex)?")


def clear_stale_shm_ports() -> int:
    """Remove the Fast DDS shared-memory port files that no live process uses; returns how many.

    A port's files are named by its number, and the numbers repeat: the participants' ports follow the domain id
    (7400 + 250 domain + offset, as the UDP ports), and participants of every domain also open ports numbered from
    7000 (as /dev/shm shows here). So a test reuses the ports of an earlier test's processes. Tests SIGKILL nodes on
    purpose, and a process killed while it held a port's interprocess mutex (``sem.fastdds_port<N>_mutex``, a named
    semaphore) leaves it taken for the next participant on that port to wait on; with the files gone, that
    participant creates the port afresh.
    """
    if not SHM_DIR.is_dir():
        return 0
    stale = [(path, match.group(1)) for path in SHM_DIR.iterdir()
             if (match := _FASTDDS_PORT_FILE.fullmatch(path.name))]
    if not stale:
        return 0
    ports_in_use = {match.group(1) for name in _shm_files_in_use()
                    if (match := _FASTDDS_PORT_FILE.fullmatch(name))}
    removed = 0
    for path, port in stale:
        if port not in ports_in_use:
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
                removed += 1
    return removed


@pytest.fixture
def ros_domain(tmp_path, monkeypatch) -> int:
    """Isolate this test's ROS 2 traffic and logs; returns the domain id (also set in os.environ)."""
    clear_stale_shm_ports()
    domain = allocate_domain_id()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
    monkeypatch.setenv("ROS_LOG_DIR", str(tmp_path / "ros_log"))
    monkeypatch.setenv("ROS_HOME", str(tmp_path / "ros_home"))
    return domain


@pytest.fixture
def context(ros_domain):
    """An rclpy Context of this test's private domain, shut down afterwards."""
    rclpy = pytest.importorskip("rclpy")
    from rclpy.signals import SignalHandlerOptions

    ctx = rclpy.Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    yield ctx
    ctx.try_shutdown()


@pytest.fixture
def ros_env(ros_domain) -> dict:
    """Environment for subprocesses of this test (inherits the isolation of ``ros_domain``)."""
    return dict(os.environ)


@pytest.fixture(scope="session")
def paper_config_path() -> Path:
    return PAPER_CONFIG
