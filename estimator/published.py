"""What an Estimator publishes: the estimates of a block of frames (:class:`Estimates`), as
the bus contract carries them (ICD, Estimator → bus: ATT_QUAT, ATT_RATE, ATT_STATUS; a FAULT
as ATT_STATUS alone), and the checks that a row can be carried at all.
"""

from __future__ import annotations

from collections import namedtuple
from dataclasses import dataclass

import can
import numpy as np

from estimator.rows import ROW
from hil.icd.codec import Codec
from hil.icd.records import AttQuat, AttRate, AttStatus, Flags, Mode, Record

# What the published frames carry, named as the row's columns: a row's values gathered into one
# array (PUB names its columns), and which of them each frame encodes.
PUBLISHED_FIELDS = ("q1", "q2", "q3", "omega_x_rad_s", "omega_y_rad_s", "omega_z_rad_s")
PUBLISHED_FIELDS += ("sigma_att_deg", "sigma_rate_rad_s", "mode", "flags")
PUBLISHED_ROW_COLUMNS = [getattr(ROW, name) for name in PUBLISHED_FIELDS]
N_PUBLISHED = len(PUBLISHED_FIELDS)
PUB = namedtuple("Published", PUBLISHED_FIELDS)(*range(N_PUBLISHED))
PUB_QV = slice(PUB.q1, PUB.q3 + 1)
PUB_OMEGA = slice(PUB.omega_x_rad_s, PUB.omega_z_rad_s + 1)
PUBLISHED: tuple[tuple[type, list[int]], ...] = (
    (AttQuat, [PUB.q1, PUB.q2, PUB.q3]),
    (AttRate, [PUB.omega_x_rad_s, PUB.omega_y_rad_s, PUB.omega_z_rad_s]),
    (AttStatus, [PUB.sigma_att_deg, PUB.sigma_rate_rad_s, PUB.mode, PUB.flags]),
)
# ATT_STATUS's SIGMA_ATT and SIGMA_RATE at 0xFFFF mean "unknown" (ICD): a larger σ is sent one
# step below, as at least that.
SIGMA_UNKNOWN_DEG, SIGMA_UNKNOWN_RAD_S = 0xFFFF * 0.001, 0xFFFF * 1e-6
SIGMA_MAX_DEG, SIGMA_MAX_RAD_S = 0xFFFE * 0.001, 0xFFFE * 1e-6


def publishable(values: np.ndarray) -> np.ndarray:
    """Which estimates (rows of PUBLISHED's values) the bus contract can carry: finite, the
    quaternion's vector part within the unit ball, the rate within ATT_RATE's range."""
    finite = np.isfinite(values).all(axis=1)
    with np.errstate(invalid="ignore"):
        unit = np.einsum("ij,ij->i", values[:, PUB_QV], values[:, PUB_QV]) <= 1.0 + 1e-12
        in_range = np.abs(values[:, PUB_OMEGA]).max(axis=1) < 2.0
        sigma = (values[:, PUB.sigma_att_deg] >= 0) & (values[:, PUB.sigma_rate_rad_s] >= 0)
    values[:, PUB.sigma_att_deg] = np.minimum(values[:, PUB.sigma_att_deg], SIGMA_MAX_DEG)
    values[:, PUB.sigma_rate_rad_s] = np.minimum(values[:, PUB.sigma_rate_rad_s], SIGMA_MAX_RAD_S)
    return finite & unit & in_range & sigma


def fault_values(flags: np.ndarray) -> np.ndarray:
    """PUBLISHED's values of FAULT estimates (ICD): ATT_STATUS with σ unknown, MODE FAULT,
    these FLAGS; the quaternion and rate are not sent."""
    v = np.zeros((len(flags), N_PUBLISHED))
    v[:, PUB.sigma_att_deg], v[:, PUB.sigma_rate_rad_s] = SIGMA_UNKNOWN_DEG, SIGMA_UNKNOWN_RAD_S
    v[:, PUB.mode], v[:, PUB.flags] = Mode.FAULT, flags
    return v


@dataclass(frozen=True)
class Estimates:
    """What a block of frames produced: the rows of every filter step, and what was published
    (a row's index, or −1 for a FAULT with ``published_faults`` its FLAGS; the frame's
    timestamp), their SEQ counting from ``first_seq``."""

    rows: np.ndarray
    published_rows: np.ndarray
    published_stamps_s: np.ndarray
    first_seq: int
    frame_t_s: np.ndarray  # per frame: the mission time of a measurement used (NaN for other frames)
    published_faults: np.ndarray

    def _published(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(seqs, the estimates' values as PUBLISHED reads them, whether each is one):
        a FAULT, or a row the bus contract cannot carry (publishable), is ATT_STATUS alone."""
        k = len(self.published_rows)
        values = np.zeros((k, N_PUBLISHED))
        ok = self.published_rows >= 0
        values[ok] = self.rows[self.published_rows[ok]][:, PUBLISHED_ROW_COLUMNS]
        ok &= publishable(values)
        values[~ok] = fault_values(
            np.where(self.published_faults[~ok] > 0, self.published_faults[~ok], Flags.STATE_INVALID)
        )
        seqs = self.first_seq + np.arange(k)  # the codec wraps them at its counters' width
        return seqs, values, ok

    def messages(self, codec: Codec) -> list[can.Message]:
        """The published estimates as frames, encoded a kind at a time: ATT_QUAT, ATT_RATE and
        ATT_STATUS for an estimate, ATT_STATUS alone for a FAULT (those of them the codec's
        profile has messages for)."""
        if not len(self.published_rows):
            return []
        seqs, values, ok = self._published()
        stamps = np.asarray(self.published_stamps_s, dtype=float)
        # Of a profile's messages: those it has, a record riding in another's encoded first.
        carried = [(rtype, cols) for rtype, cols in PUBLISHED if codec.carries(rtype)]
        per_kind = {}
        for rtype, cols in sorted(carried, key=lambda c: not codec.rides(c[0])):
            sent = ok if rtype is not AttStatus else np.ones(len(ok), dtype=bool)
            per_kind[rtype] = iter(
                codec.encode_many(rtype, stamps[sent], values[sent][:, cols], seqs[sent])[0]
            )
        framed = [rtype for rtype, _ in carried if not codec.rides(rtype)]
        out: list[can.Message] = []
        for good in ok.tolist():
            out += [next(per_kind[rtype]) for rtype in framed if good or rtype is AttStatus]
        return out

    def records(self) -> list[Record]:
        """The records of :meth:`messages`, in the same order."""
        if not len(self.published_rows):
            return []
        seqs, values, ok = self._published()
        out: list[Record] = []
        for j, stamp in enumerate(self.published_stamps_s.tolist()):
            out += [
                rtype.from_values(stamp, int(seqs[j]) & 0xFF, values[j, cols].tolist())  # the ICD's SEQ
                for rtype, cols in PUBLISHED
                if ok[j] or rtype is AttStatus
            ]
        return out
