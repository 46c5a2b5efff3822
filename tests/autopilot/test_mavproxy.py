"""Conformance against MAVProxy, a real ground station: started non-interactively on the
vehicle's link, it detects the PX4 vehicle, fetches the whole parameter list (decoding PX4's
bytewise INT32 values) and saves it."""

from __future__ import annotations

from conftest import free_ports, run_mavproxy, subprocess_vehicle


def test_mavproxy_fetches_the_parameter_list(tmp_path):
    port = free_ports(1)
    with subprocess_vehicle("--mavlink", f"udpout:127.0.0.1:{port}", "--param", "COM_OBL_RC_ACT=3", "--param", "MIS_TAKEOFF_ALT=4.5"):
        from bridge.autopilot.params import ParamStore, default_specs
        from arsquad.sim.vehicle import load_vehicle

        n_params = len(ParamStore(default_specs(load_vehicle("x500"))))
        out = run_mavproxy(port, tmp_path, "param", timeout_s=30.0)
    assert "Detected vehicle 1:1" in out, out
    assert f"Received {n_params} parameters" in out, out
    saved = {}
    for row in (tmp_path / "mav.parm").read_text().splitlines():
        name, value = row.split()[:2]
        saved[name] = float(value)
    assert len(saved) == n_params
    assert saved["COM_OBL_RC_ACT"] == 3  # INT32, decoded bytewise as PX4 sends it
    assert saved["MIS_TAKEOFF_ALT"] == 4.5 and saved["BAT1_N_CELLS"] == 4 and saved["SIM_LOCKSTEP"] == 0
    assert saved["MC_ROLLRATE_P"] == 25.0  # the x500's rate gains, from its vehicle file
