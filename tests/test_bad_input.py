"""Bad vehicle and scenario files fail naming the field; bad rotor commands never reach the state."""

import math
import textwrap

import pytest

from firmware_link.files import ConfigError
from sim.plant import InitialState, Plant
from sim.scenario import load_plant_scenario
from sim.vehicle import VEHICLE_DIR, load_vehicle


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def _paper_vehicle_text(**replace):
    text = (VEHICLE_DIR / "paper.toml").read_text()
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new)
    return text


@pytest.mark.parametrize(
    "old,new,field",
    [
        ("mass_kg = 0.74", "mass_kg = -0.74", "vehicle.mass_kg: must be > 0"),
        ("mass_kg = 0.74", "mass_kg = nan", "vehicle.mass_kg: must be finite"),
        ("mass_kg = 0.74", "", "vehicle.mass_kg: missing field"),
        ("inertia_kg_m2 = [2.24e-3, 2.98e-3, 4.80e-3]", "inertia_kg_m2 = [2.24e-3, -2.98e-3, 4.80e-3]",
         "vehicle.inertia_kg_m2[1]: must be > 0"),
        ("inertia_kg_m2 = [2.24e-3, 2.98e-3, 4.80e-3]", "inertia_kg_m2 = [2.24e-3, 2.98e-3]",
         "vehicle.inertia_kg_m2: must be a list of 3"),
        ('kind = "quadratic"', 'kind = "turbine"', "vehicle.actuator.kind: unknown value 'turbine'"),
        ("thrust_coefficient_n_per_rad2_s2 = 8.05e-6", "thrust_coefficient_n_per_rad2_s2 = inf",
         "vehicle.actuator.thrust_coefficient_n_per_rad2_s2: must be finite"),
        ("speed_max_rad_s = 1000.0", "speed_max_rad_s = 400.0", "cannot lift the weight"),
        ("rotor_spin = [1, 1, -1, -1]", "rotor_spin = [1, 1, 1, -1]", "vehicle.rotor_spin"),
    ],
)
def test_bad_vehicle_file_names_the_field(tmp_path, old, new, field):
    path = _write(tmp_path, "v.toml", _paper_vehicle_text(**{old: new}))
    with pytest.raises(ConfigError, match=field.replace("[", r"\[").replace("]", r"\]")):
        load_vehicle(path)


SCENARIO = """\
name = "s"
duration_s = 10.0
seed = 3
[plant]
model = "paper"
vehicle = "paper"
rate_hz = 1000.0
[sensors]
profile = "rtk"
[disturbances]
paper = true
"""


@pytest.mark.parametrize(
    "old,new,field",
    [
        ('model = "paper"', 'model = "quadcopter"', "scenario.plant.model: unknown value 'quadcopter'"),
        ("rate_hz = 1000.0", "rate_hz = nan", "scenario.plant.rate_hz: must be finite"),
        ("duration_s = 10.0", "duration_s = -1.0", "scenario.duration_s: must be > 0"),
        ('name = "s"', "", "scenario.name: missing field"),
        ('vehicle = "paper"', 'vehicle = "blimp"', "unknown vehicle 'blimp'"),
        ('profile = "rtk"', 'profile = "survey"', "unknown sensor profile 'survey'"),
        ("paper = true", '[[disturbances.fan]]\nshape = "step"\ndirection = [0, 0, 0]\nspeed_m_s = 2.0',
         r"scenario.disturbances.fan\[0\].direction: must not be the zero vector"),
        ("paper = true", '[[disturbances.fan]]\nshape = "puff"\ndirection = [1, 0, 0]\nspeed_m_s = 2.0',
         r"scenario.disturbances.fan\[0\].shape: unknown value 'puff'"),
    ],
)
def test_bad_scenario_file_names_the_field(tmp_path, old, new, field):
    assert old in SCENARIO
    path = _write(tmp_path, "s.toml", SCENARIO.replace(old, new))
    with pytest.raises(ConfigError, match=field):
        load_plant_scenario(path)


def test_good_scenario_loads(tmp_path):
    scenario = load_plant_scenario(_write(tmp_path, "s.toml", SCENARIO))
    plant = scenario.build_plant()
    assert plant.model == "paper" and plant.dt_s == 1e-3 and len(plant.disturbances.direct) == 1


def test_inline_vehicle_with_a_negative_mass_names_the_field(tmp_path):
    text = SCENARIO.replace('vehicle = "paper"\n', "") + "\n[plant.vehicle]\n" + _paper_vehicle_text(
        **{"mass_kg = 0.74": "mass_kg = -1.0"}
    ).replace("[actuator]", "[plant.vehicle.actuator]").replace("[aero]", "[plant.vehicle.aero]")
    with pytest.raises(ConfigError, match="plant.vehicle.mass_kg: must be > 0"):
        load_plant_scenario(_write(tmp_path, "s.toml", text))


