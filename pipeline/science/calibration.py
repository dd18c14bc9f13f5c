"""BRI → IRI calibration tables: the speed-binned regressions ``BRI = b1(v) · IRI (+ b2)`` as data.

The paper (SCIENCE.md §5, Table 8) gives b1 and R² in 10 km/h bins from 10 to 80 km/h for
100 m intervals, fitted through the origin. ``PAPER_TABLE8`` ships those numbers; ``fit_table``
re-derives a table from (BRI, IRI, speed) triples (``busride calibrate`` feeds it simulated ones);
a field calibration against a survey is ``calibration_fit.fit_ratio_table`` (segments as the unit).

Speed policy of ``b1_at`` (the paper gives only the bins; see docs/ride-metrics.md):

* between bins: linear interpolation in speed. b1 grows almost linearly with speed over the whole
  table (0.04 → 0.26, 0.0031 per km/h ± 25 %), so a straight line between neighbours is within the
  tabulated rounding (±0.005).
* below the first bin (``min_speed_kmh``, default 10 km/h): refused (NaN, flag
  ``below_min_speed``). At walking pace the vibration vanishes (b1 → 0), BRI is dominated by
  engine/door/braking events rather than the road, and dividing by a small b1 amplifies noise.
  Clamping to b1(10) would silently under-estimate IRI; a refused pass is visible.
* above the last bin: linear extrapolation of the last segment for at most
  ``max_extrapolate_kmh`` (default 10 km/h, i.e. to 90 km/h; flag ``extrapolated``), refused
  beyond (flag ``above_max_speed``). City buses rarely exceed 80 km/h; a short extrapolation
  follows the table's own trend, clamping would bias IRI high by ~10 % at 90 km/h.

Uncertainty (``iri_sigma``): the residual of a through-origin fit scales with the signal
(multiplicative error ``BRI = b1·IRI·(1 + η)``, var η = s²). With the *uncentred* R² that
zero-intercept regressions report (R² = 1 − SSE/Σ BRI², what Excel LINEST with const = FALSE,
R's ``lm(y ~ 0 + x)`` and numpy's through-origin fit give), E[SSE]/E[Σ BRI²] = s²/(1 + s²), so
``s = sqrt(1/R² − 1)`` and ``iri_sigma = s · iri``. For Table 8 that is 0.47–0.61 — the
uncentred R² of ≈0.8 is a wide scatter. A table fitted by ``fit_table`` also stores the measured
``sigma_rel`` (RMS relative residual), which is used instead when present.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, fields, replace
from functools import lru_cache
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from busride.core.errors import UserError
from busride.core.textfile import NotUtf8Error, read_utf8


class CalibrationError(UserError, ValueError):
    """A calibration table that cannot be loaded or used (missing, not JSON, not a table, unusable values)."""

__all__ = ["CALIBRATION_NAMES", "CalibrationTable", "PAPER_TABLE8", "check_usable", "fit_table", "load_calibration", "SPEED_OK", "SPEED_EXTRAPOLATED", "SPEED_BELOW", "SPEED_ABOVE"]

SCHEMA = "busride.calibration/1"
SPEED_OK = "ok"
SPEED_EXTRAPOLATED = "extrapolated"
SPEED_BELOW = "below_min_speed"
SPEED_ABOVE = "above_max_speed"


def _tuple(v: ArrayLike | None) -> tuple[float, ...] | None:
    return None if v is None else tuple(float(x) for x in np.asarray(v, dtype=float).ravel())


@lru_cache(maxsize=64)
def _nodes(speeds: tuple[float, ...], values: tuple[float, ...], loglog: bool
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float | None]:
    """A table column as `CalibrationTable._interp` uses it, built once per (speeds, values): the
    bins and values, the interpolation's nodes (their logs for log-log) and the slope of the last
    segment (None for a one-bin table). Per pass these conversions cost more than the interpolation."""
    x0, y0 = np.asarray(speeds, dtype=float), np.asarray(values, dtype=float)
    xs, ys = (np.log(x0), np.log(y0)) if loglog else (x0, y0)
    slope = float((ys[-1] - ys[-2]) / (xs[-1] - xs[-2])) if len(xs) >= 2 else None
    for a in (x0, y0, xs, ys):
        a.flags.writeable = False   # shared by every call (the cache): read-only
    return x0, y0, xs, ys, slope


@dataclass(frozen=True)
class CalibrationTable:
    """Speed bins and their BRI = b1·IRI (+ b2) regression coefficients."""

    speeds_kmh: tuple[float, ...]
    b1: tuple[float, ...]                      # m/s² per (m/km)
    r2: tuple[float, ...]                      # coefficient of determination per bin (see r2_definition)
    b2: tuple[float, ...] | None = None        # intercept, m/s² (None: through the origin)
    source: str = ""
    bus_type: str = ""
    notes: str = ""
    interval_m: float = 100.0                  # road interval the regression was fitted on
    r2_definition: str = "uncentred"           # "uncentred" (1 − SSE/Σy²) or "centred" (1 − SSE/Σ(y−ȳ)²)
    sigma_rel: tuple[float, ...] | None = None  # measured RMS relative residual per bin, if known
    n_points: tuple[int, ...] | None = None
    min_speed_kmh: float | None = None         # below: refused (default: first bin)
    max_extrapolate_kmh: float = 10.0          # above the last bin: extrapolate this far, then refuse
    # The fit's own uncertainty per bin (field calibration, `calibration_fit`): the standard error of
    # log b1 (= relative SE of b1), segments as the unit. None (absent in JSON): unknown, e.g. Table 8
    # or a table written before it existed; `b1_se_rel_at` then gives 0 and `b1_se_known` is False.
    b1_se_rel: tuple[float, ...] | None = None
    n_segments: tuple[int, ...] | None = None  # surveyed segments behind each bin (field calibration)

    def __post_init__(self) -> None:
        object.__setattr__(self, "speeds_kmh", _tuple(self.speeds_kmh))
        object.__setattr__(self, "b1", _tuple(self.b1))
        object.__setattr__(self, "r2", _tuple(self.r2))
        object.__setattr__(self, "b2", _tuple(self.b2))
        object.__setattr__(self, "sigma_rel", _tuple(self.sigma_rel))
        object.__setattr__(self, "b1_se_rel", _tuple(self.b1_se_rel))
        for name in ("n_points", "n_segments"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, tuple(int(x) for x in getattr(self, name)))
        n = len(self.speeds_kmh)
        if n < 1:
            raise ValueError("a calibration table needs at least one speed bin")
        for name in ("b1", "r2", "b2", "sigma_rel", "n_points", "b1_se_rel", "n_segments"):
            v = getattr(self, name)
            if v is not None and len(v) != n:
                raise ValueError(f"calibration table: {name} has {len(v)} values for {n} speeds")
        v = np.asarray(self.speeds_kmh)
        if not np.all(np.isfinite(v)) or np.any(v <= 0) or np.any(np.diff(v) <= 0):
            raise ValueError("calibration table: speeds_kmh must be positive and strictly increasing")
        if not np.all(np.asarray(self.b1) > 0):
            raise ValueError("calibration table: every b1 must be > 0")
        if self.r2_definition not in ("uncentred", "centred"):
            raise ValueError("calibration table: r2_definition must be 'uncentred' or 'centred'")

    # --- the speed policy ---------------------------------------------------------------------

    @property
    def v_min(self) -> float:
        return float(self.speeds_kmh[0] if self.min_speed_kmh is None else self.min_speed_kmh)

    @property
    def v_max(self) -> float:
        return float(self.speeds_kmh[-1] + self.max_extrapolate_kmh)

    def speed_flag(self, speed_kmh: ArrayLike) -> np.ndarray:
        """Per speed: "ok", "extrapolated", "below_min_speed" or "above_max_speed" (NaN → below)."""
        v = np.asarray(speed_kmh, dtype=float)
        out = np.full(v.shape, SPEED_OK, dtype=object)
        out[v > self.speeds_kmh[-1]] = SPEED_EXTRAPOLATED
        out[v > self.v_max] = SPEED_ABOVE
        out[~(v >= self.v_min)] = SPEED_BELOW
        return out

    def _interp(self, values: tuple[float, ...], speed_kmh: ArrayLike, loglog: bool = False) -> np.ndarray:
        v = np.asarray(speed_kmh, dtype=float)
        ok = (v >= self.v_min) & (v <= self.v_max)
        x0, y0, xs, ys, slope = _nodes(self.speeds_kmh, values, loglog)
        if loglog:  # b1 grows as a power of speed (model tables ≈ v^0.54): straight in log-log
            at_bin = (v[..., None] == x0).any(axis=-1)  # bin centres: the table's own value, bit for bit
            exact = np.interp(v, x0, y0)
            with np.errstate(divide="ignore", invalid="ignore"):
                v = np.log(np.where(v > 0, v, np.nan))
        y = np.interp(v, xs, ys)
        if slope is not None:  # extrapolate the last segment above the table
            y = np.where(v > xs[-1], ys[-1] + slope * (v - xs[-1]), y)
        if loglog:
            y = np.where(at_bin, exact, np.exp(y))
        return np.where(ok, y, np.nan)

    def b1_at(self, speed_kmh: ArrayLike) -> np.ndarray:
        """b1 at each speed under the documented policy (NaN where refused): log-log interpolation
        between bins (a power law per bin pair) and its continuation above the last bin; the bin
        values themselves are returned exactly at the bin centres."""
        return self._interp(self.b1, speed_kmh, loglog=True)

    def b2_at(self, speed_kmh: ArrayLike, b1: np.ndarray | None = None) -> np.ndarray:
        """The intercept at each speed (0 through the origin, NaN where refused). ``b1``: ``b1_at``
        of the same speeds, if the caller has it (a table through the origin needs only its NaNs)."""
        if self.b2 is None:
            return np.where(np.isnan(self.b1_at(speed_kmh) if b1 is None else b1), np.nan, 0.0)
        return self._interp(self.b2, speed_kmh)

    def sigma_rel_at(self, speed_kmh: ArrayLike) -> np.ndarray:
        """Relative 1-σ of an IRI estimate: measured sigma_rel, else sqrt(1/R² − 1) (uncentred R²)."""
        if self.sigma_rel is not None:
            return self._interp(self.sigma_rel, speed_kmh)
        # With a centred R² the relative scatter also depends on the IRI spread, which the table
        # does not hold; the same formula is then an upper bound (centred R² ≤ uncentred R²).
        r2 = np.clip(self._interp(self.r2, speed_kmh), 1e-6, 1.0)
        return np.sqrt(1.0 / r2 - 1.0)

    def iri_from_bri(self, bri: ArrayLike, speed_kmh: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """(IRI, 1-σ IRI) in m/km from BRI (m/s²) at ``speed_kmh``; NaN where the speed is refused.

        The 1-σ is the per-pass scatter (``sigma_rel_at``) and, for a table that knows it (a field
        calibration), the fit's own relative SE added in quadrature (``b1_se_rel_at``; issue 15: the
        calibration's uncertainty carried into every IRI). Tables without it are unchanged, bit for bit."""
        bri = np.asarray(bri, dtype=float)
        b1 = self.b1_at(speed_kmh)
        b2 = self.b2_at(speed_kmh, b1)
        iri = np.maximum((bri - b2) / b1, 0.0)
        iri = np.where(np.isnan(b1) | np.isnan(bri), np.nan, iri)
        rel = self.sigma_rel_at(speed_kmh)
        if self.b1_se_known:
            rel = np.hypot(rel, self.b1_se_rel_at(speed_kmh))
        return iri, iri * rel

    @property
    def b1_se_known(self) -> bool:
        """Whether the table carries its fit's standard error (field calibrations do)."""
        return self.b1_se_rel is not None

    def b1_se_rel_at(self, speed_kmh: ArrayLike) -> np.ndarray:
        """Relative standard error of b1 at each speed (NaN where refused; 0 where unknown).

        Between nodes the SEs are interpolated linearly: the SE of any weighted mean of two bin
        estimates is at most the same-weighted mean of their SEs, whatever their correlation, so
        this is an upper bound. Unknown (``b1_se_rel`` None) is 0: nothing to carry."""
        if self.b1_se_rel is None:
            return np.where(np.isnan(self.b1_at(speed_kmh)), np.nan, 0.0)
        return np.maximum(self._interp(self.b1_se_rel, speed_kmh), 0.0)

    # --- persistence ---------------------------------------------------------------------------

    def to_dict(self) -> dict:
        d: dict[str, object] = {"schema": SCHEMA}
        for f in fields(self):
            v = getattr(self, f.name)
            if v is None and f.name in _OPTIONAL_KEYS:
                continue  # absent = unknown: tables without them stay byte-identical to before
            d[f.name] = list(v) if isinstance(v, tuple) else v
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "CalibrationTable":
        if d.get("schema", SCHEMA) != SCHEMA:
            raise ValueError(f"unknown calibration schema {d.get('schema')!r} (expected {SCHEMA})")
        names = {f.name for f in fields(cls)}
        missing = [k for k in ("speeds_kmh", "b1", "r2") if k not in d]
        if missing:
            raise ValueError(f"calibration table lacks {', '.join(missing)}")
        return cls(**{k: v for k, v in d.items() if k in names})

    def save(self, path: str | Path) -> None:
        """Write the JSON table `load_calibration` reads. A table it would refuse (`check_usable`:
        a non-finite or non-positive coefficient) is refused here too, with the same
        ``CalibrationError``, and nothing is written."""
        try:
            check_usable(self, f"{path}: not written")
        except ValueError as exc:
            raise CalibrationError(str(exc)) from None
        Path(path).write_text(json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> "CalibrationTable":
        """Read a JSON table: `load_calibration` (the one loader; raises ValueError("<path>: what is wrong"))."""
        return load_calibration(path)

    def to_csv(self) -> str:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["speed_kmh", "b1", "b2", "r2", "sigma_rel", "n_points"])
        for i, v in enumerate(self.speeds_kmh):
            w.writerow([
                v, self.b1[i],
                "" if self.b2 is None else self.b2[i],
                self.r2[i],
                f"{float(self.sigma_rel_at(v)):.6g}" if self.v_min <= v else "",
                "" if self.n_points is None else self.n_points[i],
            ])
        return buf.getvalue()

    def with_(self, **changes) -> "CalibrationTable":
        return replace(self, **changes)


