"""The holder as configuration: the ``holder`` section, its one-line errors, the run's record,
and ``btfrig holder print`` (SVG/PDF at scale, markers checked against OpenCV's dictionary)."""

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import yaml

from btfrig.config import Config, ConfigError, load_config
from btfrig.holder import (ARUCO_DICTIONARIES, DEFAULT_HOLDER, HolderLayout, chart_patch_centres,
                           chessboard_corners, marker_bits)
from btfrig.holderconfig import holder_from_config

ROOT = Path(__file__).resolve().parents[1]
LAB = {"name": "lab-220", "plate": {"size_mm": 220, "opening_mm": 90},
       "markers": {"dictionary": "DICT_5X5_100", "size_mm": 28, "margin_mm": 4, "ring_mm": 85},
       "chart": {"pitch_mm": 14, "patch_mm": 11}}


def test_dictionary_table_matches_opencv():
    import cv2

    for name, (bits, count) in ARUCO_DICTIONARIES.items():
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
        assert (d.markerSize, d.bytesList.shape[0]) == (bits, count), name


def test_absent_section_is_the_preset_and_keeps_the_fingerprint():
    cfg = load_config(ROOT / "configs" / "sim-rig-fast.yaml")
    assert "holder" not in cfg.data  # an absent section stays absent: old runs keep their fingerprint
    assert holder_from_config(cfg) is DEFAULT_HOLDER
    assert holder_from_config(Config.from_dict({"holder": {}})) == DEFAULT_HOLDER
    assert HolderLayout.from_record(DEFAULT_HOLDER.to_record()) == DEFAULT_HOLDER


def test_lab_holder_section():
    L = holder_from_config(Config.from_dict({"holder": LAB}))
    assert (L.name, L.aruco_dict, L.marker_modules) == ("lab-220", "DICT_5X5_100", 7)
    assert L.plate_size == pytest.approx(0.22) and L.opening_size == pytest.approx(0.09)
    np.testing.assert_allclose(L.marker_centres[2], [0.085, 0.085])
    assert HolderLayout.from_record(L.to_record()) == L
    assert L != DEFAULT_HOLDER


def test_holder_file_relative_to_config(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "h.yaml").write_text(yaml.safe_dump({"holder": LAB}))
    cfg = yaml.safe_load((ROOT / "configs" / "sim-rig-fast.yaml").read_text())
    cfg["holder"] = {"file": "sub/h.yaml"}
    cfg["rig"]["holder"]["rim_half_size_mm"] = 110.0
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cfg))
    c = load_config(tmp_path / "c.yaml")
    assert holder_from_config(c).name == "lab-220"
    assert c.data["holder"]["source"] == str(tmp_path / "sub" / "h.yaml") and c.data["holder"]["file"] is None
    # the snapshot holds the fields themselves: it loads without the holder file
    (tmp_path / "sub" / "h.yaml").unlink()
    (tmp_path / "snap.yaml").write_text(c.to_yaml())
    assert holder_from_config(load_config(tmp_path / "snap.yaml", resolve_paths=False)) == holder_from_config(c)


