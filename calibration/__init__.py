"""Microscope vision for cellsim: from a bright-field micrograph to the simulator's scene.

Implements Section II-B and Fig. 3 of the paper, and the identification of the mechanical
parameters from manipulation data:

* :mod:`calibration.synth` — synthetic micrographs of a held oocyte with exact ground truth;
* :mod:`calibration.detect` — steps 1-4: cytoplasm, holding pipette, injection pipette, zona;
* :mod:`calibration.polar_body` — step 5: a small U-Net (torch) and a classical fallback;
* :mod:`calibration.pipeline` — the whole pipeline (``calibration.pipeline.detect``; not
  re-exported here, so that ``calibration.detect`` stays the module of steps 1-4), per-step
  status, overlay, scene (step 6), folders and videos;
* :mod:`calibration.abstract` — the 80 x 80 abstract frame of Fig. 3(q) for a detected scene;
* :mod:`calibration.fit` — the rotation threshold that rotate/no-rotate events identify.

Image coordinates are pixels with x right and y down (OpenCV); angles are in the world convention
(counter-clockwise from three o'clock, y up), see ``DESIGN.md``.
"""

from calibration.detect import (
    Cytoplasm,
    DetectionError,
    HoldingPipette,
    InjectionPipette,
    Zona,
    detect_cytoplasm,
    detect_holding_pipette,
    detect_injection_pipette,
    detect_zona,
)
from calibration.pipeline import (
    Detection,
    detect_video,
    draw_overlay,
    load_image,
    scene_from_detection,
)
from calibration.polar_body import PolarBody, detect_polar_body, detect_polar_body_classical
from calibration.synth import SynthImage, SynthStyle, synthesize

__all__ = [
    "Cytoplasm",
    "Detection",
    "DetectionError",
    "HoldingPipette",
    "InjectionPipette",
    "PolarBody",
    "SynthImage",
    "SynthStyle",
    "Zona",
    "detect_cytoplasm",
    "detect_holding_pipette",
    "detect_injection_pipette",
    "detect_polar_body",
    "detect_polar_body_classical",
    "detect_video",
    "detect_zona",
    "draw_overlay",
    "load_image",
    "scene_from_detection",
    "synthesize",
]
