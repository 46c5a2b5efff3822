"""How the suite shares out under pytest-xdist (`tools/test.sh` runs it with `-n 4 --dist
loadgroup`; tests/README.md). Outside xdist none of this changes anything.

- "realtime" (an xdist group: one worker, one test at a time): tests whose assertions hold only
  if their processes keep up with the wall clock (real PX4 / ArduCopter flights at the speed-ups
  tuned for this 2-core machine, MAVSDK's 2 s connect, the pilot's real-time flight and its
  lockstep resend count, the flood's and the PINGs' bounds, the MAVSDK-PX4 parity health check).
- "cpu-heavy" (no group): the longest CPU-bound tests, with no clock in their assertions (numba
  compiles from an empty cache, the package install and its first evaluation, the Ray cluster's
  training runs, the SB3 baselines, ARS on the linear-quadratic problem, the CLI's
  train-eval-plot round). A file lock shared by the workers keeps the two apart: a cpu-heavy
  test never runs beside a realtime one (several cpu-heavy ones may run together), so the
  realtime test has the machine but for the light tests. The realtime test waits at a gate that
  also stops new cpu-heavy tests, so it is not starved.
- any other module with a module-scoped fixture: its own group, so the fixture is built once.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import tempfile
from pathlib import Path

import pytest

# nodeids, or their start
REALTIME = (
    "tests/pilot/test_real_autopilots.py::",
    "tests/sitl/test_ardupilot_real.py::",
    "tests/sitl/test_px4_real.py::",
    "tests/sitl/test_px4_lockstep.py::test_the_verb_serves_a_px4_that_connects_and_paces_at_speed",
    "tests/autopilot/test_mavsdk_px4_parity.py::",
    "tests/autopilot/test_mavsdk.py::",
    "tests/autopilot/test_bad_input.py::test_flood_a_flying_vehicle",
    "tests/autopilot/test_link_emulation.py::test_sim_with_link_loss_and_delay_measured_by_a_client",
    # test_fly: no resend on a clean lockstep link, the 4.8-5.2 s real-time flight, the 3 s
    # detection of a killed vehicle (the lossy lockstep flights and the geofence trip have no clock)
    "tests/pilot/test_fly.py::test_lockstep_flight_reproduces_the_pure_sim_rollout[lossless]",
    "tests/pilot/test_fly.py::test_real_time_flight_meets_the_task_criterion_and_lands",
    "tests/pilot/test_fly.py::test_link_loss_mid_flight_is_detected_within_3_s",
)
CPU_HEAVY = (
    "tests/sim/test_kernel_cache.py::",
    "tests/test_install.py::",
    "tests/ars/test_ray.py::",
    "tests/ars/test_steps.py::test_ars_reaches_the_riccati_optimal_cost",
    "tests/baselines/test_baselines.py::",
    "tests/test_cli.py::test_train_eval_plot_round",
)


def _module_scoped(item: pytest.Item) -> bool:
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    return any(d.scope == "module" for defs in info.name2fixturedefs.values() for d in defs)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("xdist_group") is not None:
            continue  # a test's own group wins
        if item.nodeid.startswith(REALTIME):
            item.add_marker(pytest.mark.xdist_group("realtime"))
        elif _module_scoped(item):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))


LOCKS_ENV = "ARSQUAD_TEST_LOCKS"  # the folder of the run's lock files, made by xdist's controller


def pytest_configure(config: pytest.Config) -> None:
    """xdist's controller (before it starts the workers, who inherit the variable) makes the
    run's lock folder."""
    if not hasattr(config, "workerinput") and config.getoption("numprocesses", None):
        os.environ[LOCKS_ENV] = tempfile.mkdtemp(prefix="arsquad-tests-")


def pytest_unconfigure(config: pytest.Config) -> None:
    if not hasattr(config, "workerinput") and os.environ.get(LOCKS_ENV):
        shutil.rmtree(os.environ.pop(LOCKS_ENV), ignore_errors=True)


@contextlib.contextmanager
def _machine_lock(exclusive: bool):
    """Under xdist: the run's lock, exclusive (a realtime test) or shared (a cpu-heavy one),
    taken through a gate so that a waiting exclusive holder stops new shared ones. flock locks
    go with their process, so a worker that dies holds nothing."""
    folder = os.environ.get(LOCKS_ENV)
    if not folder or not os.environ.get("PYTEST_XDIST_WORKER"):
        yield
        return
    with open(Path(folder) / "gate", "a") as gate, open(Path(folder) / "lock", "a") as lock:
        fcntl.flock(gate, fcntl.LOCK_EX)
        try:
            fcntl.flock(lock, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        finally:
            fcntl.flock(gate, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem):
    """Set-up, call and teardown of a realtime or cpu-heavy test under the machine lock."""
    if item.nodeid.startswith(REALTIME):
        kind = True
    elif item.nodeid.startswith(CPU_HEAVY):
        kind = False
    else:
        kind = None
    if kind is None:
        yield
        return
    with _machine_lock(exclusive=kind):
        yield