FLIGHT_SCENARIO = SCENARIO + """\
[reference]
kind = "hover"
position_m = [0.0, 0.0, 1.0]
[verdict]
settle_band_m = 0.05
"""


@pytest.mark.parametrize(
    "kind, old, new, error",
    [
        ("vehicle", "mass_kg = 0.74", "mas_kg = 0.74",
         "vehicle.mass_kg: missing field (vehicle.mas_kg is there: a typo?)"),
        ("vehicle", "mass_kg = 0.74", "mass_kg = 0.74\ncolour = 'red'", "vehicle.colour: unknown key"),
        ("vehicle", "[aero]", "[areo]", "vehicle.areo: unknown key; did you mean 'aero'?"),
        ("scenario", "[disturbances]", "[disturbance]",
         "scenario.disturbance: unknown key; did you mean 'disturbances'?"),
        ("scenario", "rate_hz = 1000.0", "rate_hz = 1000.0\nrate_hzz = 500.0",
         "scenario.plant.rate_hzz: unknown key; did you mean 'rate_hz'?"),
        ("scenario", "paper = true", '[[disturbances.fan]]\nshape = "step"\ndirection = [1, 0, 0]\nspeed_ms = 2.0',
         "scenario.disturbances.fan[0].speed_m_s: missing field (scenario.disturbances.fan[0].speed_ms is there"),
        ("scenario", "position_m = [0.0, 0.0, 1.0]", "positon_m = [0.0, 0.0, 1.0]",
         "scenario.reference.positon_m: unknown key; did you mean 'position_m'?"),
        ("scenario", "settle_band_m = 0.05", "setle_band_m = 0.05",
         "scenario.verdict.setle_band_m: unknown key; did you mean 'settle_band_m'?"),
        ("scenario", 'profile = "rtk"', 'profile = "rtk"\n[sensors.gps]\ndelay_s = 0.2\ndelay = 0.1',
         "scenario.sensors.gps.delay: unknown key; did you mean 'delay_s'?"),
        ("sensors", "rate_hz", "rate_hzz", "sensors.imu.rate_hz: missing field (sensors.imu.rate_hzz is there"),
        ("sensors", "[baro]", "[barometer]", "sensors.baro: missing table (sensors.barometer is there: a typo?)"),
        ("sensors", "[gps]", "[gps]\nsatelites = 9", "sensors.gps.satelites: unknown key; did you mean 'satellites'?"),
    ],
)
def test_a_typo_in_any_key_is_an_error_naming_it_and_the_nearest_known_key(tmp_path, kind, old, new, error):
    """Every file kind refuses what no parser reads (a `[disturbance]` typo flew undisturbed, a
    `mas_kg` typo was dropped): the error names the key and the one it looks like."""
    from hil.scenario_file import load_scenario
    from sim.sensors import PROFILE_DIR, load_sensor_profile

    if kind == "vehicle":
        text, load = (VEHICLE_DIR / "paper.toml").read_text(), load_vehicle
    elif kind == "sensors":
        text, load = (PROFILE_DIR / "rtk.toml").read_text(), load_sensor_profile
    else:
        text, load = FLIGHT_SCENARIO, load_scenario
    assert old in text
    path = _write(tmp_path, f"{kind}.toml", text.replace(old, new, 1))
    load(_write(tmp_path, f"good-{kind}.toml", text))  # the file as it was loads
    with pytest.raises(ConfigError) as info:
        load(path)
    assert error in str(info.value)


def test_the_plant_command_refuses_a_typo_in_the_companions_part_of_the_scenario(tmp_path, capsys):
    """``ftfosmc plant`` flies only the plant's part of a scenario but validates the whole file, as
    ``fly`` would: a typo in ``[verdict]`` is refused before anything listens."""
    from hil.cli import main as cli

    path = _write(tmp_path, "s.toml", FLIGHT_SCENARIO.replace("settle_band_m", "setle_band_m"))
    assert cli(["plant", "--scenario", str(path), "--listen", "udpin:127.0.0.1:14599"]) == 2
    assert "scenario.verdict.setle_band_m: unknown key" in capsys.readouterr().err