@pytest.mark.parametrize("holder, message", [
    ({"plate": {"size_mm": 90}}, "holder.plate.opening_mm: the opening (100 mm) must be smaller than the plate"),
    ({"markers": {"ring_mm": 60}}, "holder.markers.ring_mm: marker 0 at (-60, 60) mm with its quiet zone overlaps"),
    ({"markers": {"ring_mm": 80}}, "holder.markers.ring_mm: marker 0 at (-80, 80) mm with its quiet zone (32 mm) "
                                   "leaves the 180 mm plate"),
    ({"markers": {"dictionary": "DICT_4x4_50"}}, "holder.markers.dictionary: value \"DICT_4x4_50\" not one of"),
    ({"markers": {"centres_mm": [[-70, 70], [70, 70], [70, -70], [-70]]}},
     "holder.markers.centres_mm[3]: expected [x_mm, y_mm]"),
    ({"markers": {"centres_mm": [[-70, 70], [70, 70], [70, -70], [-70, -70], [-60, 70]]}},
     "holder.markers.centres_mm: markers 0 and 4 (with their quiet zones) overlap"),
    ({"markers": {"dictionary": "DICT_APRILTAG_16h5",
                  "centres_mm": [[x, y] for x in (-70, -35, 0, 35, 70) for y in (-70, 70)] * 4}},
     "holder.markers.centres_mm: 40 markers but DICT_APRILTAG_16h5 has only 30 ids"),
    ({"chessboard": {"squares": 11}}, "holder.chessboard.square_mm: 11 squares of 10 mm do not fit"),
    ({"chart": {"pitch_mm": 17}}, "holder.chart.pitch_mm: 6 patches at 17 mm do not fit"),
    ({"plate": {"sise_mm": 200}}, "holder.plate.sise_mm: unknown key (did you mean 'size_mm'?)"),
    ({"file": "h.yaml", "name": "x"}, "holder.name: give the holder in holder.file or here, not both"),
    ({"file": "/nonexistent/h.yaml"}, "holder.file: /nonexistent/h.yaml: cannot read"),
])
def test_one_line_errors_name_the_field(holder, message):
    with pytest.raises(ConfigError) as e:
        Config.from_dict({"holder": holder}, "lab.yaml")
    text = str(e.value)
    assert "\n" not in text and text.startswith("lab.yaml: " + message), text


def test_rig_rim_is_checked_against_the_configs_opening():
    cfg = dict(load_config(ROOT / "configs" / "sim-rig-fast.yaml").data)
    cfg["holder"] = {"plate": {"size_mm": 280, "opening_mm": 200}, "markers": {"ring_mm": 120}}
    with pytest.raises(ConfigError, match=r"^c.yaml: rig.holder.rim_half_size_mm: the rim must stand outside the 200"):
        Config.from_dict(cfg, "c.yaml")
    cfg["rig"]["holder"]["rim_half_size_mm"] = 130.0
    assert holder_from_config(Config.from_dict(cfg, "c.yaml")).opening_size == pytest.approx(0.2)


def test_marker_bits_are_opencvs():
    import cv2

    L = holder_from_config(Config.from_dict({"holder": LAB}))
    b = marker_bits(3, L)
    assert b.shape == (7, 7) and not b[0].any() and not b[:, -1].any()
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_100)
    want = cv2.aruco.Dictionary.getBitsFromByteList(d.bytesList[3:4], 5)
    assert np.array_equal(b[1:-1, 1:-1], want.astype(bool))


# -- printing ---------------------------------------------------------------------------------

def _raster_svg(path, px_per_mm):
    """Our SVG's rectangles (the only shapes it draws) filled into a grey image, px_per_mm sampling."""
    root = ET.parse(path).getroot()
    ns = "{http://www.w3.org/2000/svg}"
    vb = [float(v) for v in root.get("viewBox").split()]
    assert root.get("width") == f"{vb[2]:g}mm" and root.get("height") == f"{vb[3]:g}mm"  # 1 unit = 1 mm
    h, w = int(round(vb[3] * px_per_mm)), int(round(vb[2] * px_per_mm))
    img = np.full((h, w), 255, np.uint8)
    for r in root.iter(ns + "rect"):
        fill = r.get("fill")
        if fill in (None, "none"):
            continue
        x0, y0 = float(r.get("x")) * px_per_mm, float(r.get("y")) * px_per_mm
        x1, y1 = x0 + float(r.get("width")) * px_per_mm, y0 + float(r.get("height")) * px_per_mm
        img[int(round(y0)):int(round(y1)), int(round(x0)):int(round(x1))] = int(fill[1:3], 16)
    return img


def _detect(img, layout, px_per_mm, origin_mm):
    """Marker id -> centre in sample-local mm, from an image of the page."""
    import cv2

    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, layout.aruco_dict)),
                                  cv2.aruco.DetectorParameters())
    corners, ids, _ = det.detectMarkers(img)
    assert ids is not None
    P = layout.plate_size * 1e3
    out = {}
    for i, c in zip(ids.ravel(), corners):
        m = c.reshape(4, 2).mean(0) / px_per_mm - np.asarray(origin_mm) - P / 2
        out[int(i)] = (m[0], -m[1])
    return out


