"""One candidate of a tuning evaluated: a pass of the compiled estimator over each decoded
recording with the candidate's Q and R, scored by every objective at once (estimator.tune).
Pure functions of the point, so that any worker process may run them."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from estimator.core import Estimator
from estimator.layout import N_CORE
from estimator.metrics import (
    CONVERGED_DEG,
    TruthErrors,
    convergence_time_s,
    errors_against_truth,
    state_errors,
)
from estimator.model import FilterModel
from estimator.rows import N_ROW, ROW
from estimator.tune_params import Parameter, values_of
from hil.config.filter import FilterConfig
from hil.errors import HilError
from hil.icd.codec import Codec
from hil.icd.profile import icd_codec
from hil.icd.receiver import Receiver
from hil.icd.records import GyroHk, GyroRate, MagField, ObcTime
from hil.io.capture import read_blocks
from hil.io.truth_file import read_truth

NIS_PER_UPDATE = 3  # each update is one sensor's three axes
BLOCK_FRAMES = 16_384  # frames per call of the estimator in an evaluation
GIVE_UP_RESTARTS = 3  # a candidate whose filter starts again from cold this often has diverged


@dataclass(frozen=True)
class Recording:
    """A capture decoded once: the accepted frames as the estimator takes them."""

    path: Path
    kinds: np.ndarray
    stamps_s: np.ndarray
    values: np.ndarray
    truth: dict[str, np.ndarray] | None
    saturation: tuple[float, float] = (math.inf, math.inf)  # the bus's gyro (rad/s) and mag (µT) rails
    gyro_temperature: bool = True  # whether the bus carries it (else the reference temperature)
    mission_clock: bool = True  # whether the bus carries a mission-time message


def load_recording(
    capture: str | Path, truth: str | Path | None = None, codec: Codec | None = None
) -> Recording:
    """A capture decoded once by ``codec`` (a bus profile's; default the ICD's)."""
    codec = codec or icd_codec()
    rx = Receiver(codec)
    parts = [rx.accept_block(block) for block in read_blocks(capture)]
    if not parts:
        raise HilError(f"{capture}: the capture holds no frames")
    kinds = np.concatenate([p.kind for p in parts])
    used = kinds >= 0
    return Recording(
        Path(capture),
        np.ascontiguousarray(kinds[used]),
        np.ascontiguousarray(np.concatenate([p.timestamp_s for p in parts])[used]),
        np.ascontiguousarray(np.concatenate([p.values for p in parts])[used]),
        read_truth(truth) if truth is not None else None,
        (codec.saturation(GyroRate), codec.saturation(MagField)),
        codec.carries(GyroHk),
        codec.carries(ObcTime),
    )


@dataclass(frozen=True)
class Setup:
    """What every evaluation of one tuning shares (sent once to each worker)."""

    recordings: tuple[Recording, ...]
    cfg: FilterConfig
    model: FilterModel
    params: tuple[Parameter, ...]
    burn_in_s: float


@dataclass(frozen=True)
class Evaluation:
    """One point over every recording: all the objectives, so the report compares them."""

    point: tuple[float, ...]  # log10 of each tuned parameter, in Setup.params' order
    values: dict[str, float]  # the filter file's dotted paths → values
    armse: float  # after the burn-in; NaN without truth
    armse_whole_run: float  # the study's definition; NaN without truth
    nll: float  # mean over the updates scored (inf if none)
    nis_mean: float
    updates: int  # updates scored
    convergence_time_s: float  # the first recording's (NaN without truth, or never)

    @property
    def nis_cost(self) -> float:
        """J_NIS = |log(mean NIS / 3)|: 0 for innovations exactly as wide as S says."""
        if not (self.updates and self.nis_mean > 0.0):
            return math.inf
        return abs(math.log(self.nis_mean / NIS_PER_UPDATE))

    def objective(self, name: str) -> float:
        return {"armse": self.armse, "nll": self.nll, "nis": self.nis_cost}[name]


def model_at(model: FilterModel, params: tuple[Parameter, ...], point: tuple[float, ...]) -> FilterModel:
    """``model`` with the point's densities in Q's diagonal and σ's in R (the rest unchanged)."""
    q, r_gyro, r_mag = model.q_diag_per_s.copy(), model.r_gyro, model.r_mag
    layout = model.layout
    for p, v in zip(params, point, strict=True):
        value = 10.0 ** float(v)
        if p.name == "qq":
            q[0:3] = value
        elif p.name == "qw":
            q[3:N_CORE] = value
        elif p.name == "qb":
            q[layout.gyro_bias_at : layout.gyro_bias_at + 3] = value
        elif p.name == "qm":
            q[layout.mag_offset_at : layout.mag_offset_at + 3] = value
        elif p.name == "r_gyro":
            r_gyro = np.full(3, value * value)
        elif p.name == "r_mag":
            r_mag = np.full(3, value * value)
    return replace(model, q_diag_per_s=q, r_gyro=r_gyro, r_mag=r_mag)


