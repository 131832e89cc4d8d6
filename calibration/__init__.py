"""Microscope vision for cellsim: from a real micrograph to the simulator's scene.

Implements Section II-B and Fig. 3 of the paper for real microscope images, and the
identification of the mechanical parameters from manipulation data:

* :mod:`calibration.synth` — synthetic micrographs (bright field, Hoffman modulation contrast,
  DIC) of held oocytes with exact ground truth and label maps;
* :mod:`calibration.detect` — the structures detection finds and the checks of its input;
* :mod:`calibration.cell` — steps 1 and 4: the cytoplasm and the zona pellucida;
* :mod:`calibration.glass` — steps 2 and 3: the holding and the injection pipette;
* :mod:`calibration.polar_body` — step 5: the polar body, or "none here";
* :mod:`calibration.pipeline` — the whole pipeline (``calibration.pipeline.detect``), per-step
  status and confidence, scale estimation, overlay and scene (step 6);
* :mod:`calibration.track` — tracking through the frames of a rotation video;
* :mod:`calibration.abstract` — the 80 x 80 abstract frame of Fig. 3(q) for a detected scene;
* :mod:`calibration.loop` — vision in the loop: the agent observes what the pipeline reads from
  a micrograph rendered of the simulator's state;
* :mod:`calibration.fit` — the rotation threshold that rotate/no-rotate events identify.

Image coordinates are pixels with x right and y down (OpenCV); angles are in the world convention
(counter-clockwise from three o'clock, y up). The polar body's angle is measured about the
cytoplasm's centre.
"""

from calibration.cell import find_cytoplasm, find_zona
from calibration.detect import (
    Cytoplasm,
    DetectionError,
    HoldingPipette,
    InjectionPipette,
    Zona,
)
from calibration.glass import find_holding_pipette, find_injection_pipette
from calibration.pipeline import (
    Detection,
    draw_overlay,
    estimate_scale,
    load_image,
    scene_from_detection,
)
from calibration.polar_body import PolarBody, find_polar_body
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
    "draw_overlay",
    "estimate_scale",
    "find_cytoplasm",
    "find_holding_pipette",
    "find_injection_pipette",
    "find_polar_body",
    "find_zona",
    "load_image",
    "scene_from_detection",
    "synthesize",
]
