"""The private PX4 runtime folder `Px4Process` lays out (a stand-in binary tree: no PX4 needed)."""

import os

import pytest

from arsquad.sim.vehicle import load_vehicle
from bridge.sitl.px4_airframe import airframe_text
from bridge.sitl.px4_process import Px4Process

RC_MAVLINK = """udp_offboard_port_remote=$((14540+px4_instance))
[ "$px4_instance" -gt 9 ] && udp_offboard_port_remote=14549 # use the same ports for more than 10 instances
mavlink start -x -u $udp_offboard_port_local -r 4000000 -f -m onboard -o $udp_offboard_port_remote
"""


@pytest.fixture
def px4_tree(tmp_path):
    """bin/px4 with one command link and px4-alias.sh, commands.txt, a read-only etc/."""
    root = tmp_path / "px4"
    (root / "bin").mkdir(parents=True)
    binary = root / "bin" / "px4"
    binary.write_text("#!/bin/sh\nsleep 30\n")
    binary.chmod(0o755)
    (root / "bin" / "px4-alias.sh").write_text("alias commander='px4-commander'\n")
    (root / "bin" / "px4-commander").symlink_to("px4")
    (root / "commands.txt").write_text("commander\nekf2\n")
    posix = root / "etc" / "init.d-posix"
    (posix / "airframes").mkdir(parents=True)
    (posix / "rcS").write_text("# rcS\n")
    (posix / "px4-rc.mavlink").write_text(RC_MAVLINK)
    (posix / "airframes" / "10016_none_iris").write_text("# iris\n")
    for p in [*root.joinpath("etc").rglob("*"), root / "etc"]:
        p.chmod(p.stat().st_mode & ~0o222)  # as ../shared: read-only
    yield binary
    for p in [root / "etc", *root.joinpath("etc").rglob("*")]:
        p.chmod(p.stat().st_mode | 0o200)


def test_the_runtime_folder_holds_links_a_writable_etc_and_the_airframe(px4_tree, monkeypatch):
    x500 = load_vehicle("x500")
    monkeypatch.setenv("PX4_SIMULATOR", "sihsim")  # inherited PX4_* settings must not leak in
    px4 = Px4Process(px4_tree, x500, instance=12, extra_params={"MIS_TAKEOFF_ALT": 5}, speed_factor=4)
    root = px4.lay_out()
    try:
        assert os.path.realpath(root / "bin" / "px4") == str(px4_tree)
        assert {p.name for p in (root / "bin").iterdir()} == {"px4", "px4-alias.sh", "px4-commander", "px4-ekf2"}
        assert os.readlink(root / "bin" / "px4-ekf2") == "px4"
        airframe = root / "etc" / "init.d-posix" / "airframes" / "22101_arsquad_x500"
        assert px4.airframe_path == airframe and "10016_none_iris" in os.listdir(airframe.parent)
        assert airframe.read_text() == airframe_text(x500, px4.source or "arsquad/configs/vehicles/x500.yaml")
        rc = (root / "etc" / "init.d-posix" / "px4-rc.mavlink").read_text()
        assert "14549" not in rc and "udp_offboard_port_remote=$((14540+px4_instance))" in rc
        env = px4.environment()
        assert env["PX4_SYS_AUTOSTART"] == "22101" and env["PX4_PARAM_MIS_TAKEOFF_ALT"] == "5"
        assert env["PX4_PARAM_SDLOG_MODE"] == "-1"  # no logs: they would go with the folder
        assert env["PX4_SIM_SPEED_FACTOR"] == "4" and "PX4_SIMULATOR" not in env
        assert px4.api_port == 14552
    finally:
        px4.stop()
    assert not root.exists()


def test_start_and_stop_by_pid_keeping_the_logs(px4_tree, tmp_path):
    px4 = Px4Process(px4_tree, load_vehicle("x500"), instance=250, keep_logs=tmp_path / "kept")
    assert "PX4_PARAM_SDLOG_MODE" not in px4.environment()  # logging as PX4's rcS sets it
    px4.start()
    pid = px4.pid
    assert px4.alive() and (px4.root / "work").is_dir()
    (px4.root / "work" / "log" / "2026-01-01").mkdir(parents=True)
    (px4.root / "work" / "log" / "2026-01-01" / "00_00_01.ulg").write_bytes(b"ULog")
    assert px4.stop() == -15  # SIGTERM
    assert not os.path.exists(f"/proc/{pid}") and px4.root is None
    assert (tmp_path / "kept" / "log" / "2026-01-01" / "00_00_01.ulg").read_bytes() == b"ULog"
    assert (tmp_path / "kept" / "px4.log").is_file()


def test_a_binary_without_its_etc_is_refused(tmp_path):
    binary = tmp_path / "bin" / "px4"
    binary.parent.mkdir()
    binary.write_text("#!/bin/sh\n")
    binary.chmod(0o755)
    with pytest.raises(ValueError, match="no etc/init.d-posix/rcS"):
        Px4Process(binary, load_vehicle("x500"), instance=1)
