"""The sensor boards and the flight computer's clock, as the bus sees them.

Each board is one small class playing one role: it turns the truth into what its
hardware would output (pure functions below, on blocks of readings), numbers its
frames with SEQ, and latches saturation into the STATUS of its next housekeeping
frame. The boards know nothing of the bus or of time pacing: the emulator asks them
for frames, a stretch of mission time at a time.
"""

from __future__ import annotations

import math

import can
import numpy as np

from hil.config.scenario import Gyro, Mag, Residuals, Scenario, Thermal
from hil.icd.codec import Codec
from hil.icd.records import GyroHk, GyroRate, HkStatus, MagField, MagHk, ObcTime
from hil.physics.sensors import gyro_drift_many_rad_s

# ----------------------------------------------------------------------------- board models


def board_temperature_degc(t_s: float, thermal: Thermal, period_s: float, offset_degc: float) -> float:
    """The orbital thermal cycle: mean + amplitude sin(2π t / period + phase) + board offset."""
    phase = 2.0 * math.pi * t_s / period_s + math.radians(thermal.phase_deg)
    return thermal.mean_degc + thermal.amplitude_degc * math.sin(phase) + offset_degc


def gyro_output_rad_s(
    omega_b_rad_s: np.ndarray, misalignment_inv: np.ndarray, drift_rad_s: np.ndarray, noise_rad_s: np.ndarray
) -> np.ndarray:
    """The gyro model ω_gyro = A⁻¹ ω_B + α(T) + noise, before saturation and quantisation;
    one reading per row (n×3)."""
    return omega_b_rad_s @ misalignment_inv.T + drift_rad_s + noise_rad_s


def mag_output_ut(
    b_b_t: np.ndarray, calibration_inv: np.ndarray, offset_ut: np.ndarray, noise_ut: np.ndarray
) -> np.ndarray:
    """The magnetometer model m = M⁻¹ B_B + x0 + noise, in µT, before saturation and
    quantisation; one reading per row (n×3)."""
    return (b_b_t * 1e6) @ calibration_inv.T + offset_ut + noise_ut


# ----------------------------------------------------------------------------- boards


