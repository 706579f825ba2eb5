"""Render stage: synthetic test footage from the simulation, with exact ground truth.

``clip`` (the ejection clip: scene, drawing, writer, truth files), ``board`` (a ChArUco
calibration clip), ``quads`` (loose ArUco quads for detector tests). Render uses the model and
the rig files; it never imports the track stage (and track never imports render).
"""

from pipeline.render.clip import (DEFAULT_SCENE, Occlusion, RenderResult, build_scene, centre_errors,
                                  fit_marker_centre, load_look, parse_occlusion, render, still_frame)

__all__ = ["DEFAULT_SCENE", "Occlusion", "RenderResult", "build_scene", "centre_errors", "fit_marker_centre",
           "load_look", "parse_occlusion", "render", "still_frame"]