def test_nan_and_out_of_range_rotor_commands_are_counted_and_never_reach_the_state():
    vehicle = load_vehicle("paper")
    h = vehicle.hover_level()
    init = InitialState(position_m=(0, 0, 5), actuator_levels=(h,) * 4)
    reference = Plant(vehicle, model="rigid-body", initial=init)
    plant = Plant(vehicle, model="rigid-body", initial=init)
    for k in range(200):
        reference.step((h,) * 4)
        bad = (h, math.nan, h, h) if k % 3 == 0 else (h, h, math.inf, h) if k % 3 == 1 else (h, h, h, -math.inf)
        plant.step((h,) * 4)
        plant.step(bad)  # rejected: the previous command is held
        reference.step((h,) * 4)
    assert plant.state == reference.state
    assert all(math.isfinite(v) for v in plant.state)
    assert plant.counters.rejected_non_finite == 200
    assert plant.counters.accepted == 200

    plant.step((2000.0, -5.0, h, h))
    assert plant.command == (1000.0, 0.0, h, h)
    assert plant.counters.clamped == 1
    with pytest.raises(ValueError, match="rotor command: expected 4 values"):
        plant.step((h, h, h))


def test_unknown_model_is_refused():
    with pytest.raises(ConfigError, match="model: unknown dynamics model 'euler-angles'"):
        Plant(load_vehicle("paper"), model="euler-angles")


# -- the command line: one line naming what was wrong, exit 2, before anything flies -------------


@pytest.mark.parametrize("argv, names", [
    (["sitl", "--rate", "0"], "--rate"), (["sitl", "--rate", "-250"], "--rate"), (["sitl", "--rate", "nan"], "--rate"),
    (["sitl", "--r", "5"], "--r"), (["simulate", "--no-figures", "--duration", "0"], "--duration"),
    (["plant", "--wait", "-1"], "--wait"), (["fly", "--connect", "bogus://x"], "--connect"),
    (["fly", "--connect", "udpout:127.0.0.1:99999"], "--connect"), (["plant", "--listen", "udpin:"], "--listen"),
    (["fly", "--connect", "tcp:127.0.0.1:1", "--scenario", "hover", "--no-rrd", "--json", "{tmp}/m.json"], "refused"),
    (["fly", "--connect", "/dev/ttyNOPE", "--scenario", "hover", "--no-rrd", "--json", "{tmp}/m.json"], "ttyNOPE"),
    (["simulate", "--no-figures", "--scenario", "hover", "--json", "/proc/nope/m.json"], "--json"),
    (["plant", "--listen", "udpin:127.0.0.1:14999", "--report", "/proc/nope/p.json"], "--report"),
    (["compare", "--out", "/proc/nope"], "--out"), (["simulate", "--no-figures", "--json", "{tmp}"], "--json"),
    (["replay", "{tmp}/missing.tlog"], "missing.tlog"), (["replay", "{tmp}/x.toml"], "no MAVLink frames"),
    (["fly", "--connect", "udpout:127.0.0.1:14999", "--key", "{tmp}/nokey", "--no-rrd", "--json", "{tmp}/m.json"],
     "--key"),
    (["plant", "--key", "{tmp}/x.toml"], "--key"), (["sitl", "--key", "{tmp}/open.key"], "readable by others"),
    (["sitl", "--key", "{tmp}/k", "--unsigned"], "--unsigned"), (["keygen", "{tmp}/x.toml"], "exists"),
    (["fly", "--autopilot", "ardupilot", "--mode", "rates", "--connect", "tcp:127.0.0.1:1", "--no-rrd", "--json",
      "{tmp}/m.json"], "--mode rates"),
])  # fmt: skip
@pytest.mark.flight
def test_bad_command_line_input_gets_one_line_and_exit_2(tmp_path, capsys, argv, names):
    """Each of these answered with a Python traceback (or, for replay of a TOML file, exit 0 and
    an empty recording; for an unwritable output, a failure only after the flight)."""
    from hil.cli import main

    (tmp_path / "x.toml").write_text("a = 1\n")
    (tmp_path / "open.key").write_bytes(bytes(32))
    (tmp_path / "open.key").chmod(0o644)
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and err, err
    assert "Traceback" not in "\n".join(err) and names in err[-1], err
    assert len([line for line in err if line.startswith("ftfosmc") and "warning:" not in line]) == 1


def test_viewer_without_a_display_is_one_line_and_exit_2_before_it_flies(tmp_path, capsys, monkeypatch):
    from hil.cli import main as cli

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setenv("FTFOSMC_RUNS_DIR", str(tmp_path / "runs"))
    assert cli(["simulate", "--no-figures", "--scenario", "hover", "--viewer"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ftfosmc: --viewer: no display here") and "--serve" in err[0]
    assert not (tmp_path / "runs").exists()  # nothing made, nothing flown
