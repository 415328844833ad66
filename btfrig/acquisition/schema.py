"""The ``acquisition`` config section: what to measure, how to expose it, which calibration shots.

Registered with :func:`btfrig.config.register_section` on import (``load_config`` imports it).
Every field has a default, so a config may omit the section entirely.
"""

from __future__ import annotations

from btfrig.config import Field, Section, register_section

__all__ = ["ACQUISITION"]


def _check_exposure(d, fail):
    if d["min_s"] > d["max_s"]:
        fail("min_s", f"{d['min_s']} > max_s {d['max_s']}")
    if not d["min_s"] <= d["exposure_s"] <= d["max_s"]:
        fail("exposure_s", f"{d['exposure_s']} outside [min_s, max_s] = [{d['min_s']}, {d['max_s']}]")
    if d["underexposed_level"] >= d["saturation_level"]:
        fail("underexposed_level", "must be below saturation_level")


EXPOSURE = Section({
    "policy": Field(str, default="auto", choices=("auto", "fixed"),
                    doc="auto: test shots choose a fixed exposure or a bracket; fixed: use exposure_s"),
    "exposure_s": Field(float, default=0.01, range=(1e-5, 60.0),
                        doc="seconds; the fixed exposure, or the first test-shot exposure of auto"),
    "gain": Field(float, default=1.0, range=(1.0, 64.0), doc="linear gain, 1 = base ISO"),
    "min_s": Field(float, default=1e-4, range=(1e-5, 60.0), doc="shortest exposure auto may choose, s"),
    "max_s": Field(float, default=2.0, range=(1e-5, 60.0), doc="longest exposure auto may choose, s"),
    "max_brackets": Field(int, default=3, range=(1, 3), doc="at most this many exposures per shot"),
    "bracket_ratio": Field(float, default=8.0, range=(1.5, 256.0),
                           doc="preferred ratio between successive bracket exposures"),
    "saturation_level": Field(float, default=0.98, range=(0.1, 1.0),
                              doc="a pixel is saturated at or above this fraction of (white - black)"),
    "underexposed_level": Field(float, default=0.02, range=(0.0, 0.5),
                                doc="a pixel is underexposed below this fraction of (white - black)"),
    "saturated_max_frac": Field(float, default=0.005, range=(0.0, 1.0),
                                doc="largest allowed saturated pixel fraction at the brightest configuration"),
    "underexposed_max_frac": Field(float, default=0.05, range=(0.0, 1.0),
                                   doc="largest allowed underexposed pixel fraction at the darkest configuration"),
    "target_level": Field(float, default=0.8, range=(0.1, 1.0),
                          doc="auto aims the (1 - saturated_max_frac) quantile at this fraction of range"),
    "roi_frac": Field(float, default=0.5, range=(0.05, 1.0),
                      doc="statistics over the central roi_frac x roi_frac of the frame (the sample)"),
    "test_configs": Field(int, default=2, range=(1, 8),
                          doc="test shots at this many brightest and this many darkest configurations"),
    "max_iterations": Field(int, default=6, range=(1, 20), doc="test-shot rounds per configuration"),
    "strategy": Field(str, default="global", choices=("global", "bracket", "per-configuration"),
                      doc="global: one set of exposures for the run (the auto-exposure's); bracket: the global "
                          "bracket of max_brackets exposures at every shot; per-configuration: each sample shot "
                          "exposed for its own predicted signal, bracketed where its dark end misses target_snr "
                          "(btfrig.acquisition.exposure_strategy, docs/exposure.md)"),
    "markers_unsaturated_above_deg": Field(float, default=65.0, range=(0.0, 90.0),
                                           doc="per-configuration: a view steeper than this starts with an "
                                               "exposure that keeps the holder's markers unsaturated where the "
                                               "sample's would saturate them (the marker-image fit registers "
                                               "grazing views from their luminance); 90: never"),
    "target_snr": Field(float, default=20.0, range=(1.0, 10000.0),
                        doc="per-configuration: signal-to-noise ratio the dark end of each frame should reach"),
    "full_well_e": Field(float, default=None, nullable=True, range=(100.0, 1e7),
                         doc="electrons at the white level, base gain (null: sim.sensor's, else 20000)"),
    "read_noise_e": Field(float, default=None, nullable=True, range=(0.0, 1000.0),
                          doc="read noise, electrons rms (null: sim.sensor's, else 3)"),
}, doc="Exposure policy.", check=_check_exposure)

CALIBRATION = Section({
    "dark": Field(bool, default=True, doc="dark frames (lamp off), one per exposure of the bracket"),
    "white": Field(str, default="cross", choices=("cross", "all", "none"),
                   doc="white target at: cross = every view with the light nearest the normal plus the "
                       "frontal view with every light (2V-1 shots, for a separable lamp/vignetting model); "
                       "all = every (view, light) pair (per-configuration division); none"),
    "chart": Field(bool, default=True, doc="colour chart, frontal view, light at chart_light_theta_deg"),
    "chart_light_theta_deg": Field(float, default=40.0, range=(20.0, 60.0)),
    "geocal_poses": Field(int, default=12, range=(0, 81), doc="chessboard poses for Zhang calibration (>= 10)"),
    "geocal_max_theta_deg": Field(float, default=60.0, range=(10.0, 80.0),
                                  doc="most oblique chessboard view (corner detection fails beyond)"),
}, doc="Calibration shots, each tagged with its role in the journal.",
    check=lambda d, fail: fail("geocal_poses", "needs 0 or >= 10 poses") if 0 < d["geocal_poses"] < 10 else None)

