"""Config schema of the ``rig`` and ``camera`` sections (see :mod:`btfrig.config`).

``rig``
    ``topology`` picks the kinematic model (:mod:`btfrig.rig.kinematics`):

    ``reference``
        Fixed lamp, camera on a circular rail around the sample (one rotary axis), sample on
        a three-joint rotary positioner (yaw, tilt, roll); geometry in ``rig.reference``.
    ``koudelka``
        Fixed camera, lamp on a two-axis arm (azimuth, elevation), sample on a pan/tilt
        positioner; geometry in ``rig.koudelka``.
    ``dome``
        Fixed cameras with lamps beside them on a hemisphere at a sampling's directions; two
        selector axes pick the camera and the lamp; geometry in ``rig.dome``.

    ``devices`` maps a device name to its connection (``type``, ``port``, ``baudrate``,
    ``simulate``); ``axes`` maps an axis name to its kind, device, channel and motion limits.
    Rotary axes use ``*_deg`` fields, linear axes ``*_mm`` fields, selector axes ``count``.

``camera``
    Intrinsics (OpenCV pinhole, pixel centres at integer coordinates), Brown-Conrady
    distortion ``k1, k2, p1, p2, k3``, sensor (Bayer pattern, levels) and timings.
"""

from __future__ import annotations

import difflib

from btfrig.config import Field, MapOf, Section, register_section

__all__ = ["RIG", "CAMERA", "AXIS", "DEVICE", "DEVICE_TYPES", "TOPOLOGIES"]

DEVICE_TYPES = ("dynamixel", "grbl", "lamp", "camera")
TOPOLOGIES = ("reference", "koudelka", "dome")
_KIND_FIELDS = {
    "rotary": ("limits_deg", "max_speed_deg_s", "accel_deg_s2"),
    "linear": ("limits_mm", "max_speed_mm_s", "accel_mm_s2"),
    "selector": ("count",),
}
_OPTIONAL_KIND_FIELDS = {"rotary": ("home_deg",), "linear": ("home_mm",), "selector": ("home_index", "switch_time_s")}

DEVICE = Section({
    "type": Field(str, required=True, choices=DEVICE_TYPES, doc="which driver talks to it"),
    "simulate": Field(bool, default=False, doc="true: the driver talks to btfrig's simulated device"),
    "port": Field(str, default=None, doc="serial port (e.g. /dev/ttyUSB0); null when simulated"),
    "baudrate": Field(int, default=None, range=(300, 10_000_000), doc="null: the driver's default"),
    "timeout_s": Field(float, default=0.5, range=(0.001, 60.0), doc="per-transaction timeout, s"),
    "protocol": Field(float, default=None, choices=(1.0, 2.0), doc="Dynamixel protocol version"),
    "options": Field(dict, default={}, doc="driver-specific settings, passed to the driver as is"),
}, doc="One device on a serial line (or simulated).")

AXIS = Section({
    "kind": Field(str, required=True, choices=tuple(_KIND_FIELDS), doc="rotary (deg) | linear (mm) | selector"),
    "device": Field(str, required=True, doc="name of the device in rig.devices that drives it"),
    "channel": Field((int, str), required=True, doc="Dynamixel id, GRBL axis letter, lamp/camera index"),
    "limits_deg": Field(list, default=None, items=float, length=2, range=(-180, 180),
                        doc="rotary: [min, max] joint position, deg"),
    "max_speed_deg_s": Field(float, default=None, range=(1e-3, 3600.0), doc="rotary: deg/s"),
    "accel_deg_s2": Field(float, default=None, range=(1e-3, 1e5), doc="rotary: deg/s^2"),
    "home_deg": Field(float, default=None, range=(-180, 180), doc="rotary: home position (default 0)"),
    "limits_mm": Field(list, default=None, items=float, length=2, range=(-1e4, 1e4), doc="linear: mm"),
    "max_speed_mm_s": Field(float, default=None, range=(1e-3, 1e4), doc="linear: mm/s"),
    "accel_mm_s2": Field(float, default=None, range=(1e-3, 1e6), doc="linear: mm/s^2"),
    "home_mm": Field(float, default=None, range=(-1e4, 1e4), doc="linear: home position (default 0)"),
    "count": Field(int, default=None, range=(1, 100_000), doc="selector: number of positions 0..count-1"),
    "home_index": Field(int, default=None, range=(0, 100_000), doc="selector: home index (default 0)"),
    "switch_time_s": Field(float, default=None, range=(0.0, 60.0), doc="selector: time to switch, s"),
    "settle_s": Field(float, default=0.1, range=(0.0, 60.0), doc="wait after a move before a shot, s"),
    "tolerance": Field(float, default=0.05, range=(0.0, 10.0), above=0.0, doc="readback tolerance, axis units"),
}, doc="One motion axis (or selector).")