def run_rows(rec: Recording, cfg: FilterConfig, model: FilterModel) -> np.ndarray | None:
    """The estimate rows of one pass of the estimator over a recording, or None for a filter
    that started again from cold GIVE_UP_RESTARTS times: such a candidate is never the best,
    and restarting, the bank of hypotheses costs a whole filter each. In blocks, so that it
    can stop; the estimator's state runs on across them (rows as one block's)."""
    est = Estimator(cfg, model)
    est.set_saturation(*rec.saturation)
    if not rec.gyro_temperature:
        est.assume_gyro_temperature()
    if not rec.mission_clock:
        est.without_mission_clock()
    parts = []
    for at in range(0, len(rec.kinds), BLOCK_FRAMES):
        block = slice(at, at + BLOCK_FRAMES)
        parts.append(est.process_block(rec.kinds[block], rec.stamps_s[block], rec.values[block]).rows)
        counts = est.counts
        if counts["divergence_restarts"] + counts["invalid_state_resets"] >= GIVE_UP_RESTARTS:
            return None
    return np.concatenate(parts) if parts else np.empty((0, N_ROW))


def scored(rows: np.ndarray, burn_in_s: float) -> np.ndarray:
    """Which rows are scored: after the burn-in, once the bank has chosen."""
    if not len(rows):
        return np.zeros(0, bool)
    t = rows[:, ROW.t_s]
    return (t >= t[0] + burn_in_s) & (rows[:, ROW.hypotheses] == 1)


def squared_errors(
    rows: np.ndarray, truth: dict[str, np.ndarray]
) -> tuple[np.ndarray, np.ndarray, TruthErrors]:
    """(t, Σ over q1..q3, ω of the squared error, the errors) of each row within the truth:
    ARMSE's terms, the estimate's quaternion sign chosen as MODEL.md's ARMSE does."""
    err = errors_against_truth(rows, truth)
    dq, dw = state_errors(err.q_est, err.omega_est_rad_s, err.q_true, err.omega_true_rad_s)
    return err.t_s, np.sum(dq**2, axis=1) + np.sum(dw**2, axis=1), err


def diverged(setup: Setup, point: tuple[float, ...]) -> Evaluation:
    """A candidate given up on (:func:`run_rows`): no objective has a value."""
    nan = math.nan
    return Evaluation(
        tuple(float(v) for v in point), values_of(setup.params, point), nan, nan, math.inf, nan, 0, nan
    )


def evaluate_rows(
    all_rows: Sequence[np.ndarray | None], setup: Setup, point: tuple[float, ...]
) -> Evaluation:
    """Every objective of one point from its rows (one array per recording; None for a
    recording on which the filter diverged)."""
    if any(rows is None for rows in all_rows):
        return diverged(setup, point)
    sq = [0.0, 0.0]  # after the burn-in, whole run
    n_sq = [0, 0]
    nis, logdet, t_conv = [], [], math.nan
    for k, (rec, rows) in enumerate(zip(setup.recordings, all_rows, strict=True)):
        use = scored(rows, setup.burn_in_s)
        nis.append(rows[use, ROW.nis])
        logdet.append(rows[use, ROW.logdet_s])
        if rec.truth is None or not len(rows):
            continue
        t, terms, err = squared_errors(rows, rec.truth)
        after = t >= rows[0, ROW.t_s] + setup.burn_in_s
        sq[0] += float(np.sum(terms[after]))
        n_sq[0] += int(np.count_nonzero(after))
        sq[1] += float(np.sum(terms))
        n_sq[1] += len(t)
        if k == 0 and len(t):
            t_conv = convergence_time_s(t, err.attitude_deg, CONVERGED_DEG)
    nis_all, logdet_all = np.concatenate(nis), np.concatenate(logdet)
    n = len(nis_all)
    nll = float(np.mean(nis_all + logdet_all)) if n else math.inf
    return Evaluation(
        point=tuple(float(v) for v in point),
        values=values_of(setup.params, point),
        armse=math.sqrt(sq[0] / n_sq[0]) if n_sq[0] else math.nan,
        armse_whole_run=math.sqrt(sq[1] / n_sq[1]) if n_sq[1] else math.nan,
        nll=nll if math.isfinite(nll) else math.inf,
        nis_mean=float(np.mean(nis_all)) if n else math.nan,
        updates=n,
        convergence_time_s=t_conv,
    )


def rows_at(setup: Setup, point: tuple[float, ...]) -> list[np.ndarray | None]:
    """The estimate rows of each recording at a point; None from the first on which the
    filter diverged on (the rest are not run)."""
    model = model_at(setup.model, setup.params, point)
    out: list[np.ndarray | None] = []
    for rec in setup.recordings:
        out.append(run_rows(rec, setup.cfg, model))
        if out[-1] is None:
            return out + [None] * (len(setup.recordings) - len(out))
    return out


def evaluate_point(setup: Setup, point: tuple[float, ...]) -> Evaluation:
    """One candidate: a pass over every recording, scored. Module-level and pure, so it can
    run in any worker process."""
    return evaluate_rows(rows_at(setup, point), setup, point)


# Frames enough for every path an evaluation takes (the bank built, chosen between, then one filter).
WARM_UP_FRAMES = 20_000


def warm_up(setup: Setup) -> None:
    """Load every kernel an evaluation calls, here: worker processes forked after this get
    them loaded instead of each loading them from the cache."""
    rec = setup.recordings[0]
    n = min(len(rec.kinds), WARM_UP_FRAMES)
    Estimator(setup.cfg, setup.model).process_block(rec.kinds[:n], rec.stamps_s[:n], rec.values[:n])


def make_setup(
    recordings: Sequence[Recording], cfg: FilterConfig, params: tuple[Parameter, ...], burn_in_s: float
) -> Setup:
    return Setup(tuple(recordings), cfg, FilterModel.from_config(cfg), params, burn_in_s)
