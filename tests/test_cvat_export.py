"""``amfst track --export cvat``: CVAT for video 1.1 XML, read by Datumaro's CVAT importer and back as points.

A small synthetic clip (an instrument passes over the tissue, so some points are occluded) is written
as an image folder and tracked through ``main([...])``. Datumaro (skipped with a reason when it is
not installed: it is not in the ``test`` extra because it requires ``opencv-python-headless``, which
would overwrite the ``opencv-contrib-python-headless`` this package uses) must read every position
and flag equal to ``tracks.npz``; the package's own reader checks the same without Datumaro.
"""
from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import cv2 as cv
import numpy as np
import pytest

from amfst_cv.cli import main
from amfst_cv.errors import InputError
from amfst_cv.io.cvat import CVAT_LABEL, read_cvat_points, read_cvat_tracks, write_cvat_xml
from amfst_cv.io.points import load_points
from amfst_cv.io.tracks import Tracks
from amfst_cv.synth import SynthConfig, SyntheticClip

N_FRAMES = 14


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """One ``amfst track --export cvat`` run on a 14-frame synthetic clip with an instrument pass."""
    root = tmp_path_factory.mktemp("cvat")
    clip = SyntheticClip(SynthConfig.small(seed=3, n_frames=N_FRAMES, n_points=24, n_passes=1))
    frames = root / "frames"
    frames.mkdir()
    for t in range(clip.n_frames):
        cv.imwrite(str(frames / f"{t:04d}.png"), clip.frame(t))
    pts = root / "pts.csv"
    pts.write_text("x,y\n" + "".join(f"{x:.3f},{y:.3f}\n" for x, y in clip.query_xy))
    masks = root / "masks"
    out = root / "out"
    rc = main(["-q", "track", str(frames), "--points", str(pts), "--tracker", "amfst", "--frames", "3",
               "--export", "cvat", "--no-report", "--out", str(out)])
    assert rc == 0
    return {"out": out, "frames": frames, "size_wh": (clip.shape_hw[1], clip.shape_hw[0]), "masks": masks}


def test_export_is_listed_and_complete(run_dir):
    out = run_dir["out"]
    run = json.loads((out / "run.json").read_text())
    assert "annotations.xml" in run["outputs"]
    assert run["parameters"]["export"] == "cvat"
    # no spool or staged file left: only the run folder's manifest is hidden
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == [".amfst-run.json"]
    root = ET.parse(out / "annotations.xml").getroot()
    assert root.findtext("version") == "1.1"
    assert root.findtext("meta/task/mode") == "interpolation"
    tracks = Tracks.load_npz(out / "tracks.npz")
    assert len(root.findall("track")) == tracks.n_points
    assert {t.get("label") for t in root.findall("track")} == {CVAT_LABEL}


def test_own_reader_matches_npz(run_dir):
    tracks = Tracks.load_npz(run_dir["out"] / "tracks.npz")
    cvat = read_cvat_tracks(run_dir["out"] / "annotations.xml")
    np.testing.assert_array_equal(cvat["positions_xy"], tracks.positions_xy)   # float32 exact
    np.testing.assert_array_equal(cvat["occluded"], ~tracks.visible)
    assert (~tracks.visible).any(), "the instrument pass should occlude some points (the flag must be exercised)"
    assert cvat["size_wh"] == run_dir["size_wh"]


def test_datumaro_reads_every_position_and_flag(run_dir):
    dm = pytest.importorskip("datumaro", reason="Datumaro is not installed (pip install datumaro; it is not in the "
                                                "test extra: it requires opencv-python-headless, which clashes "
                                                "with opencv-contrib-python-headless)")
    from datumaro.components.annotation import COORDINATE_ROUNDING_DIGITS, AnnotationType

    tracks = Tracks.load_npz(run_dir["out"] / "tracks.npz")
    ds = dm.Dataset.import_from(str(run_dir["out"] / "annotations.xml"), "cvat")
    labels = ds.categories()[AnnotationType.label]
    t, n = tracks.visible.shape
    pos = np.full((t, n, 2), np.nan, np.float32)
    occluded = np.zeros((t, n), bool)
    outside = np.ones((t, n), bool)
    seen = np.zeros((t, n), int)
    for item in ds:
        f = item.attributes["frame"]
        for ann in item.annotations:
            assert ann.type == AnnotationType.points
            assert labels[ann.label].name == CVAT_LABEL
            p = ann.attributes["track_id"]
            pos[f, p] = np.float32(ann.points)
            occluded[f, p] = ann.attributes["occluded"]
            outside[f, p] = ann.attributes["outside"]
            seen[f, p] += 1
    assert (seen == 1).all()
    # Datumaro rounds every shape's coordinates to COORDINATE_ROUNDING_DIGITS (0.01 px) as it builds it, from
    # float32: the file holds the exact float32 (test_own_reader_matches_npz), so its reading equals the
    # NPZ's positions rounded the same way, exactly
    assert COORDINATE_ROUNDING_DIGITS == 2
    np.testing.assert_array_equal(pos, tracks.positions_xy.round(COORDINATE_ROUNDING_DIGITS))
    np.testing.assert_array_equal(occluded, ~tracks.visible)
    np.testing.assert_array_equal(outside, np.zeros((t, n), bool))   # held positions stay in the view


