"""Shared fixtures: repository paths, the paper configuration, and ROS 2 isolation.

Every ROS test gets its own ROS_DOMAIN_ID, localhost-only discovery and a private ROS_LOG_DIR/ROS_HOME,
both in this process (for in-process nodes) and in the environment handed to subprocesses.
"""

from __future__ import annotations

import itertools
import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = REPO_ROOT / "config"
PAPER_CONFIG = CONFIG_DIR / "paper.yaml"

_domain_counter = itertools.count()


def allocate_domain_id() -> int:
    """A domain id that differs between tests of this run and, likely, between runs.

    Drawn from 1..100, or from ``QUADPEND_TEST_DOMAINS=LO-HI`` (inclusive, within 0..232) so that test
    sessions running side by side on one machine can be given disjoint ranges.
    """
    low, high = 1, 100
    spec = os.environ.get("QUADPEND_TEST_DOMAINS")
    if spec:
        low, high = (int(part) for part in spec.split("-"))
    return low + (os.getpid() * 7 + next(_domain_counter)) % (high - low + 1)


@pytest.fixture(scope="session", autouse=True)
def compiled_plant() -> None:
    """Compile the plant's numba kernels (or load them from their cache) once, before any test starts
    a node: a node process then loads machine code instead of compiling inside its first tick."""
    from quadpend_sim.physics import kernels

    kernels.compile_all()


@pytest.fixture
def ros_domain(tmp_path, monkeypatch) -> int:
    """Isolate this test's ROS 2 traffic and logs; returns the domain id (also set in os.environ)."""
    domain = allocate_domain_id()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
    monkeypatch.setenv("ROS_LOG_DIR", str(tmp_path / "ros_log"))
    monkeypatch.setenv("ROS_HOME", str(tmp_path / "ros_home"))
    return domain


@pytest.fixture
def ros_env(ros_domain) -> dict:
    """Environment for subprocesses of this test (inherits the isolation of ``ros_domain``)."""
    return dict(os.environ)


@pytest.fixture(scope="session")
def paper_config_path() -> Path:
    return PAPER_CONFIG