#: Keys written only when known (added after schema 1 was in use; old readers ignore them).
_OPTIONAL_KEYS = frozenset({"b1_se_rel", "n_segments"})


PAPER_TABLE8 = CalibrationTable(
    speeds_kmh=(10, 20, 30, 40, 50, 60, 70, 80),
    b1=(0.04, 0.08, 0.11, 0.14, 0.17, 0.19, 0.22, 0.26),
    r2=(0.73, 0.79, 0.82, 0.82, 0.81, 0.82, 0.82, 0.80),
    source="Nguyen, Lechner, Wong, Tan (2019), Road Materials and Pavement Design, "
           "doi:10.1080/14680629.2019.1625806, Table 8 (field-measured profiles, 100 m intervals)",
    bus_type="12 m single-deck city bus (paper Table 5 quarter-bus, seat above rear axle)",
    notes="BRI = b1*IRI through the origin; R2 as published (assumed uncentred, zero-intercept fit)",
)


#: Names `load_calibration` accepts instead of a path.
CALIBRATION_NAMES = {"paper": PAPER_TABLE8, "table8": PAPER_TABLE8}


def check_usable(table: CalibrationTable, where: str = "calibration table") -> CalibrationTable:
    """``table`` if the pipeline can map BRI to IRI with it, else one ``ValueError("<where>: …")``.

    Beyond what the constructor checks (bins positive and increasing, b1 > 0): every coefficient
    finite (an inf b1 gives IRI 0 everywhere, a NaN b2 or R² gives NaN everywhere, silently), R² in
    (0, 1] (it sets the IRI uncertainty: sqrt(1/R² − 1)), measured relative scatter ≥ 0, and the
    speed policy's limits positive. A table fitted in the field with too few points in a bin has
    such holes: refit with more passes or drop the bin."""
    def need(name: str, values: tuple[float, ...] | None, ok, rule: str) -> None:
        if values is None:
            return
        v = np.asarray(values, dtype=float)
        wrong = ~np.isfinite(v) | ~ok(v)
        if wrong.any():
            i = int(np.flatnonzero(wrong)[0])
            raise ValueError(f"{where}: {name} at {table.speeds_kmh[i]:g} km/h is {float(v[i])!r}; every {name} must be {rule}")

    need("b1", table.b1, lambda v: v > 0, "finite and > 0")
    need("r2", table.r2, lambda v: (v > 0) & (v <= 1), "finite and in (0, 1]")
    need("b2", table.b2, lambda v: v == v, "finite")
    need("sigma_rel", table.sigma_rel, lambda v: v >= 0, "finite and >= 0")
    need("b1_se_rel", table.b1_se_rel, lambda v: v >= 0, "finite and >= 0")
    for name, strict in (("interval_m", True), ("min_speed_kmh", True), ("max_extrapolate_kmh", False)):
        x = getattr(table, name)
        if x is not None and not (math.isfinite(float(x)) and (float(x) > 0 if strict else float(x) >= 0)):
            raise ValueError(f"{where}: {name} is {x!r}; it must be finite and {'>' if strict else '>='} 0")
    return table


