"""How well detection agrees with hand labels of real micrographs and with synthetic truth.

Two kinds of reference:

* **hand-labelled real micrographs**: a folder with a ``labels.json`` (one entry per image:
  ``local_name``, ``um_per_px`` and ``labels`` with ``cytoplasm`` (``center_px``, ``radius_px``,
  ``center_unc_px``, ``radius_unc_px``), ``zona`` (``center_px``, ``axes_px``, ``center_unc_px``,
  ``axes_unc_px``), ``holding_pipette`` (``tip_face_x_px``, ``unc_px``), ``injection_pipette``
  (``tip_px``, ``unc_px``) and ``polar_body`` (``center_px``, ``unc_px``), each null when absent).
  One rule decides: a labelled structure passes when it is found and each of its errors is at
  most twice its label's uncertainty plus 10 % of the labelled cytoplasm radius; a structure
  reported where the label is null is a false positive. :func:`score_labelled` applies it;
* **synthetic truth** (:mod:`calibration.synth`): :func:`synthetic_errors` gives each error in
  micrometres, per cent or degrees.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from calibration.pipeline import angle_error_deg
from cellsim.errors import CellsimError

__all__ = ["STRUCTURES", "load_labels", "score_labelled", "synthetic_errors"]

STRUCTURES = ("cytoplasm", "zona", "holding_pipette", "injection_pipette", "polar_body")
"""The labelled structures, in the order of the tables."""


def load_labels(folder: str | Path) -> list[dict[str, Any]]:
    """The entries of a labelled folder's ``labels.json``.

    Parameters
    ----------
    folder : path-like
        Folder holding the images and ``labels.json``.

    Returns
    -------
    list of dict

    Raises
    ------
    CellsimError
        If ``labels.json`` is missing or not valid JSON.
    """
    p = Path(folder) / "labels.json"
    try:
        return list(json.loads(p.read_text(encoding="utf-8")))
    except OSError as exc:
        raise CellsimError(f"cannot read {str(p)!r}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise CellsimError(f"{str(p)!r} is not valid JSON: {exc}") from None


def _angle_about(p: Any, c: Any) -> float:
    """World angle [deg] of image point ``p`` about ``c`` (image y down)."""
    return math.degrees(math.atan2(-(p[1] - c[1]), p[0] - c[0]))


def _errors(key: str, det: Mapping[str, Any], lab: Mapping[str, Any], r_cyto: float) -> dict:
    """Errors of one found, labelled structure, each with its tolerance [px]."""
    tol = 0.1 * r_cyto
    if key == "cytoplasm":
        e_c = math.dist(det["center_px"], lab["center_px"])
        e_r = det["radius_px"] - lab["radius_px"]
        return {
            "center_px": (e_c, 2 * lab["center_unc_px"] + tol),
            "radius_px": (abs(e_r), 2 * lab["radius_unc_px"] + tol),
            "center_pct": 100 * e_c / r_cyto,
            "radius_pct": 100 * e_r / lab["radius_px"],
        }
    if key == "zona":
        da, la = sorted(det["axes_px"], reverse=True), sorted(lab["axes_px"], reverse=True)
        e_c = math.dist(det["center_px"], lab["center_px"])
        e_a = max(abs(x - y) for x, y in zip(da, la, strict=True))
        return {
            "center_px": (e_c, 2 * lab["center_unc_px"] + tol),
            "axes_px": (e_a, 2 * lab["axes_unc_px"] + tol),
            "axes_pct": 100 * max(abs(x - y) / y for x, y in zip(da, la, strict=True)),
        }
    if key == "holding_pipette":
        return {"face_px": (abs(det["bbox_px"][2] - lab["tip_face_x_px"]), 2 * lab["unc_px"] + tol)}
    if key == "injection_pipette":
        return {"tip_px": (math.dist(det["tip_px"], lab["tip_px"]), 2 * lab["unc_px"] + tol)}
    return {"center_px": (math.dist(det["center_px"], lab["center_px"]), 2 * lab["unc_px"] + tol)}


def score_labelled(detection: Mapping[str, Any], entry: Mapping[str, Any]) -> dict[str, dict]:
    """Score one detection (its JSON mapping) against one labelled image.

    Parameters
    ----------
    detection : Mapping
        :meth:`calibration.pipeline.Detection.to_dict` of the image.
    entry : Mapping
        The image's entry of ``labels.json``.

    Returns
    -------
    dict
        For every structure of :data:`STRUCTURES`: ``labelled``, ``found``, ``pass`` (None when
        not labelled), ``false_positive`` and its errors (``(error, tolerance)`` pairs in
        pixels, plus per-cent errors; the polar body also ``angle_deg``, both angles about the
        labelled cytoplasm centre).
    """
    labels = entry["labels"]
    r_cyto = float(labels["cytoplasm"]["radius_px"])
    c_lab = labels["cytoplasm"]["center_px"]
    out: dict[str, dict] = {}
    for key in STRUCTURES:
        lab, det = labels.get(key), detection.get(key)
        res: dict[str, Any] = {"labelled": lab is not None, "found": det is not None}
        res["false_positive"] = lab is None and det is not None
        if lab is None or det is None:
            res["pass"] = None if lab is None else False
            out[key] = res
            continue
        res.update(_errors(key, det, lab, r_cyto))
        if key == "polar_body":
            res["angle_deg"] = angle_error_deg(
                _angle_about(det["center_px"], c_lab), _angle_about(lab["center_px"], c_lab)
            )
        pairs = [v for v in res.values() if isinstance(v, tuple)]
        res["pass"] = all(err <= tol for err, tol in pairs)
        out[key] = res
    return out


def synthetic_errors(detection: Any, truth: Mapping[str, Any]) -> dict[str, float]:
    """Errors of a detection against a synthetic image's truth.

    Parameters
    ----------
    detection : calibration.pipeline.Detection
        The detection.
    truth : Mapping
        :attr:`calibration.synth.SynthImage.truth`.

    Returns
    -------
    dict
        Only for structures both found and true: ``cyto_center_um``, ``cyto_radius_um``,
        ``zona_axes_pct`` (largest semi-axis error), ``hold_face_um``, ``tip_um``, ``pb_deg``
        (angle about the cytoplasm centre).
    """
    s = float(truth["um_per_px"])
    e: dict[str, float] = {}
    c, t = detection.cytoplasm, truth.get("cytoplasm")
    if c is not None and t is not None:
        e["cyto_center_um"] = math.dist(c.center_px, t["center_px"]) * s
        e["cyto_radius_um"] = abs(c.radius_px - t["radius_px"]) * s
    z, t = detection.zona, truth.get("zona")
    if z is not None and t is not None:
        pairs = zip(z.axes_px, t["axes_px"], strict=True)
        e["zona_axes_pct"] = 100 * max(abs(x / y - 1) for x, y in pairs)
    h, t = detection.holding_pipette, truth.get("holding_pipette")
    if h is not None and t is not None:
        e["hold_face_um"] = abs(h.bbox_px[2] - t["bbox_px"][2]) * s
    n, t = detection.injection_pipette, truth.get("injection_pipette")
    if n is not None and t is not None:
        e["tip_um"] = math.dist(n.tip_px, t["tip_px"]) * s
    p, t = detection.polar_body, truth.get("polar_body")
    if p is not None and t is not None:
        e["pb_deg"] = angle_error_deg(p.angle_deg, t["angle_deg"])
    return e
