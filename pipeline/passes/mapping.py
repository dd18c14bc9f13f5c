"""The citywide map: GeoJSON (QGIS), an interactive offline HTML page, and a Zenoh queryable.

The page (``web/map.html`` + ``map.js`` + ``map.css``) runs on Leaflet, vendored in
``web/vendor/leaflet/`` with its licence and inlined into the one HTML file at write time: no CDN, no
network, works from ``file://``. Segments are canvas polylines coloured by LTA IRI class, each direction
offset to its right with arrows when zoomed in; legend and class filter, time-window filter (recomputed
from each segment's embedded usable-pass series), search by road name, details and a priorities list.
Street names as labels from zoom 16; the
details panel shows the trend per year and the last detected change (`busride.pipeline.passes.changes`),
and a "changed since" date filters by it. An OpenStreetMap basemap is offered as a checkbox, off by default. ``busride.app.mapserver`` serves the
same page live (``page_html(live=True)``), fed by :func:`page_collection` over HTTP. ``map.html?select=<id>``
selects a segment on load; ``?hide=<class,…>``, ``?from=`` / ``?to=`` / ``?changed=`` (YYYY-MM-DD) set the filters.
"""

from __future__ import annotations

import base64
import json
import math
import logging
import re
import threading
from pathlib import Path
from typing import Any

from busride import wire
from busride.core.output import json_safe, to_json
from busride.pipeline.passes.aggregate import DEFAULT_MIN_PASSES
from busride.pipeline.passes.changes import page_props
from busride.pipeline.science.ride_quality import LTA_CLASSES, LTA_THRESHOLDS
from busride.storage.segments import SegmentStore, SegmentStoreProtocol

log = logging.getLogger(__name__)

# LTA IRI classes (SCIENCE.md §6) and their colours (ColorBrewer RdYlGn, reversed; colour-blind safe order).
CLASS_COLOURS: dict[str, str] = {
    "good": "#1a9850",
    "average": "#91cf60",
    "marginal": "#fee08b",
    "poor": "#fc8d59",
    "bad": "#d73027",
    "unmeasured": "#9e9e9e",
}
CLASS_LABELS = {
    "good": "good (IRI < 2.5)", "average": "average (2.5–3.5)", "marginal": "marginal (3.5–4.5)",
    "poor": "poor (4.5–6.0)", "bad": "bad (> 6.0 m/km)", "unmeasured": "not measured yet",
}
MAP_PREFIX = wire.MAP_PREFIX  # busride/v1/map: the key lives with the others in busride.wire.keys


def map_class(props: dict[str, Any]) -> str:
    return props.get("lta_class") if props.get("measured") and props.get("lta_class") else "unmeasured"


def feature_collection(store: SegmentStoreProtocol) -> dict[str, Any]:
    """Every segment of the store with its aggregate properties (segments without passes too)."""
    return _feature_collection(store.segments(), {a.segment_id: a for a in store.aggregates()})


def _feature_collection(segments: list[Any], aggs: dict[str, Any]) -> dict[str, Any]:
    feats = []
    for s in segments:
        a = aggs.get(s.segment_id)
        props: dict[str, Any] = {
            "segment_id": s.segment_id, "road_name": s.road_name, "road_class": s.road_class,
            "direction": s.direction, "chainage_from_m": s.chainage_from_m, "chainage_to_m": s.chainage_to_m,
            "length_m": s.length_m,
        }
        if a is not None:
            props.update({k: v for k, v in a.properties.items() if k not in ("flag_counts",)})
            props["updated_at"] = a.updated_at
        props.setdefault("passes", 0)
        props.setdefault("measured", False)
        props["map_class"] = map_class(props)
        feats.append({"type": "Feature", "id": s.segment_id, "geometry": s.geometry, "properties": props})
    return {"type": "FeatureCollection", "features": feats}


def geojson_lines(fc: dict[str, Any]) -> str:
    """A FeatureCollection as valid GeoJSON with one feature per line: the C encoder (an indented dump
    of a city takes seconds), and a file that diffs and greps by segment."""
    feats = fc["features"]
    body = ",\n".join(compact_json(f) for f in feats)
    return '{"type":"FeatureCollection","features":[\n' + body + ("\n" if feats else "") + "]}\n"


def geojson_text(store: SegmentStoreProtocol) -> str:
    return to_json(feature_collection(store))


