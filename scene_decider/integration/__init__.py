"""Adapters from other perception/localization/map conventions to scene_decider's Scene (docs/integration.md).

Modules:
    cartesian   Cartesian tracked objects + lane centrelines -> Scene (map matching with shapely)
    horizon     the perception range a stack must cover for the safety gate's RSS distances
"""