SCHEDULE = Section({
    "order": Field(str, default="tour", choices=("tour", "lexicographic"),
                   doc="tour: nearest neighbour + 2-opt/Or-opt on move time; lexicographic: view-major"),
    "budget_s": Field(float, default=20.0, range=(0.0, 600.0),
                      doc="wall-clock cap on tour improvement, s (a safety net; passes decide normally)"),
    "max_passes": Field(int, default=1, range=(0, 1000),
                        doc="2-opt/Or-opt passes (0: until none improves); fixed passes keep plans reproducible"),
    "neighbours": Field(int, default=10, range=(2, 50), doc="candidate neighbours per shot for 2-opt/Or-opt"),
})

POSE_CHECK = Section({
    "enabled": Field(bool, default=True,
                     doc="check lit frames' camera pose against the commanded one from the holder's markers"),
    "every_n": Field(int, default=1, range=(1, 100000),
                     doc="check every n-th lit frame (and the last before a target or lamp change); a failure "
                         "retakes every frame since the last good check"),
    "tolerance_deg": Field(float, default=2.0, range=(0.1, 30.0),
                           doc="largest accepted angle between measured and commanded view direction, deg"),
    "min_markers": Field(int, default=4, range=(3, 8),
                         doc="fewer holder markers visible (grazing views): no verdict, never an alarm"),
}, doc="Capture-time pose check (btfrig.postprocess.posecheck): faults no device reports, e.g. lost steps.")

def _check_sets(d, fail):
    if d["pairs"] and (d["view_sampling"] or d["light_sampling"]):
        fail("pairs", "a pair list fixes views and lights; leave view_sampling and light_sampling empty")


SHOT_CHECK = Section({
    "enabled": Field(bool, default=True,
                     doc="judge every lit sample frame while the camera transfers (btfrig.acquisition.shotcheck)"),
    "max_retakes": Field(int, default=2, range=(0, 10),
                         doc="retakes of a bad frame before it is flagged (one when only its pose failed)"),
    "lamp_tolerance": Field(float, default=1.3, range=(1.01, 10.0),
                            doc="largest accepted ratio, either way, of the plate's level to its reference"),
    "min_sharpness_ratio": Field(float, default=0.6, range=(0.05, 1.0),
                                 doc="smallest accepted plate sharpness relative to the view's reference"),
    "marker_drop": Field(int, default=2, range=(1, 8),
                         doc="this many holder markers fewer than the view's best frame is a failure"),
    "pose": Field(bool, default=True, doc="include the holder-marker pose check in the verdict (where "
                                          "pose_check.every_n is 1: every frame's pose is checked anyway)"),
}, doc="Capture-time shot check: lamp level (flicker), sharpness (focus, shake), markers and pose (a bump).")

ACQUISITION = Section({
    "sampling": Field(str, default="h1", doc="h1 | h2 | dome151 | path to a CSV of directions (views and lights)"),
    "view_sampling": Field(str, default="", doc="the view directions, if not sampling's (h1 | h2 | dome151 | CSV)"),
    "light_sampling": Field(str, default="", doc="the light directions, if not sampling's (h1 | h2 | dome151 | CSV)"),
    "pairs": Field(str, default="", doc="a CSV of (view, light) pairs, theta_v_deg,phi_v_deg,theta_l_deg,phi_l_deg, "
                                        "instead of the product of views and lights (docs/samplings.md)"),
    "seed": Field(int, default=0, doc="seed of everything random in the run (simulator, test shots)"),
    "exposure": EXPOSURE,
    "calibration": CALIBRATION,
    "schedule": SCHEDULE,
    "move_timeout_s": Field(float, default=60.0, range=(0.1, 3600.0),
                            doc="a move not finished this long after its predicted time is a fault, s"),
    "capture_retries": Field(int, default=2, range=(0, 10), doc="retries of a failed capture"),
    "read_retries": Field(int, default=2, range=(0, 10), doc="retries of a timed-out read-back or (absolute, so safe) move"),
    "position_tolerance": Field(float, default=0.5, range=(0.0, None), above=0.0,
                                doc="largest allowed |commanded - read-back| per axis, axis units"),
    "torque_off_at_end": Field(bool, default=False,
                               doc="switch servo torque off at the end (false: hold the pose)"),
    "pose_check": POSE_CHECK,
    "shot_check": SHOT_CHECK,
    "progress_every_s": Field(float, default=2.0, range=(0.05, 3600.0), doc="progress line interval"),
}, doc="What to measure and how to expose it.", check=_check_sets)

register_section("acquisition", ACQUISITION)
