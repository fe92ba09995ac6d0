"""NOAA NDBC spectral wave density files (``swden``, the ``w`` kind) and their IEC binning.

Two layouts exist: since 2007, ``#YY  MM DD hh mm`` (four-digit year, minutes) and 47 bands
(0.02-0.485 Hz); before, ``YY MM DD hh`` or ``YYYY MM DD hh`` (no minutes; a two-digit year is
19YY) and 38 bands (0.03-0.40 Hz). Either may be gzipped. ``999`` (and ``99``/``9999``) marks
a missing value: an hour with any missing band is skipped and counted, never filled in.

:func:`bin_spectra` groups the hours into Hm0 x Te bins (0.5 m by 1 s, IEC TS 62600-101),
each occupied bin keeping the band-wise mean of its hours' measured spectra: its shape is
preserved, not replaced by a parametric one.
"""

from __future__ import annotations

import dataclasses
import gzip
from pathlib import Path

import numpy as np

from .seastates import SeaStates, SiteDataError, energy_period, hm0

__all__ = ["NDBCSpectra", "read_swden", "read_swden_files", "bin_spectra"]

MISSING = (99.0, 999.0, 9999.0)


@dataclasses.dataclass(frozen=True)
class NDBCSpectra:
    """Hourly measured spectra: ``times`` (numpy datetime64), ``frequencies`` [Hz],
    ``density`` [m^2/Hz] (hours x bands), ``skipped`` (hours left out for missing values) and
    the ``source`` file(s)."""

    times: np.ndarray
    frequencies: np.ndarray
    density: np.ndarray
    skipped: int = 0
    source: str = ""

    @property
    def hm0(self) -> np.ndarray:
        return hm0(self.frequencies, self.density)

    @property
    def te(self) -> np.ndarray:
        return energy_period(self.frequencies, self.density)


def _lines(path: Path) -> list[str]:
    try:
        raw = path.read_bytes()
        if raw[:2] == b"\x1f\x8b":
            raw = gzip.decompress(raw)
        return raw.decode("ascii").splitlines()
    except (OSError, EOFError, UnicodeDecodeError, gzip.BadGzipFile) as err:
        raise SiteDataError(f"cannot read {path} as an NDBC spectral file: {err}") from None


def read_swden(path) -> NDBCSpectra:
    """One NDBC swden file (either layout, gzipped or not)."""
    path = Path(path)
    lines = [line for line in _lines(path) if line.strip()]
    if not lines:
        raise SiteDataError(f"{path} is empty")
    head = lines[0].lstrip("#").split()
    if len(head) < 5 or head[0].upper() not in ("YY", "YYYY") or [h.upper() for h in head[1:3]] != ["MM", "DD"]:
        raise SiteDataError(
            f"{path}, line 1: not an NDBC spectral density header (expected '#YY  MM DD hh mm' or 'YY MM DD hh' "
            f"then the band frequencies); got {lines[0][:60]!r}"
        )
    n_time = 5 if len(head) > 4 and head[4].lower() == "mm" else 4
    try:
        freqs = np.array([float(v) for v in head[n_time:]])
    except ValueError:
        raise SiteDataError(f"{path}, line 1: the band frequencies must be numbers; got {head[n_time : n_time + 3]}...") from None
    if freqs.size < 2 or np.any(np.diff(freqs) <= 0):
        raise SiteDataError(f"{path}, line 1: the band frequencies must increase; got {freqs[:5].tolist()}...")
    times, rows, skipped = [], [], 0
    for number, line in enumerate(lines[1:], start=2):
        if line.startswith("#"):
            continue  # a second header line (units), as some NDBC files have
        cells = line.split()
        if len(cells) != n_time + freqs.size:
            raise SiteDataError(f"{path}, line {number}: {len(cells)} values, expected {n_time} time fields and {freqs.size} bands")
        try:
            t = [int(c) for c in cells[:n_time]]
            values = np.array([float(c) for c in cells[n_time:]])
        except ValueError:
            raise SiteDataError(f"{path}, line {number}: not numbers: {line[:60]!r}") from None
        year = t[0] + (1900 if t[0] < 100 else 0)
        minute = t[4] if n_time == 5 else 0
        try:
            time = np.datetime64(f"{year:04d}-{t[1]:02d}-{t[2]:02d}T{t[3]:02d}:{minute:02d}")
        except ValueError:
            raise SiteDataError(f"{path}, line {number}: not a date: {' '.join(cells[:n_time])}") from None
        if np.any(np.isin(values, MISSING)) or np.any(values < 0):
            skipped += 1
            continue
        times.append(time)
        rows.append(values)
    if not rows:
        raise SiteDataError(f"{path}: no complete hourly spectrum ({skipped} had missing values)")
    return NDBCSpectra(times=np.array(times, dtype="datetime64[m]"), frequencies=freqs, density=np.array(rows), skipped=skipped, source=path.name)


def read_swden_files(paths) -> NDBCSpectra:
    """Several swden files of one station (e.g. one per year) as one record; their bands must agree."""
    parts = [read_swden(p) for p in paths]
    if not parts:
        raise ValueError("no NDBC files given")
    for p in parts[1:]:
        if p.frequencies.shape != parts[0].frequencies.shape or not np.allclose(p.frequencies, parts[0].frequencies):
            raise SiteDataError(
                f"{p.source} has other bands than {parts[0].source} ({p.frequencies.size} against {parts[0].frequencies.size}); bin them separately"
            )
    return NDBCSpectra(
        times=np.concatenate([p.times for p in parts]),
        frequencies=parts[0].frequencies,
        density=np.concatenate([p.density for p in parts]),
        skipped=sum(p.skipped for p in parts),
        source=", ".join(p.source for p in parts),
    )


def bin_spectra(spectra: NDBCSpectra, *, hm0_width: float = 0.5, te_width: float = 1.0, spectrum: str = "bretschneider", gamma: float = 3.3) -> SeaStates:
    """The hours grouped into Hm0 x Te bins [k w, (k + 1) w); each occupied bin becomes one sea
    state with the band-wise mean spectrum of its hours, weighted by its share of the hours. Its
    Hm0 and Te are the mean spectrum's; Tp is its peak band's period. (``spectrum``/``gamma``
    only label the SeaStates; measured sea states are simulated from their spectra.)"""
    h, te = spectra.hm0, spectra.te
    ih, it = np.floor(h / hm0_width).astype(int), np.floor(te / te_width).astype(int)
    cells = sorted(set(zip(ih.tolist(), it.tolist())))
    mean, hours = [], []
    for a, b in cells:
        members = (ih == a) & (it == b)
        mean.append(spectra.density[members].mean(axis=0))
        hours.append(float(members.sum()))
    mean = np.array(mean)
    f = spectra.frequencies
    return SeaStates(
        hm0=hm0(f, mean),
        te=energy_period(f, mean),
        tp=1.0 / f[np.argmax(mean, axis=1)],
        weights=np.array(hours) / np.sum(hours),
        spectrum=spectrum,
        gamma=gamma,
        frequencies=f,
        spectra=mean,
        hours=np.array(hours),
        source=spectra.source,
    )