def load_calibration(path_or_name: str | Path) -> CalibrationTable:
    """The one way to get a calibration table from a user: a JSON file written by
    ``busride calibrate`` / :meth:`CalibrationTable.save`, or a name: ``paper`` (alias ``table8``)
    for the paper's Table 8 (`PAPER_TABLE8`).

    Refuses, with one ``ValueError("<path>: what is wrong")``: a missing file, invalid JSON, a
    file that is not a table, and a table the pipeline cannot use (`check_usable`: non-finite or
    non-positive coefficients). The CLI turns it into its one-line error."""
    key = str(path_or_name).strip().lower()
    if key in CALIBRATION_NAMES and not Path(path_or_name).exists():
        return CALIBRATION_NAMES[key]
    p = Path(path_or_name)
    names = ", ".join(CALIBRATION_NAMES)
    if p.is_dir():
        raise CalibrationError(f"{p}: a folder, not a calibration table (give a JSON file or one of: {names})")
    try:
        text = read_utf8(p)
    except FileNotFoundError:
        raise CalibrationError(f"{p}: no such file (a calibration table is a JSON file or one of: {names})") from None
    except NotUtf8Error as exc:
        raise CalibrationError(str(exc)) from None
    except OSError as exc:
        raise CalibrationError(f"{p}: cannot read ({exc.strerror or exc})") from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CalibrationError(f"{p} line {exc.lineno}: not valid JSON ({exc.msg})") from None
    if not isinstance(d, dict):
        raise CalibrationError(f"{p}: not a calibration table (a JSON object expected, found {type(d).__name__})")
    try:
        table = CalibrationTable.from_dict(d)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f"{p}: not a calibration table ({exc})") from None
    return check_usable(table, str(p))