# Inside <script> the HTML parser looks for "</script", "<!--" and "<script" whatever JSON says; a road
# name "<!--<script>" would swallow the rest of the page. "<", ">" and "&" only ever occur inside JSON
# strings, so writing them as \u escapes keeps the JSON identical and the markup inert. U+2028/2029
# are valid in JSON strings but were line terminators in older JavaScript: escaped too.
_SCRIPT_ESCAPES = (("<", "\\u003c"), (">", "\\u003e"), ("&", "\\u0026"), ("\u2028", "\\u2028"), ("\u2029", "\\u2029"))


def compact_json(obj: Any) -> str:
    """JSON without whitespace, NaN/inf as null (the page's and the HTTP API's data). The C encoder
    first; only data that holds a NaN pays for the recursive clean."""
    try:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False)
    except (ValueError, TypeError):
        return json.dumps(json_safe(obj), separators=(",", ":"), allow_nan=False)


def script_json(obj: Any, compact: bool = False) -> str:
    """JSON text safe to embed in an HTML ``<script>`` element (any string content stays data)."""
    text = compact_json(obj) if compact else to_json(obj)
    for raw, esc in _SCRIPT_ESCAPES:
        text = text.replace(raw, esc)
    return text


WEB_DIR = Path(__file__).with_name("web")
LEAFLET_DIR = WEB_DIR / "vendor" / "leaflet"
# The page's own classes: the LTA ones, then "too few passes" (dashed) and "no usable passes".
PAGE_COLOURS = {**{c: CLASS_COLOURS[c] for c in LTA_CLASSES}, "few": "#707070", "unmeasured": CLASS_COLOURS["unmeasured"]}
PAGE_LABELS = {**{c: CLASS_LABELS[c] for c in LTA_CLASSES}, "few": f"too few passes (1–{DEFAULT_MIN_PASSES - 1})",
               "unmeasured": "no usable passes yet"}
OSM_TILES = {"url": "https://tile.openstreetmap.org/{z}/{x}/{y}.png",
             "attribution": "© OpenStreetMap contributors (openstreetmap.org/copyright)"}
#: Properties the page uses (the rest of the aggregate stays in segments.geojson and the exports).
PAGE_PROPS = ("segment_id", "road_name", "road_class", "direction", "chainage_from_m", "chainage_to_m", "length_m",
              "iri_m_per_km", "iri_ci_low", "iri_ci_high", "lta_class", "ride_quality_class", "passes",
              "passes_total", "buses", "first_seen_s", "last_seen_s", "trend_iri_per_month", "speed_kmh",
              "measured", "map_class", "updated_at")
SERIES_MAX = 500  # usable passes per segment embedded for the time window (the most recent ones)
_ROUND = {"iri_m_per_km": 2, "iri_ci_low": 2, "iri_ci_high": 2, "trend_iri_per_month": 3, "speed_kmh": 1,
          "chainage_from_m": 1, "chainage_to_m": 1, "length_m": 1, "first_seen_s": 0, "last_seen_s": 0}


