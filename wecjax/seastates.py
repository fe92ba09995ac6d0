"""Weighted sea states of a site: spectral parameters, Te <-> Tp, and the field's file formats.

Conventions (MHKiT; IEC TS 62600-100/101): spectra S(f) [m^2/Hz] over f [Hz]; spectral moments
m_n = sum_i f_i^n S_i df_i; Hm0 = 4 sqrt(m0) [m]; energy period Te = m_-1 / m0 [s]. The band
widths df_i follow MHKiT's ``frequency_moment``: each band's width is its distance to the band
below it, and the lowest band takes the width of the next (``df_0 = f_1 - f_0``). On NDBC's
uneven bands this is the rule that reproduces MHKiT's Hm0 and Te.

A parametric sea state is given by (Hm0, Tp) and a spectrum shape; the energy period then
follows from the shape alone, Te = r(shape) Tp (:func:`te_over_tp`): r = Gamma(5/4) (5/4)^(-1/4)
= 0.8572 for Bretschneider, about 0.90 for JONSWAP with gamma = 3.3. A table that gives Te
(the IEC scatter diagrams do) is converted with that ratio, so the spectrum shape is a
parameter of the conversion, never implicit.

Readers: :func:`read_sea_states` (a CSV of ``Hm0``, ``Te`` and/or ``Tp``, ``weights``, as
MHKiT's PacWave clusters) and :func:`read_scatter` (an occurrence table, Hm0 bins by Te or Tp
bins, in percent or hours). Both return :class:`SeaStates`.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import warnings
from pathlib import Path

import numpy as np

__all__ = ["SeaStates", "spectral_moment", "hm0", "energy_period", "te_over_tp", "read_sea_states", "read_scatter", "SiteDataError"]

HOURS_PER_YEAR = 8766.0  # IEC TS 62600-100 (365.25 days)


class SiteDataError(ValueError):
    """A site file that cannot be read as what it claims to be; the message names the file and line."""


def band_widths(f) -> np.ndarray:
    """MHKiT's band widths [Hz]: df_i = f_i - f_(i-1), df_0 = f_1 - f_0."""
    f = np.asarray(f, dtype=float)
    if f.ndim != 1 or f.size < 2 or np.any(np.diff(f) <= 0):
        raise ValueError("frequencies must be a strictly increasing 1-D array of at least two values")
    df = np.diff(f)
    return np.concatenate([df[:1], df])


def spectral_moment(f, s, n: int) -> np.ndarray:
    """m_n = sum_i f_i^n S_i df_i over the last axis of ``s`` [m^2 Hz^n]."""
    f = np.asarray(f, dtype=float)
    return np.sum(np.asarray(s, dtype=float) * f**n * band_widths(f), axis=-1)


def hm0(f, s) -> np.ndarray:
    """Spectral significant wave height 4 sqrt(m0) [m]."""
    return 4.0 * np.sqrt(spectral_moment(f, s, 0))


def energy_period(f, s) -> np.ndarray:
    """Energy period Te = m_-1 / m0 [s]."""
    return spectral_moment(f, s, -1) / spectral_moment(f, s, 0)


def te_over_tp(spectrum: str = "bretschneider", gamma: float = 3.3) -> float:
    """Te / Tp of a spectrum shape (independent of Hs and Tp), by quadrature of the shape.

    Bretschneider: Gamma(5/4) (5/4)^(-1/4) = 0.85718 in closed form."""
    from scipy import integrate

    from .waves import SeaState

    sea = SeaState(hs=1.0, tp=1.0, spectrum=spectrum, gamma=gamma)
    density = lambda w: float(sea.density(np.asarray(w)))  # noqa: E731  S(omega) for Tp = 1 s: omega_p = 2 pi
    m0 = integrate.quad(density, 0.0, np.inf, limit=400, points=None)[0]
    m_1 = integrate.quad(lambda w: density(w) / w if w > 0 else 0.0, 0.0, np.inf, limit=400)[0]
    return 2.0 * math.pi * m_1 / m0  # Te = 2 pi m_-1(omega) / m0(omega), in units of Tp