@pytest.mark.parametrize("holder", [None, LAB])
def test_svg_at_scale_with_the_dictionarys_markers(tmp_path, holder):
    from btfrig.holderprint import page_size_mm, plate_origin_mm, print_holder

    L = DEFAULT_HOLDER if holder is None else holder_from_config(Config.from_dict({"holder": holder}))
    out = print_holder(L, tmp_path / "h.svg")
    px = 10.0
    img = _raster_svg(out, px)
    assert img.shape == tuple(int(round(v * px)) for v in page_size_mm(L)[::-1])
    found = _detect(img, L, px, plate_origin_mm(L))
    assert sorted(found) == list(range(L.n_markers))  # every id once, no other
    for i, xy in found.items():
        np.testing.assert_allclose(xy, L.marker_centres[i] * 1e3, atol=0.1)
    # module by module: each marker's bits as OpenCV's dictionary has them
    s, n = L.marker_size * 1e3, L.marker_modules
    ox, oy = plate_origin_mm(L)
    for i, (cx, cy) in enumerate(L.marker_centres * 1e3):
        x0, y0 = ox + L.plate_size * 500 + cx - s / 2, oy + L.plate_size * 500 - cy - s / 2
        t = (np.arange(n) + 0.5) * s / n
        rows = np.round((y0 + t) * px).astype(int)
        cols = np.round((x0 + t) * px).astype(int)
        assert np.array_equal(img[np.ix_(rows, cols)] > 127, marker_bits(i, L)), i
    text = out.read_text()
    assert "50 mm" in text and L.name in text and L.aruco_dict in text


def test_svg_rendered_by_a_browser(tmp_path):
    """An independent renderer (headless Chromium, 96 px per inch) reads the same markers at the same places."""
    import shutil
    import subprocess

    import cv2

    from btfrig.holderprint import page_size_mm, plate_origin_mm, print_holder

    chromium = shutil.which("chromium")
    if chromium is None:
        pytest.skip("no chromium on this machine")
    L = holder_from_config(Config.from_dict({"holder": LAB}))
    svg = print_holder(L, tmp_path / "h.svg")
    w, h = page_size_mm(L)
    px = 96 / 25.4
    png = tmp_path / "h.png"
    subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                    f"--user-data-dir={tmp_path / 'profile'}", f"--window-size={round(w * px)},{round(h * px)}",
                    f"--screenshot={png}", svg.as_uri()], check=True, capture_output=True, timeout=120)
    found = _detect(cv2.imread(str(png), cv2.IMREAD_GRAYSCALE), L, px, plate_origin_mm(L))
    assert sorted(found) == list(range(8))
    for i, xy in found.items():
        np.testing.assert_allclose(xy, L.marker_centres[i] * 1e3, atol=0.6)  # 0.26 mm per screen pixel


def test_pdf_page_at_scale(tmp_path):
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from btfrig.holderprint import holder_figure, page_size_mm, plate_origin_mm, print_holder

    L = holder_from_config(Config.from_dict({"holder": LAB}))
    out = print_holder(L, tmp_path / "h.pdf")
    data = out.read_bytes()
    assert data.startswith(b"%PDF")
    box = [float(v) for v in re.search(rb"/MediaBox\s*\[\s*([^\]]+)\]", data).group(1).split()]
    w, h = page_size_mm(L)
    np.testing.assert_allclose(box, [0, 0, w / 25.4 * 72, h / 25.4 * 72], atol=0.01)  # points: at scale
    # the figure the PDF is saved from, rasterised: the same markers at the same places
    fig = holder_figure(L)
    canvas = FigureCanvasAgg(fig)
    px = 8.0
    fig.set_dpi(px * 25.4)
    canvas.draw()
    img = np.asarray(canvas.buffer_rgba())[..., :3].mean(-1).astype(np.uint8)
    found = _detect(img, L, px, plate_origin_mm(L))
    assert sorted(found) == list(range(8))
    for i, xy in found.items():
        np.testing.assert_allclose(xy, L.marker_centres[i] * 1e3, atol=0.2)


