"""A filter file's document as TOML with a comment on each section and key, saying what it
means and in which unit (``hil filter new``): the file a team then reads and edits."""

from __future__ import annotations

from typing import Any

import tomlkit

SECTION_NOTES = {
    "model": "the filter's model of the spacecraft and its sky",
    "orbit": "a TLE propagated by SGP4 from model.epoch_utc, or Kepler elements at mission time 0",
    "field": "the geomagnetic field model: axial or tilted dipole, or the IGRF-14 to `degree`",
    "torques": "the external torques in the filter's dynamics",
    "spacecraft": "the body",
    "gyro": "the gyro board as calibrated: ω_gyro = A⁻¹ ω_B + α(T) + b_g + noise, board axes",
    "mag": "the magnetometer as calibrated: m = M⁻¹ B_B + x0 + b_m + noise, board axes",
    "estimate": "the states the filter adds to the study's six (attitude, rate)",
    "noise": "process noise densities; `hil tune` tunes them",
    "init": "the cold start: attitude hypotheses about the first field, and their selection",
    "service": "the live service: publishing, gates, clock, bus profile",
}
KEY_NOTES = {
    "model.epoch_utc": "ISO 8601 UTC of mission time 0 (the Earth's rotation, IGRF date, TLE)",
    "model.circular_orbit": "true: the study's circular ORB rate ω0 = sqrt(μ/a³)",
    "model.max_step_s": "RK4 step of the prediction, s",
    "orbit.tle": "the TLE's two lines",
    "orbit.j2": "J2 in the Kepler propagation",
    "orbit.semi_major_axis_km": "km",
    "orbit.inclination_deg": "degrees; raan, perigee and anomaly too",
    "spacecraft.inertia_kg_m2": "kg m², body axes",
    "gyro.misalignment": "A, 3×3",
    "gyro.alpha_ref_temp_degc": "T_ref, °C",
    "gyro.alpha_coeffs_rad_s": "α(T) = Σ_k c_k (T − T_ref)^k, rad/s per °C^k, row k",
    "gyro.noise_rad_s": "1-σ per sample, rad/s",
    "gyro.rate_hz": "sample rate, Hz (the verdict compares the frames')",
    "mag.calibration": "M, 3×3",
    "mag.offset_ut": "x0, µT",
    "mag.noise_ut": "1-σ per sample, µT",
    "mag.rate_hz": "sample rate, Hz",
    "estimate.gyro_bias": "b_g, rad/s, gyro axes: the gyro's residual bias",
    "estimate.mag_offset": "b_m, µT, magnetometer axes: the residual hard iron",
    "service.profile": "the bus profile the boards speak, beside this file",
}


def filter_text(doc: dict[str, Any], header: str) -> str:
    """``doc`` (a filter file's sections of values) as commented TOML under ``header``."""
    out = tomlkit.document()
    for line in header.splitlines():
        out.add(tomlkit.comment(line))
    for section, body in doc.items():
        if not isinstance(body, dict):
            continue
        table = tomlkit.table()
        if section in SECTION_NOTES:
            table.comment(SECTION_NOTES[section])
        for key, value in body.items():
            table.add(key, _item(value, KEY_NOTES.get(f"{section}.{key}")))
        out.add(tomlkit.nl())
        out.add(section, table)
    return tomlkit.dumps(out)


def _item(value: Any, note: str | None) -> Any:
    item = tomlkit.item([list(row) for row in value] if _rows(value) else value)
    if _rows(value):
        item.multiline(True)
    if note:
        item.comment(note)
    return item


def _rows(value: Any) -> bool:
    return isinstance(value, list | tuple) and bool(value) and all(isinstance(r, list | tuple) for r in value)
