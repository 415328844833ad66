"""The ``postprocess`` config section (registered with :func:`btfrig.config.register_section`).

Every field has a default (:data:`btfrig.postprocess.shots.DEFAULT_SETTINGS`), so a config
may omit the section; ``btfrig postprocess`` options override it.
"""

from __future__ import annotations

from btfrig.config import Field, Section, register_section
from btfrig.postprocess.raw import DEMOSAIC_METHODS
from btfrig.postprocess.shots import DEFAULT_SETTINGS as D
from btfrig.postprocess.shots import SHOT_PATHS

__all__ = ["POSTPROCESS"]

POSTPROCESS = Section({
    "resolution": Field(int, default=D["resolution"], range=(1, 16384), doc="normtexture side, texels"),
    "dtype": Field(str, default=D["dtype"], choices=("float16", "float32"), doc="stack dtype"),
    "demosaic": Field(str, default=D["demosaic"], choices=DEMOSAIC_METHODS,
                      doc="bilinear (own, exact-linear, fastest) or LibRaw linear | ahd | dcb | vng"),
    "white_resolution": Field(int, default=D["white_resolution"], range=(1, 4096),
                              doc="white reference maps are kept at this side (smooth), texels"),
    "chart_resolution": Field(int, default=D["chart_resolution"], range=(32, 4096),
                              doc="the chart shot is resampled at this side to average its patches"),
    "min_markers": Field(int, default=D["min_markers"], range=(1, 8), doc="fewer detected markers: flagged"),
    "max_pose_error_deg": Field(float, default=D["max_pose_error_deg"], range=(0.0, 90.0), above=0.0,
                                doc="measured vs commanded view direction beyond this: flagged"),
    "max_residual_px": Field(float, default=D["max_residual_px"], range=(0.0, 100.0), above=0.0,
                             doc="RMS marker-corner residual beyond this: flagged"),
    "max_registration_error_texels": Field(float, default=D["max_registration_error_texels"], range=(0.0, 100.0),
                                           above=0.0,
                                           doc="estimated registration error beyond this: flagged (grazing)"),
    "max_samples": Field(int, default=D["max_samples"], range=(1, 64), doc="supersamples per texel axis, at most"),
    "noise_floor": Field(float, default=D["noise_floor"], range=(0.0, 0.5),
                         doc="HDR: exposures below this fraction of full scale get no weight"),
    "edge_blend_texels": Field(int, default=D["edge_blend_texels"], range=(0, 8192),
                               doc="linear edge blending band for tileability (0: off)"),
    "colour_methods": Field(list, default=D["colour_methods"], items=str,
                            doc="candidate colour corrections (btfrig.postprocess.colourcal.METHODS); [] = default"),
    "lamp_spectrum": Field(str, default=D["lamp_spectrum"], nullable=True,
                           doc="chart reference illuminant (CIE name, '5500K', '3200K-blackbody'); null: sim.lamp or D65"),
    "chart_reflectances": Field(str, default=D["chart_reflectances"], nullable=True,
                                doc="the chart's reference: a btfrig.charts preset or the lab's CGATS/CSV file; "
                                    "null: sim.chart, else ColorChecker N Ohta"),
    "workers": Field(int, default=D["workers"], range=(1, 256), doc="Dask worker processes (1: in-process)"),
    "shot_path": Field(str, default=D["shot_path"], choices=SHOT_PATHS,
                       doc="region (only the pixels the normtexture reads; bilinear only) or full-frame (reference)"),
    "pose_fit_above_deg": Field(float, default=D["pose_fit_above_deg"], range=(0.0, 90.0),
                                doc="views steeper than this (deg) are registered by the pose prior refined by "
                                    "the marker images, when the run's rig gives a prior"),
    "pose_prior_sigma_deg": Field(float, default=D["pose_prior_sigma_deg"], range=(0.0, 45.0), above=0.0,
                                  doc="how far the commanded pose may be off (deg, the rig's positioning error): "
                                      "the fit's search range and the prior's stated uncertainty"),
    "noise": Field(bool, default=D["noise"],
                   doc="write the per-texel noise estimate (the stack's noise array, btfrig.postprocess.noise)"),
}, doc="Postprocessing: raw shots to registered, colour-calibrated normtextures.")

register_section("postprocess", POSTPROCESS)
