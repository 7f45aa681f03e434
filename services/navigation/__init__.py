"""Navigation service: chooses where the vehicle flies next from the mapper's grid.

Algorithms (NavigationParams.algorithm): "target" (the thesis's target-based navigation, target.py),
"frontier" (information gain over path length, frontier.py), "tour" (frontier clusters and a global tour by
an asymmetric TSP, after FUEL, tour.py), "wall" and "opening" (the thesis's reactive baselines, wall.py /
opening.py).
"""

from __future__ import annotations


def make_navigator(algorithm: str, params=None):
    """The stateful map-based planner for `algorithm` ("target", "frontier" or "tour"), with its params
    dataclass."""
    if algorithm == "target":
        from quadscout.services.navigation.target import TargetNavigator

        return TargetNavigator(params)
    if algorithm == "frontier":
        from quadscout.services.navigation.frontier import FrontierNavigator

        return FrontierNavigator(params)
    if algorithm == "tour":
        from quadscout.services.navigation.tour import TourNavigator

        return TourNavigator(params)
    raise ValueError(f"no map-based navigator {algorithm!r}; expected 'target', 'frontier' or 'tour'")
