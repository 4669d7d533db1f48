"""The sun in the twin's world: its position against pvlib's NREL SPA, the site's north, its
light through shades and the structure, the scenario table and its errors, the window examples."""

from __future__ import annotations

import datetime as dt
import math
import subprocess

import numpy as np
import pandas as pd
import pvlib
import pytest

from conftest import ROOT, VMCBRAID
from vmcbraid.model import ConfigError
from vmcbraid.model.geometry import Placement
from vmcbraid.twin.engine import Twin
from vmcbraid.twin.scenario import load_scenario, parse_scenario
from vmcbraid.twin.sun import Sun, direct_factor, direction_from
from vmcbraid.twin.world import Environment, Shade, World

PLACES = [  # latitude, longitude, utc offset
    (48.21, 16.37, 1.0),  # Vienna
    (-33.87, 151.21, 10.0),  # Sydney
    (64.15, -21.94, 0.0),  # Reykjavik
    (1.35, 103.82, 8.0),  # Singapore
    (40.71, -74.01, -5.0),  # New York
]
DATES = [dt.date(2024, 3, 20), dt.date(2024, 6, 21), dt.date(2025, 9, 23), dt.date(2025, 12, 21)]


def test_sun_position_agrees_with_pvlib_within_half_a_degree():
    worst = 0.0
    for lat, lon, off in PLACES:
        for date in DATES:
            sun = Sun(lat, lon, date, time=6.0, utc_offset=off, speed=1.0)
            times = [sun.moment(h * 3600.0) for h in range(0, 13)]
            ref = pvlib.solarposition.get_solarposition(pd.DatetimeIndex(times), lat, lon)
            for t, (_, row) in zip(range(0, 13), ref.iterrows()):
                elev, az = sun.position(t * 3600.0)
                if row["apparent_elevation"] < 1.0:
                    continue  # near and below the horizon refraction models differ; the twin gives no light there
                d_el = abs(elev - row["apparent_elevation"])
                d_az = abs((az - row["azimuth"] + 180.0) % 360.0 - 180.0) * math.cos(math.radians(elev))
                worst = max(worst, d_el, d_az)
                assert d_el < 0.5 and d_az < 0.5, (lat, lon, date, t, elev, az, row.to_dict())
    assert worst > 0.0


def test_north_turns_the_site_and_noon_sun_in_vienna_stands_south():
    sun = Sun(48.21, 16.37, dt.date(2024, 6, 21), time=12.93, utc_offset=2.0)  # about solar noon (12:56 CEST)
    elev, az = sun.position(0.0)
    assert 64.0 < elev < 66.0 and abs(az - 180.0) < 5.0
    south_ahead = direction_from(elev, az, north_deg=180.0)  # north behind the experimenter: +y is south
    assert south_ahead[1] > 0.4 and abs(south_ahead[0]) < 0.05 and south_ahead[2] > 0.89
    north_ahead = direction_from(elev, az, north_deg=0.0)
    assert north_ahead[1] < -0.4
    east = direction_from(0.0, 90.0, north_deg=0.0)
    np.testing.assert_allclose(east, [1.0, 0.0, 0.0], atol=1e-12)  # east is to the right when north is ahead


def test_air_mass_dims_a_low_sun_and_nothing_shines_below_the_horizon():
    assert direct_factor(90.0) == pytest.approx(1.0)
    assert 0.4 < direct_factor(10.0) < direct_factor(30.0) < direct_factor(60.0) < 1.0
    assert direct_factor(-1.0) == 0.0


def _world(t_hours: float, shade: bool = False, leaf_turn: float = 0.0) -> World:
    sun = Sun(48.21, 16.37, dt.date(2024, 6, 21), time=t_hours, utc_offset=2.0, intensity=1.0, diffuse=0.0)
    env = Environment(sun=sun)
    if shade:
        d = sun.direction(0.0)
        env = env.with_shade(
            Shade("board", tuple((np.array([0.0, 0.0, 0.8]) + 0.6 * d).tolist()), tuple(d.tolist()), (1.5, 1.5))
        )
    w = World(env, self_shading=True, clock=lambda: 0.0)
    w.place(Placement("RPN1", "L0", turn=leaf_turn))
    return w