@dataclasses.dataclass(frozen=True)
class SeaStates:
    """Sea states with occurrence weights (a site's scatter diagram or clusters).

    Attributes:
        hm0 [m], te [s], tp [s]: per sea state (tp = te / te_over_tp(spectrum, gamma) where only
            Te was given, and the reverse).
        weights: occurrence fractions, summing to 1.
        spectrum, gamma: the parametric shape each is simulated with (ignored with ``spectra``).
        frequencies [Hz], spectra [m^2/Hz]: measured mean spectra on shared bands, one row per
            sea state (NDBC bins), or None for parametric sea states.
        hours: the hours each sea state stands for, where the source counted them (NDBC), else None.
        source: where they came from (a file name), for the record.
    """

    hm0: np.ndarray
    te: np.ndarray
    tp: np.ndarray
    weights: np.ndarray
    spectrum: str = "bretschneider"
    gamma: float = 3.3
    frequencies: np.ndarray | None = None
    spectra: np.ndarray | None = None
    hours: np.ndarray | None = None
    source: str = ""

    def __post_init__(self):
        n = len(self.hm0)
        for name in ("te", "tp", "weights"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"SeaStates.{name} has {len(getattr(self, name))} values for {n} sea states")
        if n == 0:
            raise ValueError("no sea states (every bin is empty)")
        for name in ("hm0", "te", "tp"):
            v = np.asarray(getattr(self, name), float)
            if not np.all(np.isfinite(v) & (v > 0)):
                raise ValueError(f"SeaStates.{name} must be positive and finite; got {v[~(np.isfinite(v) & (v > 0))][:3].tolist()}")
        w = np.asarray(self.weights, float)
        if not np.all(np.isfinite(w) & (w >= 0)) or not abs(w.sum() - 1.0) < 1e-9:
            raise ValueError("SeaStates.weights must be non-negative and sum to 1 (use SeaStates.normalised)")

    def __len__(self) -> int:
        return len(self.hm0)

    def sea(self, i: int):
        """The i-th sea state as a :class:`wecjax.SeaState` or :class:`wecjax.waves.MeasuredSea`."""
        from .waves import MeasuredSea, SeaState

        if self.spectra is not None:
            return MeasuredSea.from_hz(self.frequencies, self.spectra[i])
        return SeaState(hs=float(self.hm0[i]), tp=float(self.tp[i]), spectrum=self.spectrum, gamma=self.gamma)

    def table(self) -> list[dict]:
        return [
            dict(
                hm0=float(self.hm0[i]),
                te=float(self.te[i]),
                tp=float(self.tp[i]),
                weight=float(self.weights[i]),
                **({} if self.hours is None else {"hours": float(self.hours[i])}),
            )
            for i in range(len(self))
        ]


def _normalised(weights, what: str) -> np.ndarray:
    w = np.asarray(weights, float)
    total = w.sum()
    if not np.isfinite(total) or total <= 0:
        raise SiteDataError(f"{what}: the weights sum to {total}; they must be non-negative with a positive sum")
    if abs(total - 1.0) > 1e-6:
        warnings.warn(f"{what}: the weights sum to {total:.6g}, not 1; they are normalised to sum to 1", stacklevel=3)
    return w / total


def _periods(te, tp, spectrum, gamma, what):
    """(Te, Tp) with whichever is missing from the other through the shape's ratio."""
    r = te_over_tp(spectrum, gamma)
    if te is None and tp is None:
        raise SiteDataError(f"{what}: needs a Te or a Tp column")
    if te is None:
        return r * np.asarray(tp, float), np.asarray(tp, float)
    te = np.asarray(te, float)
    if tp is not None:
        off = np.abs(np.asarray(tp, float) * r / te - 1.0)
        if np.any(off > 0.01):
            warnings.warn(
                f"{what}: Tp and Te disagree with the {spectrum} shape (Te/Tp = {r:.4f}) by up to {off.max():.1%}; Te is used and Tp recomputed from it",
                stacklevel=3,
            )
    return te, te / r


def _csv_rows(path: Path) -> list[tuple[int, list[str]]]:
    """The non-blank rows of a CSV file, each with its line number (from 1)."""
    try:
        rows = list(csv.reader(path.read_text().splitlines()))
    except (OSError, UnicodeDecodeError) as err:
        raise SiteDataError(f"cannot read {path}: {err}") from None
    return [(line, row) for line, row in enumerate(rows, start=1) if any(cell.strip() for cell in row)]


