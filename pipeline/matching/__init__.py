"""Online fleet map matching (HMM, fixed lag), precise segment crossings, routes, survey mode."""

from pipeline.matching.crossings import Crossing
from pipeline.matching.matcher import FleetMatcher, MatchConfig, Matched
from pipeline.matching.routes import RoutePath, path_from_sections, route_path

__all__ = ["Crossing", "FleetMatcher", "MatchConfig", "Matched", "RoutePath", "path_from_sections", "route_path"]