HOLDER = Section({
    "rim_height_mm": Field(float, default=2.0, range=(0.0, 100.0),
                           doc="height of the frame standing on the plate around the sample"),
    "rim_half_size_mm": Field(float, default=90.0, range=(1.0, 1000.0),
                              doc="half side of the square frame (its inner wall), sample-local mm"),
    "rim_thickness_mm": Field(float, default=5.0, range=(0.0, 100.0), above=0.0,
                              doc="thickness of the frame's wall, inner to outer face, mm"),
    "max_hidden_fraction": Field(float, default=0.02, range=(0.0, 1.0),
                                 doc="largest fraction of the sample opening that may be shadowed or hidden"),
    "max_theta_deg": Field(float, default=89.0, range=(0.0, 90.0),
                           doc="directions beyond this polar angle count as below the plate plane"),
}, doc="The holder as seen by the solver: plate plane plus a square rim.")

REFERENCE = Section({
    "rail_axis": Field(str, default="rail", doc="rotary axis moving the camera on its circle"),
    "positioner_axes": Field(list, default=["yaw", "tilt", "roll"], items=str, length=3,
                             doc="sample positioner chain R = Rz(yaw) Ry(tilt) Rz(roll), base first"),
    "rail_radius_m": Field(float, default=1.0, range=(0.05, 20.0), doc="camera distance from the origin"),
    "rail_height_m": Field(float, default=0.0, range=(-5.0, 5.0), doc="camera height above the origin"),
    "rail_zero_azimuth_deg": Field(float, default=0.0, range=(-180.0, 180.0),
                                   doc="world azimuth of the camera at rail position 0"),
    "lamp_position_m": Field(list, default=[2.0, 0.0, 0.0], items=float, length=3, doc="world, m"),
    "lamp_aim_m": Field(list, default=[0.0, 0.0, 0.0], items=float, length=3, doc="world, m"),
}, optional=True, doc="Reference rig geometry.")

KOUDELKA = Section({
    "arm_axes": Field(list, default=["lamp_az", "lamp_el"], items=str, length=2,
                      doc="lamp arm: azimuth about world z, elevation above the horizontal"),
    "positioner_axes": Field(list, default=["pan", "tilt"], items=str, length=2,
                             doc="sample positioner R = Rz(pan) Ry(tilt) R0 (R0: frontal to the camera)"),
    "arm_radius_m": Field(float, default=1.0, range=(0.05, 20.0), doc="lamp distance from the origin"),
    "camera_distance_m": Field(float, default=1.0, range=(0.05, 20.0), doc="camera on world +x, m"),
}, optional=True, doc="Koudelka-style rig geometry.")

DOME = Section({
    "sampling": Field(str, default="dome151", doc="camera/lamp directions: h1 | h2 | dome151 | CSV path"),
    "radius_m": Field(float, default=0.65, range=(0.05, 20.0), doc="dome radius, m"),
    "camera_axis": Field(str, default="camera", doc="selector axis choosing the camera"),
    "lamp_axis": Field(str, default="lamp", doc="selector axis choosing the lamp"),
    "match_tolerance_deg": Field(float, default=0.01, range=(0.0, 10.0),
                                 doc="a requested direction must be this close to a dome position"),
}, optional=True, doc="Dome geometry.")


def _suggest(name, names) -> str:
    hint = difflib.get_close_matches(str(name), list(names), n=1)
    return f" (did you mean {hint[0]!r}?)" if hint else ""


def _check_rig(data, fail):
    devices, axes = data["devices"], data["axes"]
    for name, dev in devices.items():
        if dev["port"] is None and not dev["simulate"] and dev["type"] in ("dynamixel", "grbl", "lamp"):
            fail(f"devices.{name}.port", "port is null but simulate is false (give a port or simulate: true)")
    for name, ax in axes.items():
        if ax["device"] not in devices:
            fail(f"axes.{name}.device", f"device {ax['device']!r} is not defined in rig.devices"
                 + _suggest(ax["device"], devices))
        kind = ax["kind"]
        for f in _KIND_FIELDS[kind]:
            if ax[f] is None:
                fail(f"axes.{name}.{f}", f"missing required field for a {kind} axis")
        allowed = set(_KIND_FIELDS[kind]) | set(_OPTIONAL_KIND_FIELDS[kind])
        for other, fields in list(_KIND_FIELDS.items()) + list(_OPTIONAL_KIND_FIELDS.items()):
            for f in fields:
                if f not in allowed and ax[f] is not None:
                    fail(f"axes.{name}.{f}", f"not a field of a {kind} axis")
        lim = ax["limits_deg"] or ax["limits_mm"]
        if lim is not None:
            if lim[0] >= lim[1]:
                fail(f"axes.{name}.limits_{'deg' if kind == 'rotary' else 'mm'}", f"min {lim[0]} >= max {lim[1]}")
            home = ax["home_deg"] if kind == "rotary" else ax["home_mm"]
            home = 0.0 if home is None else home
            if not lim[0] <= home <= lim[1]:
                fail(f"axes.{name}.home_{'deg' if kind == 'rotary' else 'mm'}",
                     f"home {home} outside limits [{lim[0]}, {lim[1]}]")
        if kind == "selector" and (ax["home_index"] or 0) >= ax["count"]:
            fail(f"axes.{name}.home_index", f"home index {ax['home_index']} >= count {ax['count']}")
        # keep only this kind's fields, with the optional ones filled in (the data stays plain and short)
        for fields in list(_KIND_FIELDS.values()) + list(_OPTIONAL_KIND_FIELDS.values()):
            for f in fields:
                if f not in allowed:
                    del ax[f]
        for f in _OPTIONAL_KIND_FIELDS[kind]:
            if ax[f] is None:
                ax[f] = 0 if f == "home_index" else 0.0
    topo = data["topology"]
    geo = data[topo]
    if geo is None:
        fail(topo, f"missing section for topology {topo!r}")
    for other in TOPOLOGIES:
        if other != topo and data[other] is not None:
            fail(other, f"section for topology {other!r} given but rig.topology is {topo!r}")
    want = {
        "reference": [("rail_axis", "rotary")] + [("positioner_axes", "rotary")],
        "koudelka": [("arm_axes", "rotary"), ("positioner_axes", "rotary")],
        "dome": [("camera_axis", "selector"), ("lamp_axis", "selector")],
    }[topo]
    used = [a for field, _ in want for a in (geo[field] if isinstance(geo[field], list) else [geo[field]])]
    dup = sorted({a for a in used if used.count(a) > 1})
    if dup:
        fail(topo, f"axis {dup[0]!r} used for two roles; each role needs its own axis")
    for field, kind in want:
        names = geo[field] if isinstance(geo[field], list) else [geo[field]]
        for i, ax_name in enumerate(names):
            where = f"{topo}.{field}" + (f"[{i}]" if isinstance(geo[field], list) else "")
            if ax_name not in axes:
                fail(where, f"axis {ax_name!r} is not defined in rig.axes" + _suggest(ax_name, axes))
            if axes[ax_name]["kind"] != kind:
                fail(where, f"axis {ax_name!r} must be {kind}, is {axes[ax_name]['kind']}")