def read_sea_states(path, *, spectrum: str = "bretschneider", gamma: float = 3.3) -> SeaStates:
    """A CSV with a header naming ``Hm0`` [m], ``Te`` and/or ``Tp`` [s] and ``weights`` (any
    order, other columns ignored, names case-insensitive), one sea state per row, as MHKiT's
    ``pacwave_cluster_32.csv``. Weights that do not sum to 1 are normalised with a warning."""
    path = Path(path)
    rows = _csv_rows(path)
    if not rows:
        raise SiteDataError(f"{path} is empty")
    (_, first), body = rows[0], rows[1:]
    header = [h.strip().lower() for h in first]
    col = {name: header.index(name) if name in header else None for name in ("hm0", "te", "tp", "weights")}
    for name in ("hm0", "weights"):
        if col[name] is None:
            raise SiteDataError(f"{path}: no {name!r} column in the header {first} (needs Hm0, Te or Tp, weights)")
    values = {k: [] for k, c in col.items() if c is not None}
    for line, row in body:
        for name in values:
            try:
                values[name].append(float(row[col[name]]))
            except (IndexError, ValueError):
                cell = row[col[name]] if col[name] < len(row) else "(missing)"
                raise SiteDataError(f"{path}, line {line}: {name} must be a number, got {cell!r}") from None
    te, tp = _periods(values.get("te"), values.get("tp"), spectrum, gamma, str(path))
    return SeaStates(
        hm0=np.asarray(values["hm0"]), te=te, tp=tp, weights=_normalised(values["weights"], str(path)), spectrum=spectrum, gamma=gamma, source=path.name
    )


def read_scatter(path, *, units: str = "auto", spectrum: str = "bretschneider", gamma: float = 3.3) -> SeaStates:
    """An occurrence table as CSV: the first row is a corner cell naming the period (``Hm0\\Te``
    or ``Hm0\\Tp``, or ``Hm0/Te``...) followed by the period bins' centres [s]; each further row
    is an Hm0 bin's centre [m] followed by its occurrences. ``units``: "percent", "hours" or
    "auto" (percent where the table sums to 100 within 1 %, else hours). Empty and zero cells
    are empty bins and are left out."""
    path = Path(path)
    rows = _csv_rows(path)
    if len(rows) < 2:
        raise SiteDataError(f"{path}: an occurrence table needs a header row of period bins and at least one Hm0 row")
    (head, first), body = rows[0], rows[1:]
    corner = first[0].strip().lower()
    period = "te" if "te" in corner else "tp" if "tp" in corner else None
    if period is None or "hm0" not in corner:
        raise SiteDataError(f"{path}, line {head}: the corner cell must name the axes, e.g. 'Hm0\\Te' or 'Hm0\\Tp'; got {first[0]!r}")
    try:
        periods = [float(c) for c in first[1:]]
    except ValueError:
        raise SiteDataError(f"{path}, line {head}: the period bins must be numbers, got {first[1:]}") from None
    h, t, w = [], [], []
    for line, row in body:
        try:
            height = float(row[0])
            cells = [float(c) if c.strip() else 0.0 for c in row[1:]]
        except ValueError:
            raise SiteDataError(f"{path}, line {line}: Hm0 and the occurrences must be numbers, got {row}") from None
        if len(cells) > len(periods):
            raise SiteDataError(f"{path}, line {line}: {len(cells)} occurrences for {len(periods)} period bins")
        for p, c in zip(periods, cells):
            if c < 0 or not math.isfinite(c):
                raise SiteDataError(f"{path}, line {line}: occurrences must be non-negative, got {c}")
            if c > 0:
                h.append(height), t.append(p), w.append(c)
    total = float(np.sum(w))
    if units == "auto":
        units = "percent" if abs(total - 100.0) <= 1.0 else "hours"
    if units not in ("percent", "hours"):
        raise ValueError(f"units must be 'percent', 'hours' or 'auto', got {units!r}")
    hours = np.asarray(w) * (HOURS_PER_YEAR / 100.0 if units == "percent" else 1.0)
    te, tp = _periods(t if period == "te" else None, t if period == "tp" else None, spectrum, gamma, str(path))
    weights = np.asarray(w) / total if total > 0 else np.asarray(w)
    return SeaStates(
        hm0=np.asarray(h), te=te, tp=tp, weights=weights, spectrum=spectrum, gamma=gamma, hours=hours if units == "hours" else None, source=path.name
    )
