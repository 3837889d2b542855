"""Synthetic sequences: textured scenes, a pinhole camera on known paths, exact ground truth (TUM layout)."""

from hetslam.sim.scenarios import (
    CAMERA,
    SCENARIOS,
    SimulatorError,
    build_scene,
    corridor_start_revisit,
    kidnap_frames,
    look_at,
    orbit_start_revisit,
    render_scenario,
    scenario_poses,
    settings_text,
)

__all__ = ["CAMERA", "SCENARIOS", "SimulatorError", "build_scene", "corridor_start_revisit", "kidnap_frames", "look_at",
           "orbit_start_revisit", "render_scenario", "scenario_poses", "settings_text"]
