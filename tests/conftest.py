"""How the suite shares out under pytest-xdist (`tools/test.sh` runs it with `-n 4 --dist
loadgroup`; tests/README.md). Outside xdist these marks change nothing.

Groups (each runs on one worker, one test at a time, beside the other workers):
- "realtime": tests whose assertions hold only if their processes keep up with the wall clock
  (real PX4 / ArduCopter flights at the speed-ups tuned for this 2-core machine, MAVSDK's 2 s
  connect, the pilot's real-time flight and lockstep resend count, the flood's and the PINGs'
  bounds, the MAVSDK-PX4 parity health check): never two of them at once.
- "cpu": the longest CPU-bound tests, with no clock in their assertions (numba compiles from an
  empty cache, the package install and its first evaluation, the Ray cluster's training runs,
  the SB3 baselines, ARS on the linear-quadratic problem, the CLI's train-eval-plot round):
  never two at once, so one of the two cores stays for the realtime test.
- any other module with a module-scoped fixture: its own group, so the fixture is built once.
"""

from __future__ import annotations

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
    "tests/pilot/test_fly.py::",
)
CPU = (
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
        elif item.nodeid.startswith(CPU):
            item.add_marker(pytest.mark.xdist_group("cpu"))
        elif _module_scoped(item):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))
