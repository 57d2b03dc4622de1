"""What a replay says when the sky or the clock leave it nothing to estimate: every estimate a
FAULT beyond the filter's TLE table, and a truth whose times the estimates never reach."""

from __future__ import annotations

from helpers import run_hil

from hil.resources import FLIGHT_FILTER, LEO_IGRF_SCENARIO


def test_a_replay_beyond_the_tle_table_says_its_estimates_are_faults_and_a_truth_out_of_reach(tmp_path):
    capture = tmp_path / "sky.log"
    done = run_hil(
        "emulate", "-i", "virtual", "-d", "60", "-s", str(LEO_IGRF_SCENARIO), "--record", str(capture)
    )
    assert done.rc == 0, done.err
    sky_filter = tmp_path / "sky.toml"  # the flight filter on that scenario's model
    sky_filter.write_text(
        FLIGHT_FILTER.read_text().replace(
            'scenario = "../scenarios/seed.toml"', f'scenario = "{LEO_IGRF_SCENARIO}"'
        )
    )
    filter_args = ("-f", str(sky_filter), "--rerun", "none", "--clock", "bus")
    # 8 days on: past the filter's 7-day SGP4 table, so no state is valid and no row is written
    far = run_hil(
        "replay", str(capture), *filter_args, "--mission-start", "700000", "-o", str(tmp_path / "far")
    )
    assert far.rc == 2, far.out + far.err  # no estimate at all (docs/cli.md, exit statuses)
    assert "no estimate at all: 600 estimates published, every one a FAULT: no valid state" in far.err
    # 20,000 s on: estimates, but none where the truth (0-60 s) is
    off = run_hil(
        "replay", str(capture), *filter_args, "--mission-start", "20000", "-o", str(tmp_path / "off")
    )
    assert off.rc == 2, off.out + off.err
    assert off.err.strip().splitlines()[-1] == (
        f"hil replay: error: {capture}.truth.csv: the truth covers mission time 0–60 s, "
        "the estimates 20000–20060 s (0 % of them): no metrics "
        "(this capture's truth? the clock or the mission start?)"
    )
