"""Calibration tables: Table 8 as shipped, the speed policy at every edge, sigma, fitting, files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from busride.pipeline.science.calibration import (
    PAPER_TABLE8, SPEED_ABOVE, SPEED_BELOW, SPEED_EXTRAPOLATED, SPEED_OK, CalibrationTable, fit_table,
)


def test_table8_values_as_published():
    t = PAPER_TABLE8
    assert t.speeds_kmh == (10, 20, 30, 40, 50, 60, 70, 80)
    assert t.b1 == (0.04, 0.08, 0.11, 0.14, 0.17, 0.19, 0.22, 0.26)
    assert t.r2 == (0.73, 0.79, 0.82, 0.82, 0.81, 0.82, 0.82, 0.80)
    assert t.b2 is None and "Table 8" in t.source


def test_b1_at_bins_and_between():
    t = PAPER_TABLE8
    np.testing.assert_allclose(t.b1_at(t.speeds_kmh), t.b1)
    # log-log between bins: b1 = b1_i · (v / v_i)^p with p = ln(b1_i+1 / b1_i) / ln(v_i+1 / v_i)
    assert float(t.b1_at(45)) == pytest.approx(0.14 * (45 / 40) ** (np.log(0.17 / 0.14) / np.log(50 / 40)))
    assert float(t.b1_at(72.5)) == pytest.approx(0.22 * (72.5 / 70) ** (np.log(0.26 / 0.22) / np.log(80 / 70)))
    assert 0.155 < float(t.b1_at(45)) < 0.17                # above the linear chord (a power < 1 is concave)
    assert t.b1_at([40.0, 41.0]).shape == (2,)


def test_ratio_results_at_bin_centres_are_unchanged_by_the_log_log_interpolation():
    t = PAPER_TABLE8
    v = np.asarray(t.speeds_kmh)
    bri = np.linspace(0.2, 1.2, v.size)
    iri, _ = t.iri_from_bri(bri, v)
    np.testing.assert_array_equal(iri, bri / np.asarray(t.b1))                     # bit for bit
    np.testing.assert_allclose(iri, bri / np.interp(v, v, t.b1), rtol=1e-15)       # = the linear policy's
    mid = v[:-1] + 5.0            # between bins: the power law through the two bins, not the chord
    b = np.asarray(t.b1)
    np.testing.assert_allclose(t.b1_at(mid), b[:-1] * (mid / v[:-1]) ** (np.log(b[1:] / b[:-1]) / np.log(v[1:] / v[:-1])))


def _interp_reference(t: CalibrationTable, values, speed_kmh, loglog=False):
    """`CalibrationTable._interp` as it was written first (its conversions on every call)."""
    v = np.asarray(speed_kmh, dtype=float)
    ok = (v >= t.v_min) & (v <= t.v_max)
    xs, ys = np.asarray(t.speeds_kmh), np.asarray(values)
    at_bin = np.isin(v, xs)
    exact = np.interp(v, xs, ys)
    if loglog:
        with np.errstate(divide="ignore", invalid="ignore"):
            v = np.log(np.where(v > 0, v, np.nan))
        xs, ys = np.log(xs), np.log(ys)
    y = np.interp(v, xs, ys)
    if len(xs) >= 2:
        slope = (ys[-1] - ys[-2]) / (xs[-1] - xs[-2])
        y = np.where(v > xs[-1], ys[-1] + slope * (v - xs[-1]), y)
    if loglog:
        y = np.where(at_bin, exact, np.exp(y))
    return np.where(ok, y, np.nan)


def test_the_interpolation_with_cached_nodes_is_the_first_one_bit_for_bit():
    rng = np.random.default_rng(5)
    field = PAPER_TABLE8.with_(sigma_rel=(0.1, 0.11, 0.12, 0.1, 0.09, 0.08, 0.1, 0.12), b1_se_rel=(0.02,) * 8,
                               min_speed_kmh=5.0)
    one_bin = CalibrationTable(speeds_kmh=(30.0,), b1=(0.1,), r2=(0.8,))
    for t in (PAPER_TABLE8, field, one_bin):
        for values, loglog in [(t.b1, True), (t.r2, False), (t.sigma_rel, False), (t.b1_se_rel, False)]:
            if values is None:
                continue
            for trial in range(600):
                n = int(rng.integers(1, 6))
                kind = trial % 4
                v = (rng.uniform(-5.0, 120.0, n) if kind == 0 else
                     np.asarray(t.speeds_kmh)[rng.integers(0, len(t.speeds_kmh), n)] if kind == 1 else
                     np.full(n, np.nan) if kind == 2 else rng.uniform(-5.0, 120.0, (2, n)))
                if trial % 9 == 0:
                    v = float(np.ravel(v)[0])
                got, ref = t._interp(values, v, loglog), _interp_reference(t, values, v, loglog)
                assert np.shape(got) == np.shape(ref)
                np.testing.assert_array_equal(got, ref)


def test_speed_policy_edges():
    t = PAPER_TABLE8
    v = np.array([0.0, 5.0, 9.999, 10.0, 80.0, 80.001, 85.0, 90.0, 90.001, 120.0, np.nan])
    b1 = t.b1_at(v)
    flags = list(t.speed_flag(v))
    assert flags == [SPEED_BELOW] * 3 + [SPEED_OK] * 2 + [SPEED_EXTRAPOLATED] * 3 + [SPEED_ABOVE] * 2 + [SPEED_BELOW]
    assert np.all(np.isnan(b1[:3])) and np.all(np.isnan(b1[8:]))
    assert b1[3] == pytest.approx(0.04) and b1[4] == pytest.approx(0.26)
    # above 80: the last bin pair's power law continues, to 90 km/h
    p = np.log(0.26 / 0.22) / np.log(80 / 70)
    assert b1[6] == pytest.approx(0.26 * (85 / 80) ** p) and b1[7] == pytest.approx(0.26 * (90 / 80) ** p)


def test_policy_is_configurable():
    t = PAPER_TABLE8.with_(min_speed_kmh=5.0, max_extrapolate_kmh=0.0)
    assert float(t.b1_at(5.0)) == pytest.approx(0.04)     # below the first bin: clamped value
    assert np.isnan(t.b1_at(80.5))


def test_iri_from_bri_and_sigma_from_r2():
    t = PAPER_TABLE8
    iri, sig = t.iri_from_bri(np.array([0.315, 0.63, 0.9]), 40.0)
    np.testing.assert_allclose(iri, [2.25, 4.5, 6.428571], rtol=1e-6)
    # uncentred R² = 1/(1+s²) for multiplicative scatter: s = sqrt(1/0.82 - 1)
    np.testing.assert_allclose(sig / iri, np.sqrt(1 / 0.82 - 1), rtol=1e-9)
    iri, sig = t.iri_from_bri([0.5, 0.5, 0.5], [5.0, 60.0, 100.0])
    assert np.isnan(iri[0]) and np.isnan(iri[2]) and np.isnan(sig[0])
    assert iri[1] == pytest.approx(0.5 / 0.19)
    iri, _ = t.iri_from_bri(0.0, 40.0)
    assert float(iri) == 0.0


def test_intercept_table():
    t = CalibrationTable(speeds_kmh=[40], b1=[0.088], b2=[0.054], r2=[0.882], r2_definition="centred")
    iri, _ = t.iri_from_bri([0.054 + 0.088 * 3, 0.01], 40)
    assert iri[0] == pytest.approx(3.0)
    assert iri[1] == 0.0     # below the intercept: clipped at 0, never negative


def _synthetic(b1_true: dict[float, float], n: int = 400, scatter: float = 0.1, seed: int = 0):
    rng = np.random.default_rng(seed)
    iri, bri, v = [], [], []
    for speed, b1 in b1_true.items():
        x = rng.uniform(1.0, 8.0, n)
        iri.append(x)
        bri.append(b1 * x * (1 + scatter * rng.normal(size=n)))
        v.append(speed + rng.uniform(-4.9, 4.9, n))
    return np.concatenate(bri), np.concatenate(iri), np.concatenate(v)


def test_fit_table_recovers_known_b1_and_scatter():
    truth = {20.0: 0.08, 40.0: 0.14, 60.0: 0.19}
    bri, iri, v = _synthetic(truth, scatter=0.1)
    t = fit_table(bri, iri, v, speeds_kmh=[20, 40, 60], source="synthetic", bus_type="test")
    np.testing.assert_allclose(t.b1, list(truth.values()), rtol=0.02)
    np.testing.assert_allclose(t.sigma_rel, 0.1, rtol=0.15)
    assert t.n_points == (400, 400, 400)
    assert t.r2_definition == "uncentred" and t.b2 is None
    # uncentred R² of multiplicative scatter s: 1/(1+s²)
    np.testing.assert_allclose(t.r2, 1 / (1 + 0.1**2), atol=0.01)
    # the measured sigma is what iri_from_bri uses
    iri_hat, sig = t.iri_from_bri(0.14 * 4, 40)
    assert float(iri_hat) == pytest.approx(4.0, rel=0.02)
    assert float(sig) == pytest.approx(float(iri_hat) * t.sigma_rel[1], rel=1e-9)


def test_fit_table_exact_and_r2_is_uncentred():
    x = np.array([1.0, 2.0, 3.0, 4.0])
    y = np.array([0.12, 0.27, 0.40, 0.58])
    t = fit_table(y, x, 40.0, [40.0])
    b1 = np.dot(x, y) / np.dot(x, x)
    assert t.b1[0] == pytest.approx(b1)
    assert t.r2[0] == pytest.approx(1 - np.sum((y - b1 * x) ** 2) / np.sum(y**2))
    ti = fit_table(y, x, 40.0, [40.0], intercept=True)
    slope, icpt = np.polyfit(x, y, 1)
    assert ti.b1[0] == pytest.approx(slope) and ti.b2[0] == pytest.approx(icpt)
    assert ti.r2[0] == pytest.approx(np.corrcoef(x, y)[0, 1] ** 2)


def test_fit_table_bins_and_errors():
    bri, iri, v = _synthetic({20.0: 0.08, 40.0: 0.14})
    t = fit_table(bri, iri, v, speeds_kmh=[20, 30, 40])
    assert t.speeds_kmh == (20.0, 40.0) and "30" in t.notes
    # bin edges: [c - w/2, c + w/2)
    t2 = fit_table([0.1, 0.2, 0.3, 9.0], [1.0, 2.0, 3.0, 1.0], [35.0, 40.0, 44.99, 45.0], [40.0], min_points=3)
    assert t2.n_points == (3,) and t2.b1[0] == pytest.approx(0.1)
    with pytest.raises(ValueError, match="no speed bin"):
        fit_table(bri, iri, v, speeds_kmh=[70])
    with pytest.raises(ValueError, match="same length"):
        fit_table([1.0, 2.0], [1.0], [40.0, 40.0], [40])


def test_json_round_trip_and_csv(tmp_path):
    bri, iri, v = _synthetic({20.0: 0.08, 40.0: 0.14})
    t = fit_table(bri, iri, v, speeds_kmh=[20, 40], source="synthetic", bus_type="12 m")
    p = tmp_path / "cal.json"
    t.save(p)
    assert CalibrationTable.load(p) == t
    PAPER_TABLE8.save(p)
    assert CalibrationTable.load(p) == PAPER_TABLE8
    assert json.loads(p.read_text())["schema"] == "busride.calibration/1"
    lines = PAPER_TABLE8.to_csv().splitlines()
    assert lines[0] == "speed_kmh,b1,b2,r2,sigma_rel,n_points"
    assert lines[4].startswith("40.0,0.14,,0.82,")
    assert len(lines) == 9


def test_load_errors(tmp_path):
    with pytest.raises(ValueError, match="no such"):
        CalibrationTable.load(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text('{"speeds_kmh": [10, 20],\n "b1": [0.1,')
    with pytest.raises(ValueError, match="line 2"):
        CalibrationTable.load(bad)
    bad.write_text(json.dumps({"speeds_kmh": [10, 20], "b1": [0.1]}))
    with pytest.raises(ValueError, match="lacks r2"):
        CalibrationTable.load(bad)
    bad.write_text(json.dumps({"speeds_kmh": [10, 20], "b1": [0.1], "r2": [0.5, 0.5]}))
    with pytest.raises(ValueError, match="b1 has 1 values"):
        CalibrationTable.load(bad)


def test_load_calibration_by_name_and_path(tmp_path):
    from busride.pipeline.science.calibration import load_calibration

    assert load_calibration("paper") is PAPER_TABLE8 and load_calibration("Table8") is PAPER_TABLE8
    PAPER_TABLE8.save(tmp_path / "t.json")
    assert load_calibration(tmp_path / "t.json") == PAPER_TABLE8 == load_calibration(str(tmp_path / "t.json"))
    with pytest.raises(ValueError, match=r"nope\.json: no such file .*paper"):
        load_calibration(tmp_path / "nope.json")
    with pytest.raises(ValueError, match="a folder"):
        load_calibration(tmp_path)
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match=r"list\.json: not a calibration table \(a JSON object"):
        load_calibration(tmp_path / "list.json")
    (tmp_path / "empty.json").write_text("{}")
    with pytest.raises(ValueError, match=r"empty\.json: not a calibration table \(calibration table lacks speeds_kmh"):
        load_calibration(tmp_path / "empty.json")


_GOOD = PAPER_TABLE8.to_dict()


@pytest.mark.parametrize(
    "change, message",
    [
        ({"b1": [0.04, 0.08, 0.11, float("inf"), 0.17, 0.19, 0.22, 0.26]}, "b1 at 40 km/h is inf; every b1 must be finite and > 0"),
        ({"b1": [0.04, 0.08, 0.11, float("nan"), 0.17, 0.19, 0.22, 0.26]}, "every b1 must be"),
        ({"b1": [0.04, 0.08, 0.0, 0.14, 0.17, 0.19, 0.22, 0.26]}, "every b1 must be"),
        ({"r2": [0.73, float("nan"), 0.82, 0.82, 0.81, 0.82, 0.82, 0.80]}, "r2 at 20 km/h is nan; every r2 must be finite and in \\(0, 1\\]"),
        ({"r2": [0.73, 0.79, 0.0, 0.82, 0.81, 0.82, 0.82, 0.80]}, "r2 at 30 km/h is 0.0"),
        ({"r2": [0.73, 0.79, 0.82, 1.5, 0.81, 0.82, 0.82, 0.80]}, "r2 at 40 km/h is 1.5"),
        ({"b2": [0, 0, 0, 0, float("-inf"), 0, 0, 0]}, "b2 at 50 km/h is -inf; every b2 must be finite"),
        ({"sigma_rel": [0.1] * 7 + [-0.1]}, "sigma_rel at 80 km/h is -0.1"),
        ({"speeds_kmh": [10, 20, 30, 40, 50, 60, 70, float("nan")]}, "speeds_kmh must be positive"),
        ({"speeds_kmh": [0, 20, 30, 40, 50, 60, 70, 80]}, "speeds_kmh must be positive"),
        ({"interval_m": 0}, "interval_m is 0; it must be finite and > 0"),
        ({"max_extrapolate_kmh": float("nan")}, "max_extrapolate_kmh is nan"),
    ],
)
def test_load_calibration_refuses_unusable_tables(tmp_path, change, message):
    from busride.pipeline.science.calibration import load_calibration

    p = tmp_path / "bad.json"
    p.write_text(json.dumps({**_GOOD, **change}))  # NaN/Infinity: what Python's json writes for them
    with pytest.raises(ValueError, match=rf"^{tmp_path}/bad\.json: .*{message}"):
        load_calibration(p)
    with pytest.raises(ValueError, match=message):
        CalibrationTable.load(p)  # the same loader


@pytest.mark.parametrize(
    "kw",
    [
        dict(speeds_kmh=[20, 10], b1=[0.1, 0.1], r2=[1, 1]),
        dict(speeds_kmh=[10, 20], b1=[0.1, -0.1], r2=[1, 1]),
        dict(speeds_kmh=[], b1=[], r2=[]),
        dict(speeds_kmh=[10], b1=[0.1], r2=[1], r2_definition="adjusted"),
    ],
)
def test_invalid_tables(kw):
    with pytest.raises(ValueError):
        CalibrationTable(**kw)


@pytest.mark.parametrize("change, message", [
    ({"b1": (0.1, float("inf"))}, "b1 at 20 km/h is inf; every b1 must be finite and > 0"),
    ({"r2": (0.8, float("nan"))}, "r2 at 20 km/h is nan; every r2 must be finite and in (0, 1]"),
    ({"sigma_rel": (0.3, float("nan"))}, "sigma_rel at 20 km/h is nan; every sigma_rel must be finite and >= 0"),
])
def test_save_refuses_what_load_would_refuse_and_writes_nothing(tmp_path, change, message):
    """Issue 12: a fitted table with "b1": [Infinity] was written, then taken by survey as IRI 0 everywhere."""
    from busride.pipeline.science.calibration import CalibrationError

    t = CalibrationTable(speeds_kmh=(10, 20), b1=(0.1, 0.2), r2=(0.8, 0.8)).with_(**change)
    p = tmp_path / "cal.json"
    with pytest.raises(CalibrationError) as e:
        t.save(p)
    assert str(e.value) == f"{p}: not written: {message}" and not p.exists()


def test_fit_table_overflow_is_a_named_unusable_bin_without_warnings(recwarn):
    from busride.pipeline.science.calibration import check_usable

    t = fit_table([1.0, 1.0, 1.0], [1e-300, 2e-300, 3e-300], 30.0, speeds_kmh=[30])  # IRI² underflows: b1 = inf
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]
    with pytest.raises(ValueError, match=r"^fit: b1 at 30 km/h is inf; every b1 must be finite and > 0$"):
        check_usable(t, "fit")


def test_load_a_file_that_is_not_utf8(tmp_path):
    from busride.pipeline.science.calibration import load_calibration

    p = tmp_path / "cal.json"
    p.write_bytes(b'{"b1"\xff}')
    with pytest.raises(ValueError, match=r"cal.json is not UTF-8 text \(byte 0xff at offset 5\)$"):
        load_calibration(p)


def test_a_field_tables_b1_se_is_carried_into_every_iri_sigma():
    from busride.pipeline.science.calibration import CalibrationTable

    base = CalibrationTable((20.0, 40.0), (0.08, 0.14), (0.9, 0.9), sigma_rel=(0.10, 0.10))
    field = base.with_(b1_se_rel=(0.03, 0.03), n_segments=(12, 12))
    bri, v = np.array([0.3, 0.6]), np.array([20.0, 40.0])
    iri0, sig0 = base.iri_from_bri(bri, v)
    iri1, sig1 = field.iri_from_bri(bri, v)
    assert np.array_equal(iri0, iri1) and np.array_equal(sig0, iri0 * 0.10)      # no SE: exactly as before
    assert np.allclose(sig1, iri1 * np.hypot(0.10, 0.03))