def test_outside_marks_positions_that_left_the_view(tmp_path):
    pos = np.array([[[10.0, 10.0], [5.0, 5.0]], [[-3.5, 10.0], [5.0, 5.0]], [[20.0, 40.0], [5.0, 5.0]]], np.float32)
    vis = np.array([[True, True], [False, True], [False, False]])
    path = write_cvat_xml(tmp_path / "a.xml", pos, vis, (32, 40), start_frame=7)
    cvat = read_cvat_tracks(path)
    np.testing.assert_array_equal(cvat["outside"], [[False, False], [True, False], [True, False]])
    np.testing.assert_array_equal(cvat["occluded"], ~vis)
    np.testing.assert_array_equal(cvat["positions_xy"], pos)
    assert cvat["start_frame"] == 7
    dm = pytest.importorskip("datumaro", reason="Datumaro is not installed (see the module docstring)")
    ds = dm.Dataset.import_from(str(path), "cvat")
    got = {(item.attributes["frame"], a.attributes["track_id"]): a.attributes["outside"]
           for item in ds for a in item.annotations}
    assert got == {(f, p): bool(cvat["outside"][f, p]) for f in range(3) for p in range(2)}


def test_points_file_reads_frame_0_back_as_queries(run_dir, tmp_path):
    xml = run_dir["out"] / "annotations.xml"
    tracks = Tracks.load_npz(run_dir["out"] / "tracks.npz")
    np.testing.assert_array_equal(load_points(xml), tracks.query_xy)
    # and the command line takes it: the same queries, so the same tracks
    out = tmp_path / "again"
    rc = main(["-q", "track", str(run_dir["frames"]), "--points", str(xml), "--tracker", "amfst", "--frames", "3",
               "--no-report", "--out", str(out)])
    assert rc == 0
    again = Tracks.load_npz(out / "tracks.npz")
    np.testing.assert_array_equal(again.query_xy, tracks.query_xy)
    np.testing.assert_array_equal(again.positions_xy, tracks.positions_xy)


def test_points_file_skips_outside_shapes_and_reads_cvat_for_images(tmp_path):
    video = tmp_path / "v.xml"
    video.write_text('<annotations><version>1.1</version><meta><task><size>2</size></task></meta>'
                     '<track id="0" label="tissue"><points frame="0" outside="0" occluded="0" points="1.5,2"/>'
                     '<points frame="1" outside="0" occluded="0" points="9,9"/></track>'
                     '<track id="1" label="tissue"><points frame="0" outside="1" occluded="0" points="3,3"/></track>'
                     '<track id="2" label="x"><points frame="0" outside="0" occluded="1" points="4,5"/></track>'
                     '</annotations>')
    np.testing.assert_array_equal(read_cvat_points(video), np.float32([[1.5, 2.0], [4.0, 5.0]]))
    images = tmp_path / "i.xml"
    images.write_text('<annotations><version>1.1</version><image id="0" name="a.png" width="20" height="20">'
                      '<points label="tissue" occluded="0" points="1,2;3,4"/></image>'
                      '<image id="1" name="b.png"><points label="tissue" points="7,7"/></image></annotations>')
    np.testing.assert_array_equal(read_cvat_points(images), np.float32([[1, 2], [3, 4]]))


@pytest.mark.parametrize("text, message", [
    ("<annotations><track id='0'><points frame='1' points='1,1'/></track></annotations>", "no points shape on frame 0"),
    ("<annotations><track", "not valid XML"),
    ("<?xml version='1.0'?><!DOCTYPE a [<!ENTITY e 'x'>]><annotations/>", "DTD or entities"),
    ("<annotations><track id='0'><points frame='0' points='1;2'/></track></annotations>", "bad points"),
    ("<annotations><track id='0'><points frame='0' points='500,1'/></track></annotations>", "outside the 32x32"),
])
def test_bad_cvat_points_files(tmp_path, text, message):
    path = tmp_path / "bad.xml"
    path.write_text(text)
    with pytest.raises(InputError, match=message):
        read_cvat_points(path, shape_hw=(32, 32))


def test_unknown_export_format_is_refused(run_dir, tmp_path, capsys):
    rc = main(["track", str(run_dir["frames"]), "--export", "coco", "--out", str(tmp_path / "o")])
    assert rc == 2
    assert "--export: unknown format 'coco'; use cvat" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