def _svg_rects(path) -> dict:
    """The SVG's rectangles that carry an id: id -> (x, y, width, height), page mm."""
    ns = "{http://www.w3.org/2000/svg}"
    return {r.get("id"): tuple(float(r.get(k)) for k in ("x", "y", "width", "height"))
            for r in ET.parse(path).getroot().iter(ns + "rect") if r.get("id")}


def _board_corners(img, layout, px_per_mm, origin_mm):
    """The chessboard's inner corners found by OpenCV in a page image, insert-local mm (+y up), sorted."""
    import cv2

    n = layout.board_squares
    o = layout.opening_size * 1e3
    m = 5.0  # a white page border around the insert: the board may fill it
    x0, y0 = (int(round((v - m) * px_per_mm)) for v in origin_mm)
    k = int(round((o + 2 * m) * px_per_mm))
    crop = np.ascontiguousarray(img[y0:y0 + k, x0:x0 + k])
    ok, corners = cv2.findChessboardCorners(crop, (n - 1, n - 1))
    assert ok
    corners = cv2.cornerSubPix(crop, corners, (5, 5), (-1, -1),
                               (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3))
    c = (corners.reshape(-1, 2) + 0.5) / px_per_mm - o / 2 - m  # pixel centres: +0.5
    xy = np.stack([c[:, 0], -c[:, 1]], 1)
    return xy[np.lexsort((xy[:, 0].round(1), -xy[:, 1].round(1)))]


def _board_truth(layout):
    t = chessboard_corners(layout)[:, :2] * 1e3
    return t[np.lexsort((t[:, 0].round(1), -t[:, 1].round(1)))]


@pytest.mark.parametrize("holder", [None, LAB])
def test_svg_inserts_at_the_configured_positions(tmp_path, holder):
    """The white, chart and chessboard inserts: the opening's square each, the chart's patches where
    btfrig.holder.chart_patch_centres puts them, the chessboard's corners (found by OpenCV in the raster)
    where btfrig.holder.chessboard_corners does, clear of the plate and of each other, labelled."""
    from btfrig.holderprint import INSERTS, insert_origin_mm, page_size_mm, plate_origin_mm, print_holder

    L = DEFAULT_HOLDER if holder is None else holder_from_config(Config.from_dict({"holder": holder}))
    out = print_holder(L, tmp_path / "h.svg")
    rects = _svg_rects(out)
    o, P = L.opening_size * 1e3, L.plate_size * 1e3
    w, h = page_size_mm(L)
    boxes = []
    for name in INSERTS:
        x, y, bw, bh = rects[f"insert-{name}"]
        assert (bw, bh) == pytest.approx((o, o)) and (x, y) == pytest.approx(insert_origin_mm(L, name))
        assert 0 < x and x + bw < w and 0 < y and y + bh < h
        boxes.append((x, y, x + bw, y + bh))
    plate = (*plate_origin_mm(L), plate_origin_mm(L)[0] + P, plate_origin_mm(L)[1] + P)
    for i, a in enumerate(boxes):
        for b in boxes[i + 1:] + [plate]:
            assert a[2] <= b[0] or b[2] <= a[0] or a[3] <= b[1] or b[3] <= a[1]  # no overlap
    ix, iy = insert_origin_mm(L, "chart")
    a = L.chart_patch * 1e3
    got = np.array([[rects[f"chart-patch-{k}"][0] + a / 2 - ix - o / 2, iy + o / 2 - rects[f"chart-patch-{k}"][1] - a / 2]
                    for k in range(24)])
    np.testing.assert_allclose(got, chart_patch_centres(L) * 1e3, atol=1e-3)
    assert all(rects[f"chart-patch-{k}"][2:] == pytest.approx((a, a)) for k in range(24))
    n, q = L.board_squares, L.board_square * 1e3
    assert rects["chessboard"][2:] == pytest.approx((n * q, n * q))
    px = 10.0
    img = _raster_svg(out, px)
    np.testing.assert_allclose(_board_corners(img, L, px, insert_origin_mm(L, "chessboard")), _board_truth(L),
                               atol=0.1)
    text = out.read_text()
    for label in ("white reference insert", "colour chart insert", "chessboard insert"):
        assert label in text
    assert f"{n} x {n} squares of {q:g} mm" in text and ">24<" in text