class _Board:
    """SEQ counters and the STATUS latch shared by both boards.

    A board makes its frames a block at a time: the events of a stretch of mission time
    in order (each a reading or a housekeeping frame), the truth at each. The readings
    are computed together, and the random draws are taken in event order, so a block
    gives the same frames as the events one by one would.
    """

    reading_type: type
    hk_type: type

    def __init__(
        self,
        codec: Codec,
        rng: np.random.Generator,
        noise: float,
        temp_noise_degc: float,
        overtemp_degc: float,
        full_scale: float,
    ) -> None:
        self.codec = codec
        self.rng = rng
        self._seq: dict[type, int] = {}
        self._saturated_since_hk = False
        self._noise = noise
        self._temp_noise_degc = temp_noise_degc
        self._overtemp_degc = overtemp_degc
        self._full_scale = full_scale

    def _outputs(self, truth: np.ndarray, temps_degc: np.ndarray, noise: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _encode(
        self, record_type: type, stamps_s: np.ndarray, values: np.ndarray
    ) -> tuple[list[can.Message], np.ndarray]:
        seq = self._seq.get(record_type, 0)
        self._seq[record_type] = seq + len(stamps_s)  # the codec wraps it at its counter's width
        return self.codec.encode_many(record_type, stamps_s, values, seq)

    def frames(
        self,
        stamps_s: np.ndarray,
        is_hk: np.ndarray,
        truth: np.ndarray,
        temps_degc: np.ndarray,
        walk: np.ndarray | None = None,
    ) -> list[can.Message | None]:
        """The frames of a block of events, in order: a reading from ``truth`` (the rate or
        field row of each event) or, where ``is_hk``, a housekeeping frame. ``walk``: what a
        wandering residual adds to each event's reading (n×3, sensor axes), or None. A frame
        that rides in another (a profile's message of two records) is None."""
        draws = np.where(is_hk, 1, 3)
        normals = self.rng.standard_normal(int(draws.sum()))
        offsets = np.cumsum(draws) - draws
        reading = ~is_hk
        noise = self._noise * normals[offsets[reading, None] + np.arange(3)]
        out = self._outputs(truth[reading], temps_degc[reading], noise)
        if walk is not None:
            out += walk[reading]
        clipped = np.abs(out).max(axis=1) > self._full_scale  # the sensor's own range
        out[clipped] = np.clip(out[clipped], -self._full_scale, self._full_scale)
        hk_temps = temps_degc + self._temp_noise_degc * normals[offsets]
        if self.codec.rides(self.hk_type):  # the temperature rides in the readings' frames: first
            hk = np.flatnonzero(is_hk)
            self.codec.encode_many(
                self.hk_type, stamps_s[hk], np.stack((hk_temps[hk], np.zeros(len(hk))), axis=1), 0
            )
        readings, encode_saturated = self._encode(self.reading_type, stamps_s[reading], out)
        saturated = clipped | encode_saturated
        result: list[can.Message | None] = []
        r = 0
        for i in range(len(stamps_s)):  # the STATUS latch, in event order
            if not is_hk[i]:
                self._saturated_since_hk |= bool(saturated[r])
                result.append(readings[r])
                r += 1
                continue
            status = HkStatus.SATURATED if self._saturated_since_hk else 0
            if temps_degc[i] > self._overtemp_degc:
                status |= HkStatus.OVERTEMP
            self._saturated_since_hk = False
            msgs, sat = self._encode(self.hk_type, stamps_s[i : i + 1], np.array([[hk_temps[i], status]]))
            self._saturated_since_hk |= bool(sat[0])
            result.append(msgs[0] if msgs else None)  # None: it rides in another frame (a profile's)
        return result


class GyroBoard(_Board):
    """The 3-axis gyro board: GYRO_RATE at its rate, GYRO_HK at 1 Hz."""

    reading_type, hk_type = GyroRate, GyroHk

    def __init__(
        self, params: Gyro, codec: Codec, rng: np.random.Generator, residuals: Residuals | None = None
    ) -> None:
        super().__init__(
            codec, rng, params.noise_rad_s, params.temp_noise_degc, params.overtemp_degc, params.range_rad_s
        )
        self.params = params
        res = residuals or Residuals()
        misalignment = np.asarray(params.misalignment, dtype=float) + np.asarray(res.gyro_misalignment)
        self.misalignment_inv = np.linalg.inv(misalignment)
        self.alpha_coeffs = np.asarray(params.alpha_coeffs_rad_s, dtype=float).copy()
        self.alpha_coeffs[0] += res.gyro_bias_rad_s

    def drift_rad_s(self, temps_degc: np.ndarray) -> np.ndarray:
        """α(T) at each temperature, n×3."""
        return gyro_drift_many_rad_s(
            np.asarray(temps_degc, float), self.alpha_coeffs, self.params.alpha_ref_temp_degc
        )

    def _outputs(self, truth: np.ndarray, temps_degc: np.ndarray, noise: np.ndarray) -> np.ndarray:
        return gyro_output_rad_s(truth, self.misalignment_inv, self.drift_rad_s(temps_degc), noise)


class MagBoard(_Board):
    """The 3-axis magnetometer board: MAG_FIELD at its rate, MAG_HK at 1 Hz."""

    reading_type, hk_type = MagField, MagHk

    def __init__(
        self, params: Mag, codec: Codec, rng: np.random.Generator, residuals: Residuals | None = None
    ) -> None:
        super().__init__(
            codec, rng, params.noise_ut, params.temp_noise_degc, params.overtemp_degc, params.range_ut
        )
        self.params = params
        res = residuals or Residuals()
        calibration = np.asarray(params.calibration, dtype=float) + np.asarray(res.mag_calibration)
        self.calibration_inv = np.linalg.inv(calibration)
        self.offset_ut = np.asarray(params.offset_ut, dtype=float) + np.asarray(res.mag_offset_ut)

    def _outputs(self, truth: np.ndarray, temps_degc: np.ndarray, noise: np.ndarray) -> np.ndarray:
        return mag_output_ut(truth, self.calibration_inv, self.offset_ut, noise)


class ObcClock:
    """The flight computer's clock: OBC_TIME carrying mission time."""

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self._seq = 0

    def frames(self, stamps_s: np.ndarray, mission_times_s: np.ndarray) -> list[can.Message | None]:
        msgs, _ = self.codec.encode_many(ObcTime, stamps_s, mission_times_s[:, None], self._seq)
        self._seq += len(stamps_s)
        return msgs if msgs else [None] * len(stamps_s)  # a bus without a mission clock


def board_temperatures_degc(sc: Scenario, t_s: float) -> tuple[float, float]:
    """True temperatures of the gyro and magnetometer boards at ``t_s``."""
    period = sc.thermal_period_s
    return (
        board_temperature_degc(t_s, sc.thermal, period, sc.gyro.temp_offset_degc),
        board_temperature_degc(t_s, sc.thermal, period, sc.mag.temp_offset_degc),
    )
