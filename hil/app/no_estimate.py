"""Why a run gave no estimate at all, in the user's terms (``hil replay``, ``hil estimate``:
exit status 2): from what the receiver refused and why the estimator did not use the
magnetometer's readings, the commonest first, and what to look at."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from estimator.core import Estimator
from estimator.layout import SETTINGS
from hil.icd.receiver import RxStats


@dataclass(frozen=True)
class Limits:
    """What the estimator refuses readings against, to say the refusals with their numbers."""

    saturated_mag_ut: float
    min_field_ut: float
    max_field_ut: float
    max_field_step_ut: float
    last_field_ut: float | None  # |m| of the last reading not saturated


# A refusal: (its count's name in the receiver's or the estimator's counts, what it was, what
# to look at). The receiver's are of every board's frames, the rest of the readings.
RECEIVER = {
    "repeated_seq": (
        "frames repeating the counter (SEQ) of the one before",
        "is a board resending one frame?",
    ),
    "bad_crc": ("frames with a bad CRC", "is it the boards' bus profile (--profile)?"),
    "wrong_dlc": ("frames of the wrong length", "is it the boards' bus profile (--profile)?"),
    "out_of_order": ("frames out of order (their SEQ behind)", "are the capture's frames in order?"),
}
STAMPS = "are the capture's stamps right, and in order?"


def _estimator_words(counts: Mapping[str, int], limits: Limits) -> dict[str, tuple[str, str]]:
    last = f", the last |B| {limits.last_field_ut:.4g} µT" if limits.last_field_ut is not None else ""
    held = counts.get("clock_frames_held", 0)
    return {
        "saturated_mag": (
            f"saturated at {limits.saturated_mag_ut:g} µT",
            "is the magnetometer's range or scale right?",
        ),
        "implausible_field": (
            f"outside the field a magnetometer can read, {limits.min_field_ut:g}–{limits.max_field_ut:g} µT{last}",
            "is the magnetometer's unit, scale or calibration right (the bus profile, the filter's [mag])?",
        ),
        "implausible_field_step": (
            f"more than {limits.max_field_step_ut:g} µT from the reading before",
            "are the magnetometer's frames damaged?",
        ),
        "stuck_mag": ("repeating the reading before exactly (stuck)", "is the magnetometer hung?"),
        "non_finite_readings": ("readings not finite", "are the magnetometer's frames damaged?"),
        "late": ("readings stamped before the reading before them", STAMPS),
        "off_stamps": ("readings stamped far off the frames before them", STAMPS),
        "bad_stamps": ("frames stamped NaN or infinite", STAMPS),
        "awaiting_clock": (
            "readings waiting for a clock"
            + (f" (the {held} OBC_TIME frames refused as one)" if held else ""),
            "are the frames' stamps and OBC_TIME's mission time right? (the filter's [service] clock)",
        ),
    }


def refused_readings(counts: Mapping[str, int], rejected: Mapping[str, int], limits: Limits) -> str:
    """Why no magnetometer reading was used, the three commonest causes and what to look at
    for the first."""
    said = [
        (counts.get(name, 0), words, hint)
        for name, (words, hint) in _estimator_words(counts, limits).items()
        if counts.get(name, 0)
    ]
    said += [(n, words, hint) for name, (words, hint) in RECEIVER.items() if (n := rejected.get(name, 0))]
    said.sort(key=lambda s: -s[0])
    if not said:
        return (
            "every MAG_FIELD reading refused, none for a reason counted: is the clock or the profile right?"
        )
    return (
        "every MAG_FIELD reading refused: "
        + ", ".join(f"{n} {words}" for n, words, _ in said[:3])
        + f"; {said[0][2]}"
    )


def why_no_estimate(estimator: Estimator, rx: RxStats) -> str:
    """Why a run that read ``rx``'s frames into ``estimator`` gave no estimate, in words."""
    if not rx.received:
        return "no frame received: is the bus the boards' (its interface, channel and bitrate)?"
    service = estimator.cfg.service
    limits = Limits(
        float(estimator.settings[SETTINGS.saturated_mag_ut]),  # the bus profile's rail
        service.min_field_ut,
        service.max_field_ut,
        service.max_field_step_ut,
        estimator.last_field_ut,
    )
    return refused_readings(estimator.counts, rx.rejected, limits)