def test_the_sun_lights_the_leaves_a_shade_in_its_way_darkens_them_and_night_is_dark():
    day = _world(13.1).light("RPN1")
    assert day.max() > 0.5
    shaded = _world(13.1, shade=True).light("RPN1")
    assert shaded.max() < 0.02
    night = _world(1.0).light("RPN1")
    assert night.max() == 0.0


def test_the_world_follows_the_sun_as_the_clock_runs():
    now = [0.0]
    sun = Sun(48.21, 16.37, dt.date(2024, 6, 21), time=6.0, utc_offset=2.0, speed=600.0)
    w = World(Environment(sun=sun), clock=lambda: now[0])
    w.place(Placement("RPN1", "L0", turn=90.0))
    first = w.light("RPN1").copy()
    assert w.sun_time() == 0.0
    now[0] = 50.0  # 500 min later on the sun's clock: from 06:00 to 14:20
    later = w.light("RPN1")
    assert w.sun_time() == pytest.approx(50.0 // sun.step() * sun.step())
    assert not np.allclose(first, later)


SUN_SCENARIO = """
format = "vmcbraid.scenario"
version = 1
duration = 600.0
[environment.sun]
latitude = 48.21
longitude = 16.37
date = {date}
time = "06:00"
end_time = "18:00"
[[module]]
id = "RPN1"
"""


def test_the_sun_table_is_read_and_a_bad_value_is_one_error_naming_the_key_and_line(tmp_path):
    sc = parse_scenario(SUN_SCENARIO.format(date="2024-06-21"), "s.toml")
    sun = sc.environment.sun
    assert sun is not None and sun.date == dt.date(2024, 6, 21) and sun.utc_offset == 1.0
    assert sun.speed == pytest.approx(12 * 3600 / 600.0) and sun.time == 6.0
    sc = parse_scenario(SUN_SCENARIO.format(date='"2024-12-21"'), "s.toml")
    assert sc.environment.sun.date == dt.date(2024, 12, 21)
    bad = [
        (
            SUN_SCENARIO.format(date="2024-06-21").replace("latitude = 48.21", "latitude = 95"),
            "environment.sun.latitude",
            6,
        ),
        (SUN_SCENARIO.format(date='"June"'), "environment.sun.date", 8),
        (
            SUN_SCENARIO.format(date="2024-06-21").replace('end_time = "18:00"', 'end_time = "05:00"'),
            "environment.sun.end_time",
            10,
        ),
        (SUN_SCENARIO.format(date="2024-06-21").replace('time = "06:00"', 'time = "25:00"'), "environment.sun.time", 9),
        (SUN_SCENARIO.format(date="2024-06-21").replace("longitude", "longtitude"), "environment.sun.longtitude", 7),
    ]
    for text, key, line in bad:
        with pytest.raises(ConfigError) as e:
            parse_scenario(text, "s.toml")
        assert e.value.key == key and e.value.line == line, (key, str(e.value))
    f = tmp_path / "bad-sun.toml"
    f.write_text(bad[0][0], encoding="utf-8")
    p = subprocess.run([*VMCBRAID, "twin", "run", str(f)], capture_output=True, text=True)
    assert p.returncode == 2 and p.stderr.startswith("vmcbraid: error: ") and "environment.sun.latitude" in p.stderr
    assert "Traceback" not in p.stderr


@pytest.mark.slow
@pytest.mark.parametrize("name", ["window-summer", "window-winter"])
def test_the_window_examples_run_and_grow_towards_the_light(name):
    sc = load_scenario(ROOT / "examples" / "scenarios" / f"{name}.toml")
    twin = Twin(sc)
    twin.run()
    twin.close()
    assert len(twin.grown) >= 2
    # the first module is braided onto leaf 2, the one turned towards the window
    assert twin.grown[0][2] == "RPN1-2"
    # the sun has moved across the sky during the run
    sun = sc.environment.sun
    assert sun.position(0.0)[1] < 120.0 and sun.position(sc.duration)[1] > 230.0