def _series(passes: list[Any]) -> dict[str, dict[str, Any]]:
    by: dict[str, list[tuple[int, float]]] = {}
    for ps in passes:
        if ps.iri_m_per_km is not None and ps.iri_m_per_km == ps.iri_m_per_km:
            by.setdefault(ps.segment_id, []).append((int(ps.t_enter_ns // 10**9), round(float(ps.iri_m_per_km), 2)))
    out = {}
    for sid, rows in by.items():
        rows.sort()
        rows = rows[-SERIES_MAX:]
        out[sid] = {"pass_t": [t for t, _ in rows], "pass_iri": [v for _, v in rows]}
    for sid, extra in page_props(passes).items():  # trend per year and the last change (docs/map.md §5)
        out.setdefault(sid, {}).update(extra)
    return out


def _in_bbox(geom: dict[str, Any] | None, bbox: tuple[float, float, float, float]) -> bool:
    lines = (geom or {}).get("coordinates") or []
    if (geom or {}).get("type") == "LineString":
        lines = [lines]
    xs = [c[0] for ln in lines for c in ln]
    ys = [c[1] for ln in lines for c in ln]
    return bool(xs) and min(xs) <= bbox[2] and max(xs) >= bbox[0] and min(ys) <= bbox[3] and max(ys) >= bbox[1]


def page_collection(store: SegmentStoreProtocol, since: float | None = None,
                    bbox: tuple[float, float, float, float] | None = None) -> dict[str, Any]:
    """The page's data: segments with the properties it shows and their usable-pass series (for the
    time window), compact. ``since`` (unix s of the store's ``updated_at``): only segments whose
    aggregate changed at/after it (the live page's poll); ``bbox`` (lon/lat min, max): only segments
    touching it. ``meta.updated_to`` is what to pass as the next ``since``."""
    if since is None:
        return _page_collection(store, store.segments(), {a.segment_id: a for a in store.aggregates()},
                                _series(store.passes(usable_only=True)), None, bbox)
    aggs = {a.segment_id: a for a in store.changed_since(since)}
    segs = [s for s in (store.segment(sid) for sid in sorted(aggs)) if s is not None]
    series = _series([ps for sid in sorted(aggs) for ps in store.passes(sid, usable_only=True)])
    return _page_collection(store, segs, aggs, series, since, bbox)


def _page_collection(store: SegmentStoreProtocol, segs: list[Any], aggs: dict[str, Any], series: dict[str, Any],
                     since: float | None, bbox: tuple[float, float, float, float] | None) -> dict[str, Any]:
    feats = []
    t_min, t_max, upd = None, None, since or 0.0
    for s in segs:
        if bbox is not None and not _in_bbox(s.geometry, bbox):
            continue
        a = aggs.get(s.segment_id)
        full: dict[str, Any] = {"segment_id": s.segment_id, "road_name": s.road_name, "road_class": s.road_class,
                                "direction": s.direction, "chainage_from_m": s.chainage_from_m,
                                "chainage_to_m": s.chainage_to_m, "length_m": s.length_m}
        if a is not None:
            full.update(a.properties)
            full["updated_at"] = a.updated_at
            upd = max(upd, a.updated_at)
        full.setdefault("passes", 0)
        full.setdefault("passes_total", full["passes"])
        full.setdefault("measured", False)
        full["map_class"] = map_class(full)
        props = {k: full.get(k) for k in PAGE_PROPS}
        for k, v in props.items():
            if isinstance(v, float) and not math.isfinite(v):
                props[k] = None  # JSON has no NaN
        for k, nd in _ROUND.items():
            if isinstance(props.get(k), float):
                props[k] = round(props[k], nd) if nd else int(props[k])
        props.update(series.get(s.segment_id, {}))
        for t in props.get("pass_t", ())[:1] + props.get("pass_t", ())[-1:]:
            t_min, t_max = (t if t_min is None else min(t_min, t)), (t if t_max is None else max(t_max, t))
        feats.append({"type": "Feature", "id": s.segment_id, "geometry": s.geometry, "properties": props})
    meta = {"segments": len(feats), "passes": store.pass_count(), "updated_to": upd, "t_min": t_min, "t_max": t_max,
            "min_passes": DEFAULT_MIN_PASSES}
    return {"type": "FeatureCollection", "meta": meta, "features": feats}


def _inline_css(css: str, base: Path) -> str:
    """Leaflet's CSS names its images relatively (url(images/x.png)): inline them as data: URIs so the
    one HTML file needs nothing beside it."""
    def data_uri(m: re.Match) -> str:
        f = base / m.group(1)
        return f"url(data:image/png;base64,{base64.b64encode(f.read_bytes()).decode()})" if f.is_file() else m.group(0)
    return re.sub(r"url\((images/[\w.-]+\.png)\)", data_uri, css)


def _page_config(live: bool, poll_s: float) -> dict[str, Any]:
    return {"colours": PAGE_COLOURS, "labels": PAGE_LABELS, "dashed": ["few"], "min_passes": DEFAULT_MIN_PASSES,
            "lta_thresholds": [[c, t] for c, t in zip(LTA_CLASSES, (*LTA_THRESHOLDS, 1e9))],
            "tiles": OSM_TILES, "live": live, "poll_s": poll_s}


def page_html(data: dict[str, Any] | None, live: bool = False, poll_s: float = 2.0) -> str:
    """The one-file page: Leaflet, the app and (static) the data inline. ``live``: no data inside;
    the page loads and polls ``api/segments.geojson`` relative to its own URL."""
    parts = {
        "LEAFLET_CSS": _inline_css((LEAFLET_DIR / "leaflet.css").read_text(encoding="utf-8"), LEAFLET_DIR),
        "MAP_CSS": (WEB_DIR / "map.css").read_text(encoding="utf-8"),
        "LEAFLET_JS": (LEAFLET_DIR / "leaflet.js").read_text(encoding="utf-8"),
        "MAP_JS": (WEB_DIR / "map.js").read_text(encoding="utf-8"),
        "CFG": script_json(_page_config(live, poll_s)),
        "DATA": script_json(data, compact=True),
    }
    template = (WEB_DIR / "map.html").read_text(encoding="utf-8")
    # one pass over the template: inserted text (code, data) is never searched for placeholders
    return re.sub(r"__([A-Z_]+)__", lambda m: parts[m.group(1)], template)


def html_text(store: SegmentStoreProtocol) -> str:
    return page_html(page_collection(store))


def write_map(store: SegmentStoreProtocol, out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``segments.geojson`` and ``map.html`` into out_dir (created)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    segs, aggs = store.segments(), {a.segment_id: a for a in store.aggregates()}
    fc = _feature_collection(segs, aggs)
    gj, html = out / "segments.geojson", out / "map.html"
    gj.write_text(geojson_lines(fc), encoding="utf-8")
    page = _page_collection(store, segs, aggs, _series(store.passes(usable_only=True)), None, None)
    html.write_text(page_html(page), encoding="utf-8")
    return gj, html


class MapQueryable:
    """Serves the live map on ``busride/v1/map/**``:

    * ``…/map/geojson``            the FeatureCollection
    * ``…/map/segment/<id>``       one segment: properties + its pass history
    * ``…/map/worst?n=10``         the n roughest measured segments
    * ``…/map/changed?since=T``    aggregates changed since unix time T
    Replies are JSON (encoding application/json). A bad query gets ``reply_err`` with the reason.
    """

    def __init__(self, session: Any, store: SegmentStoreProtocol, prefix: str = MAP_PREFIX) -> None:
        # Our own connection: zenoh calls the handler on its threads; SQLite WAL lets us read
        # while the pipeline writes.
        self._store = SegmentStore(store.path) if isinstance(store, SegmentStore) else store
        self._own = isinstance(store, SegmentStore)
        self._lock = threading.Lock()
        self.prefix = prefix.rstrip("/")
        self._q = session.declare_queryable(f"{self.prefix}/**", self._handle)

    def _answer(self, key: str, params: Any) -> Any:
        rest = key[len(self.prefix) + 1:] if key.startswith(self.prefix + "/") else ""
        if rest == "geojson":
            return feature_collection(self._store)
        if rest.startswith("segment/"):
            sid = rest[len("segment/"):]
            seg = self._store.segment(sid)
            if seg is None:
                raise LookupError(f"no segment {sid!r}")
            agg = self._store.aggregate(sid)
            from busride.pipeline.passes.exports import passes_rows
            return {"segment_id": sid, "road_name": seg.road_name, "geometry": seg.geometry,
                    "aggregate": agg.properties if agg else None, "passes": passes_rows(self._store, sid)}
        if rest == "worst":
            n = int(params.get("n") or 10)
            return {"worst": [a.properties for a in self._store.worst(n)]}
        if rest == "changed":
            t = float(params.get("since") or 0)
            return {"changed": [dict(a.properties, updated_at=a.updated_at) for a in self._store.changed_since(t)]}
        raise LookupError(f"unknown map query {key!r} (try {self.prefix}/geojson, /segment/<id>, /worst?n=10, /changed?since=T)")

    def _handle(self, query: Any) -> None:
        key = str(query.key_expr)
        try:
            with self._lock:
                body = self._answer(key, query.parameters)
            query.reply(key, to_json(body).encode(), encoding="application/json")
        except (LookupError, ValueError) as exc:
            query.reply_err(str(exc).encode())
        except Exception as exc:  # keep serving: a failed query must not kill the queryable
            log.exception("map query %s failed", key)
            query.reply_err(f"internal error: {exc}".encode())

    def close(self) -> None:
        self._q.undeclare()
        if self._own:
            self._store.close()


def serve_map_queryable(session: Any, store: SegmentStoreProtocol, prefix: str = MAP_PREFIX) -> MapQueryable:
    return MapQueryable(session, store, prefix)