RIG = Section({
    "name": Field(str, default="rig", doc="a name for logs and reports"),
    "topology": Field(str, required=True, choices=TOPOLOGIES, doc="kinematic model"),
    "devices": MapOf(DEVICE, min_len=1, doc="device name -> connection"),
    "axes": MapOf(AXIS, min_len=1, doc="axis name -> kind, device, limits"),
    "min_separation_deg": Field(float, default=8.0, range=(0.0, 45.0),
                                doc="smallest view-light angle; closer pairs get the light moved away"),
    "holder": HOLDER,
    "reference": REFERENCE,
    "koudelka": KOUDELKA,
    "dome": DOME,
}, check=_check_rig, doc="The machine: topology, devices, axes and limits.")

CAMERA = Section({
    "model": Field(str, default="simulated", doc="a name for reports"),
    "width": Field(int, default=512, range=(16, 100_000), doc="image width, px"),
    "height": Field(int, default=384, range=(16, 100_000), doc="image height, px"),
    "intrinsics": Section({
        "fx": Field(float, default=1666.7, range=(1.0, 1e6), doc="focal length, px"),
        "fy": Field(float, default=1666.7, range=(1.0, 1e6), doc="focal length, px"),
        "cx": Field(float, default=255.5, range=(-1e5, 1e5), doc="principal point, px (OpenCV centres)"),
        "cy": Field(float, default=191.5, range=(-1e5, 1e5), doc="principal point, px (OpenCV centres)"),
    }, doc="Pinhole intrinsics, OpenCV convention."),
    "distortion": Section({k: Field(float, default=0.0, range=(-10.0, 10.0), doc="Brown-Conrady")
                           for k in ("k1", "k2", "p1", "p2", "k3")}, doc="OpenCV order k1, k2, p1, p2, k3."),
    "sensor": Section({
        "bayer_pattern": Field(str, default="RGGB", choices=("RGGB", "BGGR", "GRBG", "GBRG")),
        "bit_depth": Field(int, default=12, range=(8, 16)),
        "black_level": Field(int, default=256, range=(0, 65535), doc="DN"),
        "white_level": Field(int, default=4095, range=(1, 65535), doc="DN"),
        "pixel_pitch_um": Field(float, default=5.9, range=(0.1, 100.0)),
    }, check=lambda d, fail: d["black_level"] < d["white_level"] <= 2 ** d["bit_depth"] - 1
        or fail("white_level", f"need black_level < white_level <= 2^bit_depth - 1 = {2 ** d['bit_depth'] - 1}")),
    "exposure_range_s": Field(list, default=[1e-4, 30.0], items=float, length=2, range=(1e-6, 3600.0)),
    "gain_range": Field(list, default=[1.0, 16.0], items=float, length=2, range=(0.1, 1000.0)),
    "transfer_time_s": Field(float, default=1.5, range=(0.0, 600.0), doc="camera-to-host time per image, s"),
    "parallel_transfers": Field(int, default=0, range=(0, 100000),
                                doc="camera array (dome): downloads that run at once, 0 = every camera its own link"),
    "trigger_latency_s": Field(float, default=0.05, range=(0.0, 60.0), doc="trigger to exposure start, s"),
}, doc="The camera: intrinsics, distortion, sensor and timings.")

register_section("rig", RIG)
register_section("camera", CAMERA)