def _bin_fit(x: np.ndarray, y: np.ndarray, intercept: bool) -> tuple[float, float, float, float]:
    """(b1, b2, r2, sigma_rel) of y = b1 x (+ b2) by least squares."""
    if intercept:
        A = np.c_[x, np.ones_like(x)]
        (b1, b2), *_ = np.linalg.lstsq(A, y, rcond=None)
        yhat = b1 * x + b2
        sst = float(np.sum((y - y.mean()) ** 2))
    else:
        b1 = float(np.dot(x, y) / np.dot(x, x))
        b2 = 0.0
        yhat = b1 * x
        sst = float(np.dot(y, y))
    sse = float(np.sum((y - yhat) ** 2))
    r2 = 1.0 - sse / sst if sst > 0 else float("nan")
    pos = yhat > 0
    sigma = float(np.sqrt(np.mean(((y[pos] - yhat[pos]) / yhat[pos]) ** 2))) if pos.any() else float("nan")
    return float(b1), float(b2), float(r2), sigma


def fit_table(
    bri: ArrayLike,
    iri: ArrayLike,
    speed_kmh: ArrayLike,
    speeds_kmh: ArrayLike,
    bin_width_kmh: float = 10.0,
    *,
    intercept: bool = False,
    min_points: int = 3,
    source: str = "",
    bus_type: str = "",
    notes: str = "",
    interval_m: float = 100.0,
) -> CalibrationTable:
    """Fit ``BRI = b1·IRI`` (through the origin, or with intercept b2) per speed bin.

    A sample belongs to the bin of centre v when ``v − w/2 ≤ speed < v + w/2``. Through the origin
    b1 = Σ IRI·BRI / Σ IRI² and R² is the uncentred 1 − SSE/Σ BRI² (what zero-intercept
    regressions report, as in the paper's Table 8); with ``intercept=True`` the ordinary centred
    R² is used. Bins with fewer than ``min_points`` samples or no positive b1 are left out (named in
    ``notes``); ValueError if none is left or the inputs are malformed.
    """
    y = np.asarray(bri, dtype=float).ravel()
    x = np.asarray(iri, dtype=float).ravel()
    v = np.broadcast_to(np.asarray(speed_kmh, dtype=float), np.shape(bri)).ravel()
    if not (len(x) == len(y) == len(v)):
        raise ValueError(f"bri, iri and speed_kmh must have the same length ({len(y)}, {len(x)}, {len(v)})")
    finite = np.isfinite(x) & np.isfinite(y) & np.isfinite(v)
    x, y, v = x[finite], y[finite], v[finite]
    centres = np.asarray(speeds_kmh, dtype=float).ravel()
    rows = []
    skipped = []
    for c in centres:
        m = (v >= c - bin_width_kmh / 2) & (v < c + bin_width_kmh / 2)
        if m.sum() < max(min_points, 2 if intercept else 1) or not np.any(x[m] != 0):
            skipped.append(f"{c:g}")
            continue
        with np.errstate(all="ignore"):  # a degenerate bin over/underflows to inf/NaN: check_usable names it, no warning here
            b1, b2, r2, sig = _bin_fit(x[m], y[m], intercept)
        if not b1 > 0:
            skipped.append(f"{c:g}")
            continue
        rows.append((c, b1, b2, r2, sig, int(m.sum())))
    if not rows:
        raise ValueError("no speed bin has enough (BRI, IRI) points to fit")
    cols = list(zip(*rows))
    note = notes
    if skipped:
        note = (note + "; " if note else "") + f"bins without enough data: {', '.join(skipped)} km/h"
    return CalibrationTable(
        speeds_kmh=cols[0], b1=cols[1], b2=cols[2] if intercept else None, r2=cols[3],
        sigma_rel=cols[4], n_points=cols[5], source=source, bus_type=bus_type, notes=note,
        interval_m=interval_m, r2_definition="centred" if intercept else "uncentred",
    )
