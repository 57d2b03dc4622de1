"""The sensor boards and the flight computer's clock, as the bus sees them.

Each board is one small class playing one role: it turns the truth into what its
hardware would output (pure functions below), numbers its frames with SEQ, and
latches saturation into the STATUS of its next housekeeping frame. The boards
know nothing of the bus or of time pacing: the emulator asks them for frames.
"""

from __future__ import annotations

import math

import can
import numpy as np

from hil.codec import Codec, GyroHk, GyroRate, HkStatus, MagField, MagHk, ObcTime
from hil.scenario import Gyro, Mag, Residuals, Scenario, Thermal
from hil.sensors import gyro_drift_rad_s

# ----------------------------------------------------------------------------- board models


def board_temperature_degc(t_s: float, thermal: Thermal, period_s: float, offset_degc: float) -> float:
    """The orbital thermal cycle: mean + amplitude sin(2π t / period + phase) + board offset."""
    phase = 2.0 * math.pi * t_s / period_s + math.radians(thermal.phase_deg)
    return thermal.mean_degc + thermal.amplitude_degc * math.sin(phase) + offset_degc


def gyro_output_rad_s(
    omega_b_rad_s: np.ndarray, misalignment_inv: np.ndarray, drift_rad_s: np.ndarray, noise_rad_s: np.ndarray
) -> np.ndarray:
    """The gyro model ω_gyro = A⁻¹ ω_B + α(T) + noise, before saturation and quantisation."""
    return misalignment_inv @ omega_b_rad_s + drift_rad_s + noise_rad_s


def mag_output_ut(
    b_b_t: np.ndarray, calibration_inv: np.ndarray, offset_ut: np.ndarray, noise_ut: np.ndarray
) -> np.ndarray:
    """The magnetometer model m = M⁻¹ B_B + x0 + noise, in µT, before saturation and quantisation."""
    return calibration_inv @ (b_b_t * 1e6) + offset_ut + noise_ut


def saturate(values: np.ndarray, full_scale: float) -> tuple[np.ndarray, bool]:
    """Clip to ±full_scale (the sensor's own range), saying whether anything was clipped."""
    if np.abs(values).max() <= full_scale:
        return values, False
    return np.clip(values, -full_scale, full_scale), True


# ----------------------------------------------------------------------------- boards


class _Board:
    """SEQ counters and the STATUS latch shared by both boards."""

    def __init__(self, codec: Codec, rng: np.random.Generator, temp_noise_degc: float, overtemp_degc: float):
        self.codec = codec
        self.rng = rng
        self._seq: dict[type, int] = {}
        self._saturated_since_hk = False
        self._temp_noise_degc = temp_noise_degc
        self._overtemp_degc = overtemp_degc

    def _message(self, record_type: type, timestamp_s: float, *values: object) -> can.Message:
        seq = self._seq.get(record_type, 0)
        self._seq[record_type] = (seq + 1) & 0xFF
        msg, frame_saturated = self.codec.to_message(record_type(timestamp_s, seq, *values))
        self._saturated_since_hk |= frame_saturated
        return msg

    def _hk_message(self, record_type: type, timestamp_s: float, temp_degc: float) -> can.Message:
        measured = temp_degc + self._temp_noise_degc * self.rng.standard_normal()
        status = 0
        if self._saturated_since_hk:
            status |= HkStatus.SATURATED
        if temp_degc > self._overtemp_degc:
            status |= HkStatus.OVERTEMP
        self._saturated_since_hk = False
        return self._message(record_type, timestamp_s, measured, status)


class GyroBoard(_Board):
    """The 3-axis gyro board: GYRO_RATE at its rate, GYRO_HK at 1 Hz."""

    def __init__(
        self, params: Gyro, codec: Codec, rng: np.random.Generator, residuals: Residuals | None = None
    ) -> None:
        super().__init__(codec, rng, params.temp_noise_degc, params.overtemp_degc)
        self.params = params
        res = residuals or Residuals()
        misalignment = np.asarray(params.misalignment, dtype=float) + np.asarray(res.gyro_misalignment)
        self.misalignment_inv = np.linalg.inv(misalignment)
        self.alpha_coeffs = np.asarray(params.alpha_coeffs_rad_s, dtype=float).copy()
        self.alpha_coeffs[0] += res.gyro_bias_rad_s

    def drift_rad_s(self, temp_degc: float) -> np.ndarray:
        return gyro_drift_rad_s(temp_degc, self.alpha_coeffs, self.params.alpha_ref_temp_degc)

    def rate_frame(self, timestamp_s: float, omega_b_rad_s: np.ndarray, temp_degc: float) -> can.Message:
        noise = self.params.noise_rad_s * self.rng.standard_normal(3)
        out = gyro_output_rad_s(omega_b_rad_s, self.misalignment_inv, self.drift_rad_s(temp_degc), noise)
        out, clipped = saturate(out, self.params.range_rad_s)
        self._saturated_since_hk |= clipped
        return self._message(GyroRate, timestamp_s, tuple(out.tolist()))

    def hk_frame(self, timestamp_s: float, temp_degc: float) -> can.Message:
        return self._hk_message(GyroHk, timestamp_s, temp_degc)


class MagBoard(_Board):
    """The 3-axis magnetometer board: MAG_FIELD at its rate, MAG_HK at 1 Hz."""

    def __init__(
        self, params: Mag, codec: Codec, rng: np.random.Generator, residuals: Residuals | None = None
    ) -> None:
        super().__init__(codec, rng, params.temp_noise_degc, params.overtemp_degc)
        self.params = params
        res = residuals or Residuals()
        calibration = np.asarray(params.calibration, dtype=float) + np.asarray(res.mag_calibration)
        self.calibration_inv = np.linalg.inv(calibration)
        self.offset_ut = np.asarray(params.offset_ut, dtype=float) + np.asarray(res.mag_offset_ut)

    def field_frame(self, timestamp_s: float, b_b_t: np.ndarray) -> can.Message:
        noise = self.params.noise_ut * self.rng.standard_normal(3)
        out, clipped = saturate(
            mag_output_ut(b_b_t, self.calibration_inv, self.offset_ut, noise), self.params.range_ut
        )
        self._saturated_since_hk |= clipped
        return self._message(MagField, timestamp_s, tuple(out.tolist()))

    def hk_frame(self, timestamp_s: float, temp_degc: float) -> can.Message:
        return self._hk_message(MagHk, timestamp_s, temp_degc)


class ObcClock:
    """The flight computer's clock: OBC_TIME carrying mission time."""

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self._seq = 0

    def time_frame(self, timestamp_s: float, mission_time_s: float) -> can.Message:
        msg, _ = self.codec.to_message(ObcTime(timestamp_s, self._seq, mission_time_s))
        self._seq = (self._seq + 1) & 0xFF
        return msg


def board_temperatures_degc(sc: Scenario, t_s: float) -> tuple[float, float]:
    """True temperatures of the gyro and magnetometer boards at ``t_s``."""
    period = sc.thermal_period_s
    return (
        board_temperature_degc(t_s, sc.thermal, period, sc.gyro.temp_offset_degc),
        board_temperature_degc(t_s, sc.thermal, period, sc.mag.temp_offset_degc),
    )
