"""`swarmplan model link` and `swarmplan scenario ...` through the real CLI entry point."""

import json

import pytest

from api.cli import main

LINK_KEYS = {
    "horizontal_m", "altitude_m", "distance_m", "elevation_deg", "p_los", "path_loss_db", "rx_power_w",
    "snr_db", "rate_bps", "min_rate_bps", "meets_min_rate", "max_altitude_m", "inputs",
}  # fmt: skip
INPUT_KEYS = {
    "carrier_hz", "a", "b", "eta_los_db", "eta_nlos_db", "tx_power_w", "noise_w", "bandwidth_hz",
    "min_snr_db", "uav_max_tx_power_w",
}  # fmt: skip


def test_model_link_json(capsys):
    assert main(["model", "link", "--horizontal-m", "100", "--altitude-m", "100", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == LINK_KEYS and set(out["inputs"]) == INPUT_KEYS
    assert out["elevation_deg"] == pytest.approx(45.0)
    assert out["inputs"]["noise_w"] == pytest.approx(1e-14)
    assert out["meets_min_rate"] is True


def test_model_link_environment_changes_constants(capsys):
    main(
        [
            "model",
            "link",
            "--horizontal-m",
            "200",
            "--altitude-m",
            "50",
            "--environment",
            "high-rise",
            "--json",
        ]
    )
    out = json.loads(capsys.readouterr().out)
    assert (out["inputs"]["a"], out["inputs"]["b"]) == (27.23, 0.08)


def test_model_link_bad_input_is_one_line(capsys):
    assert main(["model", "link", "--horizontal-m", "-5", "--altitude-m", "100"]) == 2
    err = capsys.readouterr().err
    assert "--horizontal-m" in err and "Traceback" not in err


def test_scenario_show_and_validate(tmp_path, capsys):
    assert main(["scenario", "show", "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["grid"] == {"rows": 5, "cols": 5} and len(shown["strategic"]) == 3
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "grid: {rows: 3, cols: 3}\nstrategic: [{cell: [3, 0], demand: 0}]\nuav: {count: 0}\n"
    )
    assert main(["scenario", "validate", str(bad)]) == 1
    err = capsys.readouterr().err
    assert "strategic.0.demand" in err and "uav.count" in err
    good = tmp_path / "good.yaml"
    good.write_text(
        "grid: {rows: 3, cols: 3}\nstrategic: [{cell: [2, 0], demand: 2}]\nuav: {count: 2, max_count: 4}\n"
    )
    assert main(["scenario", "validate", str(good)]) == 0


def _cli_error(*argv: str, timeout_s: float = 120.0) -> str:
    """Run the real ``swarmplan`` command; it must fail with one line on stderr, no traceback.
    A subprocess with a timeout: the old ``emulate --vehicles 0`` ran until Ctrl-C."""
    import subprocess
    import sys
    from pathlib import Path

    exe = Path(sys.executable).with_name("swarmplan")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "api.cli"]
    p = subprocess.run(cmd + list(argv), capture_output=True, text=True, timeout=timeout_s)
    assert p.returncode != 0, p.stderr
    assert "Traceback" not in p.stderr + p.stdout
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("swarmplan: error: "), p.stderr
    return lines[0]


def test_emulate_rejects_out_of_range_flags():
    # issue 13: `emulate --vehicles 0` ran "0 vehicles (sysid 1..0)"
    line = _cli_error("emulate", "--vehicles", "0")
    assert "--vehicles" in line and "1..255" in line
    line = _cli_error(
        "emulate",
        "--vehicles",
        "2",
        "--speedup",
        "-1",
        "--telemetry-hz",
        "0",
        "--seed",
        "-3",
        "--gcs-port",
        "70000",
        "--base-port",
        "65535",
        "--estimator-ready-s",
        "-1",
    )
    for flag in (
        "--speedup",
        "--telemetry-hz",
        "--seed",
        "--gcs-port",
        "--base-port",
        "--estimator-ready-s",
    ):
        assert flag in line, flag
