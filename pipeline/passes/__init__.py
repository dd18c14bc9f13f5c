"""Passes: per-bus windowing, BRI/IRI per 100 m pass, aggregation, map, exports, survey."""