def test_pdf_rasterised_shows_markers_and_inserts(tmp_path):
    """The PDF itself rasterised by PDFium (pypdfium2, where installed): the markers at their centres, the
    chessboard's corners at their positions."""
    pdfium = pytest.importorskip("pypdfium2")
    from btfrig.holderprint import insert_origin_mm, plate_origin_mm, print_holder

    L = holder_from_config(Config.from_dict({"holder": LAB}))
    out = print_holder(L, tmp_path / "h.pdf")
    px = 8.0
    pdf = pdfium.PdfDocument(out.read_bytes())
    try:
        assert len(pdf) == 1
        img = pdf[0].render(scale=px * 25.4 / 72, grayscale=True).to_numpy()
    finally:
        pdf.close()
    img = np.ascontiguousarray(img.reshape(img.shape[0], img.shape[1], -1)[..., 0])
    found = _detect(img, L, px, plate_origin_mm(L))
    assert sorted(found) == list(range(8))
    for i, xy in found.items():
        np.testing.assert_allclose(xy, L.marker_centres[i] * 1e3, atol=0.2)
    np.testing.assert_allclose(_board_corners(img, L, px, insert_origin_mm(L, "chessboard")), _board_truth(L),
                               atol=0.2)


def test_cli_holder_print(tmp_path, capsys):
    from btfrig.cli import main

    (tmp_path / "lab.yaml").write_text(yaml.safe_dump(LAB))  # a holder file alone
    assert main(["holder", "print", str(tmp_path / "lab.yaml"), "-o", str(tmp_path / "lab.svg")]) == 0
    assert "lab-220" in capsys.readouterr().out and (tmp_path / "lab.svg").is_file()
    assert main(["holder", "print", "sim-rig-fast.yaml", "-o", str(tmp_path / "p.pdf")]) == 0
    assert "btfrig-180" in capsys.readouterr().out
    assert main(["holder", "print", "sim-rig-fast.yaml", "-o", str(tmp_path / "p.png")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "must end in .svg or .pdf" in err and not (tmp_path / "p.png").exists()


def test_simulator_refuses_a_holder_off_its_texel_grid_before_the_run():
    from btfrig.errors import ConfigError as AnyConfigError
    from btfrig.sim.preflight import check_sim_config

    data = dict(load_config(ROOT / "configs" / "sim-rig-fast.yaml").data)
    check_sim_config(Config.from_dict(data, "c.yaml"))
    data["holder"] = {"markers": {"size_mm": 25}}  # 6 modules of 4.17 mm: not whole texels at 4 per mm
    with pytest.raises(AnyConfigError, match=r"^c.yaml: sim.render.plate_texels_per_mm: 4.0 does not divide the"):
        check_sim_config(Config.from_dict(data, "c.yaml"))


def test_run_holder_from_the_start_record_else_the_snapshot_else_the_preset(tmp_path):
    from btfrig.runformat import RunFormatError, RunWriter, read_run

    L = holder_from_config(Config.from_dict({"holder": LAB}))
    cases = {"record": ({"holder": L.to_record()}, ""), "snapshot": ({}, yaml.safe_dump({"holder": LAB})),
             "preset": ({}, "")}
    for name, (extra, config_text) in cases.items():
        with RunWriter.create(tmp_path / name, config_text=config_text) as w:
            w.append("start", run_id=name, config_fingerprint="x", **extra)
        want = DEFAULT_HOLDER if name == "preset" else L
        assert read_run(tmp_path / name).holder == want, name
    with RunWriter.create(tmp_path / "bad", config_text="") as w:
        w.append("start", run_id="bad", config_fingerprint="x", holder={"plate": {}})
    with pytest.raises(RunFormatError, match=r"start record: bad holder \(KeyError"):
        read_run(tmp_path / "bad").holder
